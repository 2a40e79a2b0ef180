"""The step cache: keys from canonical inputs, a finished step never reruns, an
interrupted one leaves no done marker and keeps its cost."""

from __future__ import annotations

import json

import pytest

from kinbi.experiments.cache import StepCache, step_key


def test_key_is_canonical():
    assert step_key("train", {"a": 1, "b": {"x": 2, "y": 3}}) == \
        step_key("train", {"b": {"y": 3, "x": 2}, "a": 1})
    assert step_key("train", {"a": 1}) != step_key("eval", {"a": 1})
    assert step_key("train", {"a": 1}) != step_key("train", {"a": 1.5})
    assert len(step_key("collect", {})) == 16


def test_finished_step_is_not_run_again(tmp_path):
    calls = []

    def work(where):
        calls.append(where)
        (where / "artefact.txt").write_text("done")
        return {"value": 42}

    cache = StepCache(tmp_path)
    first = cache.run("collect", {"task": "lift"}, work)
    again = StepCache(tmp_path).run("collect", {"task": "lift"}, work)
    assert len(calls) == 1 and first.executed and not again.executed
    assert again.record["value"] == 42 and again.path == first.path
    assert (first.path / "artefact.txt").read_text() == "done"
    inputs = json.loads((first.path / "inputs.json").read_text())
    assert inputs["inputs"] == {"task": "lift"} and inputs["key"] == first.key
    log = (tmp_path / "steps.log").read_text().splitlines()
    assert len(log) == 1 and json.loads(log[0])["key"] == first.key


KILLED_STEP = """
import sys, time
from pathlib import Path
from kinbi.experiments.cache import StepCache

def work(where):
    for i in range(10_000):  # an epoch's checkpoint every 0.1 s, until killed
        (where / "checkpoint.bin").write_bytes(bytes([i % 256]))
        if i == 10:
            Path(sys.argv[2]).write_text("running")
        time.sleep(0.1)

StepCache(Path(sys.argv[1])).run("train", {"k": 1}, work)
"""


def test_a_step_killed_outright_still_counts_its_time(tmp_path):
    """SIGKILL runs no clean-up (the session's end, the OOM killer): the next attempt counts
    the killed one up to its last output, so a study's compute is not that of its last
    attempt alone."""
    import signal
    import subprocess
    import sys
    import time

    marker = tmp_path / "marker"
    proc = subprocess.Popen([sys.executable, "-c", KILLED_STEP, str(tmp_path), str(marker)])
    deadline = time.monotonic() + 60
    while not marker.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # about ten more epochs
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert marker.exists()
    cache = StepCache(tmp_path)
    r = cache.run("train", {"k": 1}, lambda where: {})
    # at least the ~2 s between the attempt's start and its last checkpoint, and not the
    # time since (the test's own waiting after the kill is not the step's)
    assert 1.5 < r.record["seconds"] - r.record["attempt_seconds"] < 10
    assert not (r.path / "elapsed.json").exists()


def test_interrupted_step_runs_again_in_place(tmp_path):
    cache = StepCache(tmp_path)

    def interrupted(where):
        (where / "partial.txt").write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        cache.run("train", {"k": 1}, interrupted)
    key = step_key("train", {"k": 1})
    assert cache.done("train", key) is None and not cache.executed
    assert (cache.path("train", key) / "elapsed.json").is_file()

    def resume(where):
        assert (where / "partial.txt").read_text() == "half"  # the artefact's own resume
        return {}

    r = cache.run("train", {"k": 1}, resume)
    assert r.executed and r.record["seconds"] >= r.record["attempt_seconds"]
    assert not (r.path / "elapsed.json").exists()
    assert cache.executed == [("train", key)]


def test_training_seconds_count_every_attempt_the_log_holds(tmp_path):
    """A training resumed after an attempt nobody timed: its log.csv's epochs (steps x batch
    / samples per second) are the lower bound the study's compute takes."""
    from kinbi.experiments.cache import StepResult
    from kinbi.experiments.steps import training_seconds

    (tmp_path / "checkpoint").mkdir()
    (tmp_path / "checkpoint" / "log.csv").write_text(
        "epoch,step,loss,lr,samples_per_s,eval_success\n"
        "1,5,1.0,1e-4,2.0,\n"   # 5 steps x 4 windows at 2/s: 10 s (the untimed attempt)
        "2,10,0.5,1e-4,4.0,\n")  # 5 x 4 at 4/s: 5 s
    record = {"checkpoint": "checkpoint", "batch_size": 4, "seconds": 6.0}
    model = StepResult("train", "k", tmp_path, record, executed=False)
    assert training_seconds(model) == pytest.approx(15.0)
    record["seconds"] = 20.0  # timed in full: the record (checkpoint writes included)
    assert training_seconds(model) == 20.0
    (tmp_path / "checkpoint" / "log.csv").unlink()
    assert training_seconds(model) == 20.0
