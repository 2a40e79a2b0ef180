"""The bad-input battery, part one: output paths and argument ranges, as a careless user
breaks them (``world``: conftest.py). Every case asserts the exit status, a one-line
message on stderr, and that every file present before is byte-identical after (nothing
lost, nothing half-written)."""

import hashlib
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from kinbi.cli import main
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.train import TrainConfig, train

NOWHERE = "/proc/self/kinbi-no-such-dir"  # not creatable, even for root


def _snapshot(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _fails(world: Path, capsys, argv: list[str], match: str, code: int = 2) -> str:
    """Run ``kinbi argv`` (``{w}`` = the world directory): the status, one stderr line
    containing ``match``, every file unchanged."""
    argv = [a.replace("{w}", str(world)) for a in argv]
    before = _snapshot(world)
    capsys.readouterr()
    assert main(argv) == code, argv
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, f"{argv}: not one line:\n{err}"
    assert match in err, f"{argv}: {err!r} lacks {match!r}"
    assert _snapshot(world) == before, f"{argv} changed files"
    return err


CASES = {
    # output paths: existing outputs are refused, impossible ones named
    "extract over a text file": (["dataset", "extract", "{w}/lift.hdf5", "--out",
                                  "{w}/notes.txt"], "exists; pass --overwrite"),
    "collect on an unreachable Ray": (["collect", "--task", "lift", "--episodes", "2",
                                       "--out", "{w}/ray.hdf5", "--executor", "ray",
                                       "--ray-address", "127.0.0.1:1"],
                                      "no Ray cluster there (connection refused)"),
    "study on an unreachable Ray": (["experiment", "sanity", "--preset", "ci", "--out",
                                     "{w}/ray-study", "--executor", "ray", "--ray-address",
                                     "127.0.0.1:1"], "no Ray cluster there"),
    "Ray address not an address": (["collect", "--task", "lift", "--episodes", "2",
                                    "--out", "{w}/ray.hdf5", "--executor", "ray",
                                    "--ray-address", "not an address"],
                                   "expected HOST:PORT"),
    "view teleop into a text file": (["view", "--teleop", "--task", "lift", "--out",
                                      "{w}/notes.txt"], "not a readable HDF5 file"),
    "view videos into a file": (["view", "--expert", "--task", "lift", "--video-dir",
                                 "{w}/notes.txt"], "exists and is not a directory"),
    "view videos where none can go": (["view", "--expert", "--task", "lift", "--video-dir",
                                       "/proc/kinbi/videos"], "cannot be created or written"),
    "train lr inf": (["train", "--dataset", "{w}/lift.hdf5", "--out", "{w}/r-inf", "--lr",
                      "inf"], "lr in (0, 1]"),
    "train lr nan": (["train", "--dataset", "{w}/lift.hdf5", "--out", "{w}/r-nan", "--lr",
                      "nan"], "lr in (0, 1]"),
    "extract over a dataset": (["dataset", "extract", "{w}/lift.hdf5", "--out",
                                "{w}/lift.hdf5"], "is the input"),
    "extract over its input with --overwrite": (["dataset", "extract", "{w}/lift.hdf5",
                                                 "--out", "{w}/./lift.hdf5", "--overwrite"],
                                                "is the input"),
    "info's json over the dataset": (["dataset", "info", "{w}/lift.hdf5", "--json",
                                      "{w}/lift.hdf5", "--overwrite"], "is the input"),
    "eval's json over the checkpoint": (["eval", "--checkpoint", "{w}/fm", "--json",
                                         "{w}/fm/policy.json", "--overwrite"],
                                        "lies inside the input"),
    "export over the dataset's folder": (["dataset", "export", "{w}/lift.hdf5", "--out",
                                          "{w}", "--overwrite"], "holds the input"),
    "export over another folder": (["dataset", "export", "{w}/lift.hdf5", "--out",
                                    "{w}/fm", "--overwrite"], "is not a LeRobot dataset"),
    "export to .": (["dataset", "export", "{w}/lift.hdf5", "--out", "."],
                    "exists; pass --overwrite"),
    "extract into a file's 'directory'": (["dataset", "extract", "{w}/lift.hdf5", "--out",
                                           "{w}/notes.txt/x.hdf5"], "notes.txt"),
    "extract where nothing can be made": (["dataset", "extract", "{w}/lift.hdf5", "--out",
                                           f"{NOWHERE}/x.hdf5"], "cannot create"),
    "extract over a directory": (["dataset", "extract", "{w}/lift.hdf5", "--out", "{w}/fm",
                                  "--overwrite"], "is a directory"),
    "extract size 0": (["dataset", "extract", "{w}/lift.hdf5", "--out", "{w}/i.hdf5",
                        "--view", "images", "--size", "0"], "--size must be in [1, 4096]"),
    "extract size -3": (["dataset", "extract", "{w}/lift.hdf5", "--out", "{w}/i.hdf5",
                         "--view", "images", "--size", "-3"], "--size"),
    "eval json exists": (["eval", "--checkpoint", "{w}/fm", "--episodes", "1", "--json",
                          "{w}/result.json"], "exists; pass --overwrite"),
    "eval video nowhere": (["eval", "--checkpoint", "{w}/fm", "--episodes", "1", "--video",
                            f"{NOWHERE}/ep.mp4"], "cannot create"),
    "eval json under a file": (["eval", "--checkpoint", "{w}/fm", "--json",
                                "{w}/notes.txt/r.json"], "notes.txt"),
    "eval seed -1": (["eval", "--checkpoint", "{w}/fm", "--seed", "-1"], "--seed must be"),
    "eval 0 episodes": (["eval", "--checkpoint", "{w}/fm", "--episodes", "0"], "--episodes"),
    "eval 1e20 episodes": (["eval", "--checkpoint", "{w}/fm", "--episodes",
                            str(10**20)], "--episodes must be in [1, 10000000]"),
    "eval 100000 workers": (["eval", "--checkpoint", "{w}/fm", "--workers", "100000"],
                            "--workers must be in [1,"),
    "eval 0 workers": (["eval", "--checkpoint", "{w}/fm", "--workers", "0"], "--workers"),
    "eval batch 0": (["eval", "--checkpoint", "{w}/fm", "--batch", "0"], "batch must be"),
    "eval device tpu": (["eval", "--checkpoint", "{w}/fm", "--device", "tpu"],
                        "unknown device 'tpu'"),
    "eval transform nan": (["eval", "--checkpoint", "{w}/fm", "--transform", "nan 0 0 0"],
                           "x y z must be finite"),
    "eval transform 1e300 m": (["eval", "--checkpoint", "{w}/fm", "--transform",
                                "1e300 0 0 0"], "within 100 m"),
    "invariance transform inf": (["experiment", "invariance", "--preset", "ci",
                                  "--transform", "0 0 0 inf"], "yaw finite"),
    "eval horizon 0": (["eval", "--checkpoint", "{w}/fm", "--horizon", "0"], "--horizon"),
    "expert json exists": (["expert", "--task", "lift", "--episodes", "1", "--json",
                            "{w}/result.json"], "exists"),
    "expert seed -1": (["expert", "--task", "lift", "--seed", "-1"], "--seed must be"),
    "expert 1e20 episodes": (["expert", "--task", "lift", "--episodes", str(10**20)],
                             "--episodes"),
    "expert json nowhere": (["expert", "--task", "lift", "--json", f"{NOWHERE}/r.json"],
                            "cannot create"),
    "collect into a directory": (["collect", "--task", "lift", "--episodes", "1", "--out",
                                  "{w}/fm"], "is a directory"),
    "collect nowhere": (["collect", "--task", "lift", "--episodes", "1", "--out",
                         f"{NOWHERE}/d.hdf5"], "cannot create"),
    "collect under a file": (["collect", "--task", "lift", "--episodes", "1", "--out",
                              "{w}/notes.txt/d.hdf5"], "notes.txt"),
    "collect 0 workers": (["collect", "--task", "lift", "--episodes", "1", "--out",
                           "{w}/new.hdf5", "--workers", "0"], "--workers"),
    "collect 5000 workers": (["collect", "--task", "lift", "--episodes", "1", "--out",
                              "{w}/new.hdf5", "--workers", "5000"], "--workers must be in"),
    "collect seed -1": (["collect", "--task", "lift", "--episodes", "1", "--out",
                         "{w}/new.hdf5", "--seed", "-1"], "--seed"),
    "train into a file": (["train", "--dataset", "{w}/lift.hdf5", "--out", "{w}/notes.txt"],
                          "is a file"),
    "train nowhere": (["train", "--dataset", "{w}/lift.hdf5", "--out", f"{NOWHERE}/run"],
                      "cannot create"),
    "train 0 epochs": (["train", "--dataset", "{w}/lift.hdf5", "--out", "{w}/r2",
                        "--epochs", "0"], "--epochs"),
    "train batch 0": (["train", "--dataset", "{w}/lift.hdf5", "--out", "{w}/r2",
                       "--batch-size", "0"], "--batch-size"),
    "train precision fp8": (["train", "--dataset", "{w}/lift.hdf5", "--out", "{w}/r2",
                             "--precision", "fp8"], "unknown precision"),
    "train 3 heads of width 64": (["train", "--dataset", "{w}/lift.hdf5", "--out", "{w}/r2",
                                   "--heads", "3"], "must be divisible by heads"),
    "train width 10^6": (["train", "--dataset", "{w}/lift.hdf5", "--out", "{w}/r2",
                          "--d-emb", "1000000"], "d_emb must be an integer in [1, 4096]"),
    "train dropout nan": (["train", "--dataset", "{w}/lift.hdf5", "--out", "{w}/r2",
                           "--dropout", "nan"], "dropout must be in [0, 1)"),
    "train ema decay 1": (["train", "--dataset", "{w}/lift.hdf5", "--out", "{w}/r2",
                           "--ema-decay", "1"], "ema_decay must be in [0, 1)"),
    "view port 70000": (["view", "--task", "lift", "--port", "70000"], "--port must be in"),
    "view port -5": (["view", "--task", "lift", "--port", "-5"], "--port must be in"),
    "view on all interfaces": (["view", "--task", "lift", "--host", "0.0.0.0"],
                               "add --expose"),
    "view on a LAN address": (["view", "--task", "lift", "--host", "192.168.1.5"],
                              "add --expose"),
    "view exposed on a host that does not resolve": (
        ["view", "--task", "lift", "--host", "nonsense.invalid", "--expose"], "cannot listen"),
    "view stats exists": (["view", "--task", "lift", "--stats", "{w}/result.json"],
                          "exists"),
    "bench policy json exists": (["bench", "policy", "--json", "{w}/result.json"], "exists"),
    "bench eval unknown policy": (["bench", "eval", "--policy", "gpt"], "unknown policy"),
    "bench eval batch 0": (["bench", "eval", "--batch", "0"], "batch"),
    "bench tasks json exists": (["bench", "tasks", "--json", "{w}/result.json"], "exists"),
    "robots check json exists": (["robots", "check", "panda", "--json", "{w}/result.json"],
                                 "exists"),
    "info json exists": (["dataset", "info", "{w}/lift.hdf5", "--json", "{w}/result.json"],
                         "exists"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_refused_in_one_line_and_nothing_changes(world, capsys, case):
    argv, match = CASES[case]
    _fails(world, capsys, argv, match)
    assert not (world / "r2").exists() and not (world / "new.hdf5").exists()


def test_overwrite_replaces_an_output_atomically(world, capsys, tmp_path):
    out = tmp_path / "poses.hdf5"
    out.write_text("old")
    assert main(["dataset", "extract", str(world / "lift.hdf5"), "--out", str(out),
                 "--overwrite"]) == 0
    assert out.read_bytes()[:8] == b"\x89HDF\r\n\x1a\n"  # a complete HDF5 file now
    assert not list(tmp_path.glob("*.tmp"))


def test_help_at_every_level(capsys):
    for argv in (["--help"], ["dataset", "--help"], ["bench", "--help"], ["robots", "-h"]):
        assert main(argv) == 0
        out = capsys.readouterr().out
        assert "usage: kinbi" in out
    assert main(["dataset"]) == 2  # a group alone: its usage, and a usage status
    assert "kinbi dataset extract" in capsys.readouterr().out


def test_a_closed_pipe_is_quiet():
    cmd = f"{sys.executable} -m kinbi.cli robots list | head -c 1"
    run = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=120)
    assert "Traceback" not in run.stderr and "BrokenPipe" not in run.stderr, run.stderr


def test_env_reset_refuses_a_bad_seed():
    from kinbi.errors import KinbiError
    from kinbi.tasks import make_task

    env = make_task("lift")
    for seed in (-1, 2**64, 1.5, True):
        with pytest.raises(KinbiError, match="seed must be an integer") as err:
            env.reset(seed=seed)
        assert isinstance(err.value, ValueError)


def test_flipped_weights_are_refused_on_load(world, tmp_path):
    import shutil

    from kinbi.learn.checkpoint import CheckpointError, load_policy

    ck = tmp_path / "fm"
    shutil.copytree(world / "fm", ck)
    path = ck / "model.safetensors"
    data = bytearray(path.read_bytes())
    data[-5] ^= 0x10  # one bit of the last weight
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="does not match the SHA-256"):
        load_policy(ck, use_ema=False)


def test_nan_actions_are_refused_before_training(world, tmp_path, capsys):
    import shutil

    import h5py

    data = tmp_path / "nan.hdf5"
    shutil.copy(world / "lift.hdf5", data)
    with h5py.File(data, "r+") as f:
        name = sorted(f["data"])[0]
        f["data"][name]["actions"][3, 2] = float("nan")
    before = _snapshot(tmp_path)
    assert main(["train", "--dataset", str(data), "--out", str(tmp_path / "run"),
                 "--epochs", "1", "--batch-size", "32"]) == 2
    err = capsys.readouterr().err.strip()
    assert "non-finite action value" in err and err.count("\n") == 0, err
    assert _snapshot(tmp_path) == before and not (tmp_path / "run").exists()


def test_a_diverging_loss_stops_with_the_last_good_checkpoint(world, tmp_path, monkeypatch):
    """The loss turns NaN in epoch 2: training stops with an error naming the step, and the
    checkpoint of epoch 1 is left exactly as it was written."""
    from kinbi.learn.checkpoint import load_policy
    from kinbi.learn.policies.vector import VectorPolicy
    from kinbi.learn.train import TrainingDivergedError

    out = tmp_path / "run"
    config = TrainConfig(world / "lift.hdf5", out, PolicyConfig(
        kind="fm", d_emb=16, heads=2, layers=1, inference_steps=2), epochs=3, batch_size=32)
    steps_per_epoch = len(__import__("kinbi.learn.data", fromlist=["x"]).WindowDataset(
        world / "lift.hdf5")) // 32
    calls = {"n": 0}
    loss_of = VectorPolicy.training_loss

    def poisoned(self, inputs):
        loss = loss_of(self, inputs)
        if not torch.is_grad_enabled():  # the per-epoch monitor losses, not a step
            return loss
        calls["n"] += 1
        return loss * float("nan") if calls["n"] > steps_per_epoch + 1 else loss

    monkeypatch.setattr(VectorPolicy, "training_loss", poisoned)
    with pytest.raises(TrainingDivergedError,
                       match=rf"non-finite loss \(nan\) at step {steps_per_epoch + 2} "
                             r"\(epoch 2\); .* keeps the checkpoint of epoch 1"):
        train(config, progress=False)
    assert load_policy(out).policy is not None  # epoch 1's checkpoint, complete
    assert __import__("json").loads((out / "train_state.json").read_text())["epoch"] == 1


@pytest.mark.parametrize("where, value", [("position", 1e200), ("velocity", 1e30),
                                          ("steps", -3.0), ("steps", 2.5)])
def test_set_state_refuses_absurd_states(where, value):
    import numpy as np

    from kinbi.errors import InvalidTargetError
    from kinbi.tasks import make_task

    env = make_task("lift")
    env.reset(seed=0)
    state = env.get_state()
    good = state.copy()
    bad = state.copy()
    index = {"position": env._n_params + 1 + 0, "velocity": env._n_params + 1 + env.model.nq,
             "steps": -1}[where]
    bad[index] = value
    with pytest.raises(InvalidTargetError, match="state"):
        env.set_state(bad)
    env.set_state(good)  # the env is unharmed
    assert np.array_equal(env.get_state(), good)


def _replace_a_value(path, demo_index=0, row=5, col=1, delta=1e-3):
    import h5py

    with h5py.File(path, "r+") as f:
        name = sorted(f["data"])[demo_index]
        f["data"][name]["actions"][row, col] += delta


def test_resume_refuses_a_changed_dataset_unless_told(world, tmp_path, capsys):
    import shutil

    data = tmp_path / "lift.hdf5"
    shutil.copy(world / "lift.hdf5", data)
    out = tmp_path / "run"
    argv = ["train", "--dataset", str(data), "--out", str(out), "--batch-size", "32",
            "--quiet", "--policy", "fm"]
    assert main([*argv, "--epochs", "1"]) == 0
    _replace_a_value(data)  # the same path, other content
    before = _snapshot(out)
    assert main([*argv, "--epochs", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert "began on other data" in err and "--allow-other-dataset" in err, err
    assert _snapshot(out) == before
    assert main([*argv, "--epochs", "2", "--allow-other-dataset"]) == 0


def test_the_normalisation_cache_follows_the_content(world, tmp_path):
    import shutil

    from kinbi.learn.data import WindowDataset

    data = tmp_path / "lift.hdf5"
    shutil.copy(world / "lift.hdf5", data)
    first = WindowDataset(data).normalizer
    _replace_a_value(data, delta=50.0)  # a new extreme of one action dimension
    second = WindowDataset(data).normalizer
    assert second.hi["action"][1] > first.hi["action"][1] + 40 or \
        second.lo["action"][1] != first.lo["action"][1]


def test_training_refuses_a_dataset_of_an_unknown_task(world, tmp_path, capsys):
    import json as jsonlib
    import shutil

    import h5py

    data = tmp_path / "lift.hdf5"
    shutil.copy(world / "lift.hdf5", data)
    with h5py.File(data, "r+") as f:
        args = jsonlib.loads(f["data"].attrs["env_args"])
        f["data"].attrs["env_args"] = jsonlib.dumps(args | {"task": "juggle"})
    assert main(["train", "--dataset", str(data), "--out", str(tmp_path / "r"),
                 "--epochs", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "unknown task 'juggle'" in err and err.count("\n") == 0, err
