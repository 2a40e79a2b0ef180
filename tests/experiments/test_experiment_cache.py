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
