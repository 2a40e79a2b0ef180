"""Bad input to training and evaluation fails with a typed error that names the mismatch."""

import json
import shutil
from dataclasses import replace

import h5py
import numpy as np
import pytest

from kinbi.cli import main
from kinbi.data.store import DatasetError
from kinbi.errors import ConfigError
from kinbi.learn.checkpoint import CheckpointError, PolicyBundle, load_policy
from kinbi.learn.data import WindowConfig, WindowDataset
from kinbi.learn.evaluate import evaluate
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.policies.flow_matching import FlowMatchingPolicy
from kinbi.learn.runner import check_fits
from kinbi.learn.train import TrainConfig, train
from kinbi.tasks import make_task
from kinbi.tasks.base import BimanualTask

TINY = dict(d_emb=32, heads=2, layers=1, inference_steps=4)


def _config(dataset, out, kind="fm", **kw):
    return TrainConfig(dataset, out, PolicyConfig(kind=kind, **TINY), epochs=1, batch_size=32,
                       **kw)


@pytest.fixture(scope="module")
def fm(lift2):
    out = lift2.parent / "fm"
    train(_config(lift2, out), progress=False)
    return out


@pytest.fixture
def no_rollouts(monkeypatch):
    """Any env.step fails the test: errors must come before the first episode."""
    def step(*args):
        raise AssertionError("an episode was rolled out")
    monkeypatch.setattr(BimanualTask, "step", step)


# ------------------------------------------------- checkpoint vs evaluation task
def test_vector_policy_on_a_task_with_other_observation_keys(fm, no_rollouts, capsys):
    with pytest.raises(CheckpointError) as err:
        evaluate(fm, 1, task="peg_in_hole")
    message = str(err.value)
    assert "trained on lift" in message and "peg_in_hole" in message
    assert "missing cup_pos, cup_quat, handle_left_pos" in message
    assert "extra hole_pos, hole_quat, peg_pos, peg_quat" in message
    assert main(["eval", "--checkpoint", str(fm), "--episodes", "1", "--task",
                 "peg_in_hole"]) == 2
    err_line = capsys.readouterr().err.strip()
    assert "missing cup_pos" in err_line and len(err_line.splitlines()) == 1
    check_fits(load_policy(fm), make_task("lift_rotated"))  # same layout: accepted


def test_vector_policy_of_other_sizes_is_refused(fm):
    bundle = load_policy(fm)
    env = make_task("lift")
    D, A = bundle.policy.obs_dim, bundle.policy.action_dim
    for obs_dim, action_dim, message in [(D + 1, A, f"vector of {D} values.*takes {D + 1}"),
                                         (D, 12, "predicts 12-value actions.*takes 14")]:
        other = FlowMatchingPolicy(PolicyConfig(kind="fm", **TINY), obs_dim, action_dim)
        with pytest.raises(CheckpointError, match=message):
            check_fits(PolicyBundle(other, bundle.normalizer, bundle.env_args,
                                    bundle.obs_keys), env)


def test_pose_policy_on_a_task_with_other_poses(lift2, tmp_path, no_rollouts):
    out = tmp_path / "af"
    train(TrainConfig(lift2, out, PolicyConfig(kind="actionflow", **TINY), epochs=1,
                      batch_size=64, ema_decay=0.0), progress=False)
    assert load_policy(out).obs_keys == ("cup", "handle_left", "handle_right", "left_tcp",
                                         "right_tcp")
    with pytest.raises(CheckpointError, match="observes poses this peg_in_hole env lacks: "
                       "missing cup, handle_left, handle_right; the env has extra hole, peg"):
        evaluate(out, 1, task="peg_in_hole")


# --------------------------------------------------------- another policy type
def test_checkpoint_of_another_policy_type(lift2, fm, tmp_path, capsys):
    with pytest.raises(CheckpointError, match="holds a 'fm' policy, not 'actionflow'"):
        load_policy(fm, kind="actionflow")
    run = tmp_path / "run"
    shutil.copytree(fm, run)
    before = (run / "model.safetensors").read_bytes()
    with pytest.raises(CheckpointError, match="policy.kind: 'fm' there, 'dp' asked"):
        train(_config(lift2, run, kind="dp"), progress=False)
    with pytest.raises(CheckpointError, match="batch_size: 32 there, 16 asked"):
        train(replace(_config(lift2, run), batch_size=16), progress=False)
    assert main(["train", "--dataset", str(lift2), "--policy", "dp", "--out", str(run),
                 "--batch-size", "32", "--quiet"]) == 2
    assert "policy.kind: 'fm' there, 'dp' asked" in capsys.readouterr().err
    # a bare checkpoint (no training state), e.g. a copy of best/
    (run / "train_state.json").unlink()
    with pytest.raises(CheckpointError, match="holds a 'fm' checkpoint, not 'dp'"):
        train(_config(lift2, run, kind="dp"), progress=False)
    assert (run / "model.safetensors").read_bytes() == before  # nothing overwritten
    (run / "log.csv").unlink()  # a copy of best/ or an export: not a run begun here
    with pytest.raises(CheckpointError, match="without its training state"):
        train(_config(lift2, run), progress=False)
    assert (run / "model.safetensors").read_bytes() == before


# ---------------------------------------------------------------- small datasets
def _edited_copy(src, dst, edit):
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        edit(f["data"])
    return dst


def test_datasets_too_small_or_inconsistent(lift2, tmp_path):
    windows = len(WindowDataset(lift2))
    with pytest.raises(ConfigError, match=f"{windows} windows \\(2 demos\\), fewer than one "
                       "batch of 100000"):
        train(TrainConfig(lift2, tmp_path / "a", PolicyConfig(kind="fm", **TINY),
                          batch_size=100_000), progress=False)
    with pytest.raises(DatasetError, match="holds 2 demonstrations, fewer than the 5"):
        WindowDataset(lift2, WindowConfig(demos=5))

    def empty_demo(data):
        del data["demo_1/actions"]
        data["demo_1"].create_dataset("actions", shape=(0, 14), dtype=np.float64)
    bad = _edited_copy(lift2, tmp_path / "empty.hdf5", empty_demo)
    with pytest.raises(DatasetError, match="demo_1 has no steps"):
        WindowDataset(bad)

    def short_obs(data):
        cup = data["demo_0/obs/cup_pos"][()]
        del data["demo_0/obs/cup_pos"]
        data["demo_0/obs"].create_dataset("cup_pos", data=cup[:-3])
    bad = _edited_copy(lift2, tmp_path / "short.hdf5", short_obs)
    n = len(h5py.File(lift2)["data/demo_0/actions"])
    with pytest.raises(DatasetError, match=f"demo_0 has {n} actions but {n - 3} obs/cup_pos"):
        WindowDataset(bad)


# ------------------------------------------------------------ corrupt checkpoints
def _json(d, change):
    meta = json.loads((d / "policy.json").read_text())
    change(meta)
    (d / "policy.json").write_text(json.dumps(meta))


def _truncate(name, n=None):
    def cut(d):
        data = (d / name).read_bytes()
        (d / name).write_bytes(data[:len(data) // 2 if n is None else n])
    return cut


def _no_ema(cut):
    """``cut``, in a checkpoint made without EMA weights (else the intact EMA weights are
    loaded; an EMA file that policy.json records and that is gone is itself an error)."""
    def edit(d):
        cut(d)
        (d / "ema.safetensors").unlink()
        _json(d, lambda m: m["sha256"].pop("ema.safetensors"))
    return edit


CORRUPTIONS = {
    "truncated model": (_no_ema(_truncate("model.safetensors")), "model.safetensors: corrupt"),
    "truncated ema": (_truncate("ema.safetensors"), "ema.safetensors: corrupt"),
    "empty ema": (_truncate("ema.safetensors", 0), "ema.safetensors: corrupt"),
    "binary policy.json": (lambda d: (d / "policy.json").write_bytes(bytes(range(128, 256))),
                           "policy.json: corrupt"),
    "policy.json a list": (lambda d: (d / "policy.json").write_text("[1, 2]"),
                           "a JSON list, not an object"),
    "policy.json cut": (_truncate("policy.json"), "policy.json: corrupt"),
    "no sizes": (lambda d: _json(d, lambda m: m.pop("sizes")), "corrupt \\(no sizes\\)"),
    "unknown config field": (lambda d: _json(d, lambda m: m["config"].update(wings=2)),
                             "unexpected keyword argument 'wings'"),
    "unknown kind": (lambda d: _json(d, lambda m: m.update(kind="xx") or
                                     m["config"].update(kind="xx")), "unknown policy 'xx'"),
    "sizes unlike weights": (lambda d: _json(d, lambda m: m["sizes"].update(
        obs_dim=m["sizes"]["obs_dim"] + 3)), "does not fit the fm policy.*size mismatch"),
    "no normaliser bounds": (lambda d: _json(d, lambda m: m["normalizer"].pop("lo")),
                             "policy.json: corrupt"),
    "no weights": (lambda d: [(d / n).unlink() for n in ("model.safetensors",
                                                         "ema.safetensors")],
                   "no ema.safetensors \\(the weights are missing\\)"),
    "no model weights, no EMA": (_no_ema(lambda d: (d / "model.safetensors").unlink()),
                                 "no model.safetensors"),
    "no policy.json": (lambda d: (d / "policy.json").unlink(), "no policy.json"),
}


@pytest.mark.parametrize("case", CORRUPTIONS)
def test_corrupt_checkpoints_raise_checkpoint_error(fm, tmp_path, case):
    edit, message = CORRUPTIONS[case]
    d = tmp_path / "ck"
    shutil.copytree(fm, d)
    edit(d)
    with pytest.raises(CheckpointError, match=message):
        load_policy(d)


def test_corrupt_checkpoint_on_the_command_line_and_on_resume(lift2, fm, tmp_path, capsys):
    d = tmp_path / "ck"
    shutil.copytree(fm, d)
    _truncate("ema.safetensors")(d)
    assert main(["eval", "--checkpoint", str(d), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "ema.safetensors: corrupt" in err and len(err.splitlines()) == 1
    # resuming from a damaged training state: a CheckpointError, not a raw exception
    d = tmp_path / "resume"
    shutil.copytree(fm, d)
    _truncate("train_state.safetensors")(d)
    with pytest.raises(CheckpointError, match="cannot resume.*damaged, or another epoch's"):
        train(_config(lift2, d), progress=False)
    (d / "train_state.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="train_state.json: corrupt"):
        train(_config(lift2, d), progress=False)
