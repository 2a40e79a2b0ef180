"""The bad-input battery, part four: what an audit of the battery's first three parts still
found. Counts that ran unbounded, outputs of the studies, training into a directory that is
not a run, a collection continued from another seed, a checkpoint that lost its EMA
weights, disks that fill after the checks passed. Each refusal asserts the exit status, one
line on stderr, and byte-identical files before and after."""

import errno
import json
import shutil

import h5py
import numpy as np
import pytest
from collection_faults import interrupt_collection
from test_outputs_and_arguments import NOWHERE, _fails, _snapshot

from kinbi.cli import main
from kinbi.data.collect import CollectConfig, collect
from kinbi.data.store import DatasetError

CASES = {
    "bench policy 0 threads": (["bench", "policy", "--threads", "0"], "--threads must be"),
    "bench policy 100000 threads": (["bench", "policy", "--threads", "100000"],
                                    "--threads must be an integer in [1,"),
    "bench policy train batch 0": (["bench", "policy", "--train-batch", "0"],
                                   "--train-batch must be"),
    "bench policy chunk batch 0": (["bench", "policy", "--chunk-batch", "0"],
                                   "--chunk-batch must be"),
    "bench control 1e11 steps": (["bench", "control", "--steps", str(10**11)],
                                 "--steps must be an integer in [1, 1000000]"),
    "robots check 1e11 configurations": (["robots", "check", "panda", "--configurations",
                                          str(10**11)], "--configurations must be"),
    "robots check 5000 base poses": (["robots", "check", "panda", "--base-poses", "5000"],
                                     "--base-poses must be an integer in [1, 1000]"),
    "experiment out is a file": (["experiment", "sanity", "--preset", "ci", "--out",
                                  "{w}/notes.txt"], "exists and is not a directory"),
    "experiment out nowhere": (["experiment", "sanity", "--preset", "ci", "--out",
                                f"{NOWHERE}/exp"], "cannot create the output directory"),
    "report figures nowhere": (["experiment", "report", "{w}", "--partial", "--figures",
                                f"{NOWHERE}/fig"], "cannot create the output directory"),
    "report doc without markers": (["experiment", "report", "{w}", "--partial", "--doc",
                                    "{w}/notes.txt"], "has no <!-- kinbi-table"),
    "train into a directory of other files": (["train", "--dataset", "{w}/lift.hdf5",
                                               "--out", "{w}", "--batch-size", "32"],
                                              "the --out holds the input"),
    "train eval every -1": (["train", "--dataset", "{w}/lift.hdf5", "--out", "{w}/r2",
                             "--batch-size", "32", "--eval-every", "-1"], "eval_every must"),
    "export file size nan": (["dataset", "export", "{w}/lift.hdf5", "--out", "{w}/lr",
                              "--data-file-size-mb", "nan"], "must be finite"),
    "export file size inf": (["dataset", "export", "{w}/lift.hdf5", "--out", "{w}/lr",
                              "--video-file-size-mb", "inf"], "must be finite"),
    "eval flag misspelt": (["eval", "--checkpoint", "{w}/fm", "--episdes", "3"],
                           "Unrecognized options: --episdes, 3; perhaps you meant --episodes; "
                           "see kinbi eval --help"),
    "eval episodes not a number": (["eval", "--checkpoint", "{w}/fm", "--episodes", "abc"],
                                   "Error parsing --episodes: invalid literal for int()"),
    "eval without its checkpoint": (["eval"], "Missing from kinbi eval: --checkpoint PATH"),
    "collect flag without its value": (["collect", "--task", "lift", "--episodes", "2",
                                        "--out", "{w}/new.hdf5", "--backend"],
                                       "Missing value for argument '--backend'. Expected 1 "
                                       "values; see kinbi collect --help"),
    "collect continues from another seed": (["collect", "--task", "lift", "--episodes", "3",
                                             "--out", "{w}/lift.hdf5", "--seed", "5"],
                                            "begun at seed 0, not --seed 5"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_refused_in_one_line_and_nothing_changes(world, capsys, case):
    argv, match = CASES[case]
    _fails(world, capsys, argv, match)
    assert not (world / "r2").exists() and not (world / "lr").exists()


def _refused(tmp_path, capsys, argv, match):
    before = _snapshot(tmp_path)
    capsys.readouterr()
    assert main(argv) == 2, argv
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and match in err, err
    assert _snapshot(tmp_path) == before
    return err


def test_a_checkpoint_that_lost_its_ema_weights_is_refused(world, tmp_path, capsys):
    """policy.json records EMA weights; with them gone, evaluation would silently use the
    raw weights (other results): refused instead."""
    from kinbi.learn.policies.base import PolicyConfig
    from kinbi.learn.train import TrainConfig, train

    collect(CollectConfig("lift", 2, tmp_path / "lift.hdf5"), progress=False)
    train(TrainConfig(tmp_path / "lift.hdf5", tmp_path / "ck", PolicyConfig(
        kind="fm", d_emb=16, heads=2, layers=1, inference_steps=2), epochs=1, batch_size=32),
        progress=False)
    assert "ema.safetensors" in json.loads((tmp_path / "ck" / "policy.json").read_text())[
        "sha256"]
    (tmp_path / "ck" / "ema.safetensors").unlink()
    _refused(tmp_path, capsys, ["eval", "--checkpoint", str(tmp_path / "ck"), "--episodes",
                                "1"], "no ema.safetensors")


def test_training_never_overwrites_a_copied_checkpoint(world, tmp_path, capsys):
    """A checkpoint copied without its training state and log (an export, best/): a new
    run there would overwrite it, so it is refused; the same command into a new directory
    runs."""
    copy = tmp_path / "exported"
    copy.mkdir()
    for name in ("model.safetensors", "policy.json"):
        shutil.copy(world / "fm" / name, copy / name)
    _refused(tmp_path, capsys, ["train", "--dataset", str(world / "lift.hdf5"), "--out",
                                str(copy), "--batch-size", "32", "--epochs", "1",
                                "--quiet"], "without its training state")


def test_resume_follows_the_content_not_the_spelling_of_the_path(world, tmp_path,
                                                                 monkeypatch, capsys):
    """The run began on ``lift.hdf5`` from its directory; resumed as an absolute path (the
    same content), it continues instead of calling it another configuration."""
    shutil.copy(world / "lift.hdf5", tmp_path / "lift.hdf5")
    monkeypatch.chdir(tmp_path)
    argv = ["train", "--out", "run", "--batch-size", "32", "--quiet", "--policy", "fm"]
    assert main([*argv, "--dataset", "lift.hdf5", "--epochs", "1"]) == 0
    assert main([*argv, "--dataset", str(tmp_path / "lift.hdf5"), "--epochs", "2"]) == 0
    assert json.loads((tmp_path / "run" / "train_state.json").read_text())["epoch"] == 2


def test_a_damaged_normalisation_cache_is_recomputed(world, tmp_path):
    """The cache beside the dataset is only a cache: garbage there is recomputed and
    replaced, with the statistics of the data."""
    from kinbi.learn.data import WindowDataset

    data = tmp_path / "lift.hdf5"
    shutil.copy(world / "lift.hdf5", data)
    good = WindowDataset(data).normalizer
    (sidecar,) = tmp_path.glob("lift.hdf5.norm-*.json")
    for garbage in ("{not json", "[1, 2]", '{"stamp": 3}'):
        sidecar.write_text(garbage)
        again = WindowDataset(data).normalizer
        assert np.array_equal(again.hi["action"], good.hi["action"])
        assert json.loads(sidecar.read_text())["stamp"]["sha256"]  # replaced


def _enospc_on(paths_ending: str):
    """An ``os.replace`` that fails with ENOSPC for targets ending in ``paths_ending``."""
    import os

    real = os.replace

    def replace(src, dst):
        if str(dst).endswith(paths_ending):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(src, dst)
    return replace


def test_a_result_whose_json_cannot_be_written_late_is_saved_elsewhere(world, tmp_path,
                                                                       capsys, monkeypatch):
    """The checks passed, then the disk filled during the run: the result is written to
    the temporary directory and the one-line error says where."""
    from kinbi import outputs

    monkeypatch.setattr(outputs.os, "replace", _enospc_on("info.json"))
    monkeypatch.setenv("TMPDIR", str(tmp_path / "spare"))
    (tmp_path / "spare").mkdir()
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", None)  # TMPDIR is read again
    assert main(["dataset", "info", str(world / "lift.hdf5"), "--json",
                 str(tmp_path / "info.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "No space left on device" in err, err
    assert "the result is saved in" in err, err
    saved = err.rsplit("the result is saved in ", 1)[1].split(" instead")[0]
    assert saved.startswith(str(tmp_path / "spare"))
    assert json.loads(open(saved).read())["episodes"] == 2
    assert not (tmp_path / "info.json").exists() and not list(tmp_path.glob("*.tmp"))


def test_a_full_disk_during_extraction_blames_the_output(world, tmp_path, capsys,
                                                         monkeypatch):
    """ENOSPC while the new file is written (HDF5's message, errno inside it) is the
    output's error, one line, never "the source dataset is damaged"; no partial file."""
    from kinbi.data import extract as extract_module

    real = extract_module.h5py.File

    def full(name, mode="r", *args, **kwargs):
        if mode == "w":
            raise OSError(None, "Unable to synchronously create file (file write failed: "
                          "time = Sun Dec 20 19:23:06 2026\n, filename = 'x', errno = 28, "
                          "error message = 'No space left on device')")
        return real(name, mode, *args, **kwargs)

    monkeypatch.setattr(extract_module.h5py, "File", full)
    source = tmp_path / "lift.hdf5"
    shutil.copy(world / "lift.hdf5", source)
    err = _refused(tmp_path, capsys, ["dataset", "extract", str(source), "--out",
                                      str(tmp_path / "poses.hdf5")],
                   "poses.hdf5: cannot write (No space left on device)")
    assert "damaged" not in err


def test_hdf5_os_errors_are_one_line_with_their_errno():
    from kinbi.outputs import is_write_failure, os_reason

    hdf5 = OSError(None, "Can't close file (file write failed: time = Sun Dec 20\n, errno = "
                         "28, error message = 'No space left on device')")
    assert os_reason(hdf5) == "No space left on device"
    assert is_write_failure(hdf5)
    assert os_reason(OSError(errno.EROFS, "Read-only file system")) == "Read-only file system"
    assert not is_write_failure(OSError(None, "truncated file: eof = 100"))
    assert os_reason(OSError("first line\nsecond")) == "first line"


def test_a_write_failure_inside_reading_is_not_called_damage(world):
    from kinbi.data.store import reading

    with pytest.raises(OSError, match="No space"):
        with reading(world / "lift.hdf5"):
            raise OSError(errno.ENOSPC, "No space left on device")


@pytest.mark.parametrize("part, value", [("qpos", 1e5), ("qvel", 1e5), ("qpos", -2e3)])
def test_set_state_refuses_joint_states_no_episode_reaches(part, value):
    """Within the general bound (1e6) but beyond what a joint can hold: 1e5 m, 1e5 m/s.
    MuJoCo would declare the simulation unstable and reset it; refused before."""
    import mujoco

    from kinbi.errors import InvalidTargetError
    from kinbi.tasks import make_task
    from kinbi.tasks.base import _physics_slices

    env = make_task("lift")
    env.reset(seed=0)
    good = env.get_state()
    bad = good.copy()
    start = env.state_layout()["physics"][0]
    where = _physics_slices(env.model)[part]
    bad[start + where.start + 2] = value
    assert mujoco.mj_stateSize(env.model, mujoco.mjtState.mjSTATE_QPOS) == env.model.nq
    with pytest.raises(InvalidTargetError, match=rf"\({part}\) hold"):
        env.set_state(bad)
    assert np.array_equal(env.get_state(), good)  # nothing changed
    env.set_state(good)


def test_collect_still_continues_a_file_whose_first_seed_part_is_damaged(tmp_path, capsys,
                                                                         monkeypatch):
    """The seed check counts a damaged part's seed: a file begun at seed 0 whose seed-0
    part is gone still continues with --seed 0 (and runs that seed again)."""
    from kinbi.data.store import parts_dir

    out = tmp_path / "lift.hdf5"
    interrupt_collection(monkeypatch, out)
    (parts_dir(out) / "seed_00000000.hdf5").unlink()
    assert main(["collect", "--task", "lift", "--episodes", "3", "--out", str(out),
                 "--quiet"]) == 0
    assert "damaged part" in capsys.readouterr().err
    with h5py.File(out) as f:
        assert sorted(int(f["data"][n].attrs["seed"]) for n in f["data"]) == [0, 1, 2]


def test_collect_continues_a_file_whose_first_seed_never_finished(tmp_path):
    """W workers finish out of order: a parallel collection from seed 0 killed while seed 0
    still ran holds seed 1 but not seed 0. The file records the seed it began at, so the
    same command continues it (it was refused as "begun at seed 1": a flaky CI failure)."""
    from kinbi.data.collect import run_episode
    from kinbi.data.store import DatasetWriter

    out = tmp_path / "lift.hdf5"
    with DatasetWriter(out, CollectConfig("lift", 3, out).env_args()) as writer:
        writer.begun_at = 0  # what collect() sets before its first episode
        writer.add(run_episode("lift", "osc", "panda", 1))
    collect(CollectConfig("lift", 3, out), progress=False)
    with h5py.File(out) as f:
        assert sorted(int(f["data"][n].attrs["seed"]) for n in f["data"]) == [0, 1, 2]
        assert int(f["data"].attrs["first_seed"]) == 0
    with pytest.raises(DatasetError, match="begun at seed 0, not --seed 1"):
        collect(CollectConfig("lift", 4, out, seed=1), progress=False)


def test_a_negative_screenshot_step_is_refused(world, capsys):
    """Was a two-minute wait for a step the episode never reaches."""
    from kinbi.viewer.server import free_port

    _fails(world, capsys, ["view", "--task", "lift", "--port", str(free_port()),
                           "--screenshot", "{w}/shot.png", "--screenshot-step", "-5"],
           "--screenshot-step must be an integer in [0, 1000000]")
    assert not (world / "shot.png").exists()


def _bad_step(env):
    env.step("go")


def _bad_state(env):
    env.set_state("x")


@pytest.mark.parametrize("call", [_bad_step, _bad_state])
def test_api_input_that_is_not_numbers_is_a_kinbi_error(call):
    from kinbi.errors import InvalidTargetError
    from kinbi.tasks import make_task

    env = make_task("lift")
    env.reset(seed=0)
    with pytest.raises(InvalidTargetError, match="must be an array of numbers") as err:
        call(env)
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize("field, value, match", [
    ("heads", 0, "heads must be an integer in \\[1, 4096\\], got 0"),
    ("layers", 0, "layers must be an integer in \\[1, 64\\]"),
    ("d_emb", 0, "d_emb must be an integer in"),
    ("d_emb", 1_000_000, "d_emb must be an integer in \\[1, 4096\\], got 1000000"),
    ("layers", 10_000, "layers must be an integer in \\[1, 64\\], got 10000"),
    ("obs_horizon", 10**9, "obs_horizon must be an integer in \\[1, 1000\\]"),
    ("train_steps", 0, "train_steps must be an integer in"),
    ("train_steps", 10**8, "train_steps must be an integer in \\[1, 10000\\]"),
    ("inference_steps", 2.5, "inference_steps must be in"),
    ("dropout", 1.0, "dropout must be in \\[0, 1\\), got 1.0"),
    ("dropout", float("nan"), "dropout must be in \\[0, 1\\), got nan")])
def test_policy_config_refuses_sizes_that_build_no_network(field, value, match):
    """Zero, fractional or NaN sizes build no network; absurd ones would exhaust memory
    (a width of 10^6 is 10^13 weights) before the first step: both are one-line errors."""
    from kinbi.errors import ConfigError
    from kinbi.learn.policies.base import PolicyConfig

    with pytest.raises(ConfigError, match=match):
        PolicyConfig(kind="fm", **{field: value})


def test_extract_refuses_a_zero_image_size_through_the_api(world, tmp_path):
    """The command checked --size; the function behind it now does too (it blamed OSMesa)."""
    from kinbi.data.extract import extract
    from kinbi.errors import ConfigError

    with pytest.raises(ConfigError, match="--size must be an integer in"):
        extract(world / "lift.hdf5", tmp_path / "images.hdf5", "images", size=0)
    assert not list(tmp_path.iterdir())
