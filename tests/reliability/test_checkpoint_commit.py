"""A checkpoint is committed as one unit: a kill at any point of an epoch's commit, or a
full disk at any write, then the same command again, gives the uninterrupted run's weights
bit for bit; a run directory of mixed epochs is refused; two trainings never share one."""

from __future__ import annotations

import errno
import json
import shutil
import threading

import pytest

import kinbi.learn.checkpoint as checkpoint
from kinbi.learn.checkpoint import CheckpointError, load_policy
from kinbi.learn.commit import COMMIT, commit_files, recover
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.train import TrainConfig, train
from kinbi.outputs import OutputBusyError, OutputLock

TINY = PolicyConfig(kind="fm", d_emb=16, heads=2, layers=1, inference_steps=2)
FILES = ("model.safetensors", "ema.safetensors", "policy.json", "train_state.safetensors",
         "train_state.json")


class Killed(BaseException):
    """Stands for SIGKILL: no handler of kinbi's catches it."""


def _config(world, out):
    return TrainConfig(world / "lift.hdf5", out, TINY, epochs=3, batch_size=16,
                       warmup_epochs=0)


def _bytes(out):
    return {name: (out / name).read_bytes() for name in ("model.safetensors",
                                                         "ema.safetensors")}


@pytest.fixture(scope="module")
def reference(world, tmp_path_factory):
    """The uninterrupted run, and every point its second epoch's commit passes."""
    out = tmp_path_factory.mktemp("ref") / "run"
    points: list[tuple[int, str]] = []
    epoch = {"n": 0}

    def record(point):
        if point == "write model.safetensors":
            epoch["n"] += 1
        points.append((epoch["n"], point))
    checkpoint.COMMIT_HOOK = record
    try:
        train(_config(world, out), progress=False)
    finally:
        checkpoint.COMMIT_HOOK = None
    second = [p for e, p in points if e == 2]
    assert second[0] == "write model.safetensors" and "commit" in second and \
        second[-1] == "done" and len(second) == 2 * len(FILES) + 2
    return _bytes(out), second


def _interrupt_at(point, exc):
    seen = {"epoch": 0}

    def hook(p):
        if p == "write model.safetensors":
            seen["epoch"] += 1
        if seen["epoch"] == 2 and p == point:
            raise exc
    return hook


def test_a_kill_at_any_point_of_a_commit_resumes_to_the_same_weights(world, tmp_path,
                                                                      reference):
    weights, points = reference
    for i, point in enumerate(points):
        out = tmp_path / f"kill{i}"
        checkpoint.COMMIT_HOOK = _interrupt_at(point, Killed())
        try:
            with pytest.raises(Killed):
                train(_config(world, out), progress=False)
        finally:
            checkpoint.COMMIT_HOOK = None
        # what a reader sees now: one epoch's files, or a refusal naming the cut commit
        if (out / COMMIT).is_file():
            with pytest.raises(CheckpointError, match="cut short"):
                load_policy(out)
        else:
            assert load_policy(out).policy is not None
        train(_config(world, out), progress=False)  # the same command again
        assert _bytes(out) == weights, point
        assert not list(out.glob("*.next")) and not list(out.glob("*.tmp"))


@pytest.mark.parametrize("at", [f"write {name}" for name in FILES] + ["commit"])
def test_a_full_disk_at_any_write_keeps_an_epoch_whole(world, tmp_path, reference, at):
    weights, _ = reference
    out = tmp_path / "full"
    checkpoint.COMMIT_HOOK = _interrupt_at(at, OSError(errno.ENOSPC, "No space left on device"))
    try:
        with pytest.raises(CheckpointError, match="hold epoch 1; free space"):
            train(_config(world, out), progress=False)
    finally:
        checkpoint.COMMIT_HOOK = None
    assert json.loads((out / "train_state.json").read_text())["epoch"] == 1
    assert not list(out.glob("*.next")) and not (out / COMMIT).exists()
    train(_config(world, out), progress=False)
    assert _bytes(out) == weights


def test_a_mix_of_epochs_is_refused_on_resume(world, tmp_path):
    out = tmp_path / "mix"
    config = _config(world, out)
    train(TrainConfig(**{**config.__dict__, "epochs": 1}), progress=False)
    first = (out / "model.safetensors").read_bytes()
    train(TrainConfig(**{**config.__dict__, "epochs": 2}), progress=False)
    (out / "model.safetensors").write_bytes(first)  # epoch 1's weights beside epoch 2's state
    with pytest.raises(CheckpointError, match="not one epoch's whole checkpoint"):
        train(config, progress=False)


def test_a_second_training_into_the_same_directory_is_refused(world, tmp_path):
    out = tmp_path / "busy"
    with OutputLock(out, "training run"), \
            pytest.raises(OutputBusyError, match="another kinbi process is writing"):
        train(_config(world, out), progress=False)
    assert not out.exists()  # refused before a byte was written
    # and while a real training holds it
    started, failures = threading.Event(), []

    def hook(point):  # the first commit waits a moment, with the run directory locked
        if not started.is_set():
            started.set()
            threading.Event().wait(1.0)
    checkpoint.COMMIT_HOOK = hook
    try:
        t = threading.Thread(target=train, args=(_config(world, out),), kwargs={
            "progress": False})
        t.start()
        started.wait(30)
        try:
            train(_config(world, out), progress=False)
        except OutputBusyError as exc:
            failures.append(exc)
        t.join()
    finally:
        checkpoint.COMMIT_HOOK = None
    assert failures and "training run" in str(failures[0])


def test_recover_rolls_forward_after_the_journal_and_back_before(tmp_path):
    d = tmp_path / "set"
    commit_files(d, {"a": lambda p: p.write_text("1"), "b": lambda p: p.write_text("1")})

    def stop_at(target):
        def hook(point):
            if point == target:
                raise Killed()
        return hook
    with pytest.raises(Killed):
        commit_files(d, {"a": lambda p: p.write_text("2"), "b": lambda p: p.write_text("2")},
                     stop_at("rename b"))
    assert (d / "a").read_text() == "2" and (d / "b").read_text() == "1"  # mixed, journal
    assert recover(d) == "completed" and (d / "b").read_text() == "2"
    with pytest.raises(Killed):
        commit_files(d, {"a": lambda p: p.write_text("3"), "b": lambda p: p.write_text("3")},
                     stop_at("commit"))
    assert recover(d) == "discarded"
    assert [(d / n).read_text() for n in "ab"] == ["2", "2"]
    assert sorted(p.name for p in d.iterdir()) == ["a", "b"]
    shutil.rmtree(d)


def test_running_a_finished_trainings_command_again_says_so(world, tmp_path, capsys):
    from kinbi.cli import main

    argv = ["train", "--dataset", str(world / "lift.hdf5"), "--out", str(tmp_path / "done"),
            "--policy", "fm", "--epochs", "1", "--batch-size", "16", "--d-emb", "16",
            "--heads", "2", "--layers", "1", "--quiet"]
    assert main(argv) == 0
    before = (tmp_path / "done" / "model.safetensors").read_bytes()
    capsys.readouterr()
    assert main(argv) == 0
    assert "already trained" in capsys.readouterr().out
    assert (tmp_path / "done" / "model.safetensors").read_bytes() == before
