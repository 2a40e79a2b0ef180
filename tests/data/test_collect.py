"""Collection, the robomimic layout, crash safety, resume, verification and bad files."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from kinbi.cli import main
from kinbi.data.collect import CollectConfig, collect
from kinbi.data.replay import env_for, info, verify
from kinbi.data.store import DatasetError, demo_names, open_dataset

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def lift3(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("data") / "lift.hdf5"
    collect(CollectConfig("lift", 3, path, workers=1, seed=10), progress=False)
    return path


def test_file_opens_with_plain_h5py_in_the_robomimic_layout(lift3):
    with h5py.File(lift3, "r") as f:
        data = f["data"]
        args = json.loads(data.attrs["env_args"])
        assert args["env_name"] == "lift" and args["type"] == "kinbi"
        assert args["backend"] == "osc" and "mujoco_version" in args
        names = sorted(data.keys())
        assert names == ["demo_0", "demo_1", "demo_2"]
        total = 0
        for i, name in enumerate(names):
            demo = data[name]
            T = int(demo.attrs["num_samples"])
            total += T
            assert demo.attrs["seed"] == 10 + i  # seed order, S, S+1, ...
            assert demo["actions"].shape == (T, 14)
            assert demo["action_poses"].shape == (T, 2, 8)
            assert demo["states"].shape[0] == T and demo["rewards"].shape == (T,)
            assert demo["dones"][-1] == 1 and demo["rewards"][-1] == 1.0
            assert demo["obs/cup_pos"].shape == (T, 3)
            assert demo.attrs["model_file"].startswith("<mujoco")
            assert not isinstance(data.get(name, getlink=True), h5py.ExternalLink)
        assert data.attrs["total"] == total
        split = {k: sorted(v.decode() for v in f[f"mask/{k}"][:]) for k in ("train", "valid")}
        assert split["valid"] == ["demo_0"] and split["train"] == ["demo_1", "demo_2"]
    assert not (lift3.parent / "lift.hdf5.parts").exists()


def test_stored_observations_equal_those_recomputed_from_stored_states(lift3):
    with open_dataset(lift3) as f:
        env = env_for(json.loads(f["data"].attrs["env_args"]))
        demo = f["data/demo_1"]
        for t in (0, 7, len(demo["actions"]) - 1):
            env.set_state(demo["states"][t])
            for key, value in env.observe().items():
                assert np.array_equal(value, demo["obs"][key][t]), key
            # action poses: the delta action mapped through the TCP pose of that state
            env.step(demo["actions"][t])
            assert np.array_equal(env.last_targets.to_array(), demo["action_poses"][t])


def test_verify_passes_and_catches_a_tampered_state(lift3, tmp_path, capsys):
    checks = verify(lift3)
    assert len(checks) == 3 and all(c.ok() for c in checks)
    assert max(max(c.obs_error, c.state_error) for c in checks) == 0.0  # bit for bit
    assert main(["dataset", "verify", str(lift3)]) == 0
    bad = tmp_path / "tampered.hdf5"
    bad.write_bytes(lift3.read_bytes())
    with h5py.File(bad, "r+") as f:
        f["data/demo_2/states"][5, 10] += 1e-9  # one joint coordinate, one step
    checks = verify(bad)
    assert [c.ok() for c in checks] == [True, True, False]
    assert main(["dataset", "verify", str(bad)]) == 1
    assert "demo_2" in capsys.readouterr().out


def test_info_reports_episodes_and_keys(lift3):
    r = info(lift3)
    assert r["episodes"] == 3 and r["seeds"] == [10, 11, 12] and r["failures"] == 0
    assert "cup_quat" in r["obs_keys"] and "action_poses" in r["datasets"]
    assert r["masks"] == {"train": 2, "valid": 1}


def _count_demos(path: Path) -> int:
    try:
        with h5py.File(path, "r") as f:
            return len(f["data"])
    except (OSError, KeyError):
        return 0


def test_sigkill_leaves_a_readable_file_and_a_rerun_completes_without_duplicates(tmp_path):
    out = tmp_path / "killed.hdf5"
    cmd = [sys.executable, "-m", "kinbi.cli", "collect", "--task", "lift", "--episodes", "8",
           "--out", str(out), "--workers", "2", "--quiet"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240
        while _count_demos(out) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert proc.poll() is None, "collection finished before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)  # the parent and both workers, mid-run
        proc.wait(timeout=30)
        while True:  # until every process of the group is gone
            try:
                os.killpg(proc.pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    kept = _count_demos(out)
    assert 2 <= kept < 8
    with h5py.File(out, "r") as f:  # every stored episode is complete
        for name in f["data"]:
            demo = f["data"][name]
            T = int(demo.attrs["num_samples"])
            assert demo["actions"].shape == (T, 14) and demo["states"].shape[0] == T
    r = collect(CollectConfig("lift", 8, out, workers=1), progress=False)
    assert r.kept == 8
    with open_dataset(out) as f:
        seeds = [int(f["data"][n].attrs["seed"]) for n in demo_names(f)]
    assert seeds == list(range(8))  # the first eight seeds, each once
    assert not (tmp_path / "killed.hdf5.parts").exists()
    assert all(c.ok() for c in verify(out, ["demo_0", "demo_7"]))


def test_resume_extends_a_finished_file_and_refuses_to_shrink_it(lift3, tmp_path):
    path = tmp_path / "grow.hdf5"
    path.write_bytes(lift3.read_bytes())
    collect(CollectConfig("lift", 4, path, seed=10), progress=False)
    assert info(path)["seeds"] == [10, 11, 12, 13]
    before = path.read_bytes()
    with pytest.raises(DatasetError, match="more than --episodes 2"):
        collect(CollectConfig("lift", 2, path, seed=10), progress=False)
    assert path.read_bytes() == before


def test_a_kill_before_the_first_new_index_leaves_a_finished_file_whole(lift3, tmp_path,
                                                                         monkeypatch):
    """Extending a finished file gives it a second name in the parts (no copy); a kill
    before the new index replaces it leaves the file as it was, and a rerun extends it."""
    from kinbi.data import store

    class Killed(BaseException):
        pass

    def killed(path, write):
        raise Killed
    path = tmp_path / "grow.hdf5"
    path.write_bytes(lift3.read_bytes())
    before = path.read_bytes()
    monkeypatch.setattr(store, "_replace_atomically", killed)
    with pytest.raises(Killed):
        collect(CollectConfig("lift", 4, path, seed=10), progress=False)
    assert path.read_bytes() == before and info(path)["seeds"] == [10, 11, 12]
    monkeypatch.undo()
    collect(CollectConfig("lift", 4, path, seed=10), progress=False)
    assert info(path)["seeds"] == [10, 11, 12, 13]
    assert not store.parts_dir(path).exists()


def test_another_tasks_file_and_bad_files_are_refused_untouched(lift3, tmp_path, capsys):
    other = tmp_path / "other.hdf5"
    other.write_bytes(lift3.read_bytes())
    before = other.read_bytes()
    status = main(["collect", "--task", "peg_in_hole", "--episodes", "1", "--out", str(other),
                   "--quiet"])
    assert status == 2 and other.read_bytes() == before
    assert "holds other data" in capsys.readouterr().err
    truncated = tmp_path / "truncated.hdf5"
    truncated.write_bytes(before[:len(before) // 2])
    for path, message in ((tmp_path / "missing.hdf5", "no such dataset"),
                          (truncated, "not a readable HDF5 file")):
        assert main(["dataset", "info", str(path)]) == 2
        err = capsys.readouterr().err
        assert message in err and str(path) in err and "Traceback" not in err
    plain = tmp_path / "plain.hdf5"
    with h5py.File(plain, "w") as f:
        f.create_dataset("x", data=[1, 2])
    with pytest.raises(DatasetError, match="not a kinbi dataset"):
        info(plain)
    unknown = tmp_path / "unknown_task.hdf5"
    unknown.write_bytes(before)
    with h5py.File(unknown, "r+") as f:
        args = json.loads(f["data"].attrs["env_args"])
        f["data"].attrs["env_args"] = json.dumps({**args, "task": "juggling"})
    with pytest.raises(DatasetError, match="juggling"):
        verify(unknown)


def test_bad_collect_options_are_user_errors(tmp_path, capsys):
    for argv, message in ((["--task", "juggle"], "unknown task"),
                          (["--task", "lift", "--backend", "mpc"], "tracker backend"),
                          (["--task", "lift", "--workers", "0"], "--workers must be in [1, ")):
        status = main(["collect", *argv, "--episodes", "1", "--out", str(tmp_path / "x.h5")])
        assert status == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists()


def test_episodes_past_the_target_are_counted_apart(tmp_path):
    """With two workers the episode still running when the last demonstration needed
    comes in finishes too: it is run (new_episodes) but not kept, and said so."""
    r = collect(CollectConfig("lift", 3, tmp_path / "d.hdf5", workers=2), progress=False)
    assert r.kept == r.tried == 3
    assert r.new_episodes == r.tried + r.dropped and r.dropped in (0, 1)
