"""Each study end to end on the ci preset: datasets, models, rollouts, JSON and figure;
a rerun takes every step from the cache; an interrupted study resumes where it stopped."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import pytest
import torch

from kinbi.experiments import run_study

PNG = b"\x89PNG\r\n\x1a\n"


def executed(out: Path) -> list[dict]:
    """Every step executed under ``out`` so far (the cache's ``steps.log``)."""
    log = out / "steps.log"
    return [json.loads(line) for line in log.read_text().splitlines()] if log.is_file() else []


def check_outputs(out: Path, payload: dict, name: str) -> None:
    on_disk = json.loads((out / f"{name}.json").read_text())
    assert on_disk == json.loads(json.dumps(payload))
    assert (out / f"{name}.png").read_bytes()[:8] == PNG
    assert payload["study"] == name and payload["preset"] == "ci"
    for row in payload["results"]:
        assert row["rollouts"] == 2 * len(row["seeds"])
        assert 0.0 <= row["min"] <= row["mean"] <= row["max"] <= 1.0
        lo, hi = row["wilson95"]
        assert 0.0 <= lo <= row["successes"] / row["rollouts"] <= hi <= 1.0
    assert payload["compute"]["total_seconds"] > 0


def test_invariance_ci(invariance_run, ci_out):
    rows = invariance_run["results"]
    assert [r["setup"] for r in rows] == ["lift", "lift_rotated", "T(0 -0.35 0 -90)"]
    assert {r["policy"] for r in rows} == {"actionflow"}
    thesis = {r["setup"]: r["thesis"] for r in rows}
    assert thesis["lift_rotated"]["mean"] == 0.99 and thesis["T(0 -0.35 0 -90)"] is None
    before = len(executed(ci_out))
    again = run_study("invariance", "ci", ci_out)  # (the CLI test may have run in between)
    assert len(executed(ci_out)) == before  # nothing recomputed
    assert again["compute"]["steps_executed"] == 0 and again["compute"]["steps_cached"] == 5
    assert again["results"] == rows
    check_outputs(ci_out, again, "invariance")


def test_sample_efficiency_ci(ci_out):
    r = run_study("sample_efficiency", "ci", ci_out)
    check_outputs(ci_out, r, "sample_efficiency")
    assert [(row["policy"], row["demos"]) for row in r["results"]] == [("fm", 1), ("fm", 2)]
    assert [m["demos"] for m in r["models"]] == [1, 2]
    assert all(m["steps"] >= 1 and m["batch_size"] == 16 for m in r["models"])


def test_sanity_ci_interrupted_and_resumed(tmp_path, monkeypatch):
    import kinbi.experiments.schedule as runner  # where the steps run

    real = runner.eval_step
    calls = []

    def crash_on_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # Ctrl-C during the second evaluation
        return real(*args, **kwargs)

    monkeypatch.setattr(runner, "eval_step", crash_on_second)
    with pytest.raises(KeyboardInterrupt):
        run_study("sanity", "ci", tmp_path)
    first = [s["kind"] for s in executed(tmp_path)]
    # a model's evaluation runs ahead of the trainings still queued
    assert first == ["collect", "train", "eval", "train"]
    assert not (tmp_path / "sanity.json").exists()

    monkeypatch.setattr(runner, "eval_step", real)
    r = run_study("sanity", "ci", tmp_path)
    second = [s["kind"] for s in executed(tmp_path)][len(first):]
    assert second == ["eval"]  # only the evaluation that had not finished
    check_outputs(tmp_path, r, "sanity")
    assert {row["policy"] for row in r["results"]} == {"fm", "actionflow"}
    assert all(row["thesis"] is not None for row in r["results"])
    assert r["compute"]["steps_cached"] == 4 and r["compute"]["steps_executed"] == 1


@contextlib.contextmanager
def stopped_after_one_epoch(monkeypatch):
    """Within: every training stops with Ctrl-C after its first epoch (its checkpoint
    written, as a user's Ctrl-C between epochs leaves it)."""
    import dataclasses

    import kinbi.learn.train as trainer

    real = trainer.train

    def stopped(config, progress=True):
        real(dataclasses.replace(config, epochs=1), progress)
        raise KeyboardInterrupt

    monkeypatch.setattr(trainer, "train", stopped)
    try:
        yield
    finally:
        monkeypatch.setattr(trainer, "train", real)


def test_interrupted_training_resumes_from_its_last_epoch(tmp_path, monkeypatch):
    """Ctrl-C after the first of two epochs: the rerun continues the same checkpoint
    directory from epoch 1 (the trainer's bit-exact resume), not from scratch."""
    import csv
    import dataclasses

    from kinbi.experiments import studies

    base = studies.STUDIES["sanity"]

    def two_epochs_fm(preset, transforms):
        plan = base.plan(preset, transforms)
        return dataclasses.replace(plan, cells=(dataclasses.replace(plan.cells[0],
                                                                    epochs=2),))

    monkeypatch.setitem(studies.STUDIES, "sanity", dataclasses.replace(base, plan=two_epochs_fm))
    with pytest.raises(KeyboardInterrupt), stopped_after_one_epoch(monkeypatch):
        run_study("sanity", "ci", tmp_path)
    assert [s["kind"] for s in executed(tmp_path)] == ["collect"]
    r = run_study("sanity", "ci", tmp_path)
    assert [s["kind"] for s in executed(tmp_path)] == ["collect", "train", "eval"]
    (model,) = r["models"]
    assert model["epochs"] == 2
    log = tmp_path / "steps" / f"train-{model['key']}" / "checkpoint" / "log.csv"
    epochs = [row["epoch"] for row in csv.DictReader(log.open())]
    assert epochs == ["1", "2"]  # epoch 1 from the interrupted attempt, 2 from the rerun
    assert r["compute"]["seconds"]["train"] > 0


def _files(root: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in root.rglob("*") if p.is_file()}


def test_a_dry_run_says_where_every_step_stands_and_writes_nothing(tmp_path, monkeypatch,
                                                                  capsys):
    """``kinbi experiment ... --dry-run``: before any step, the collection is to run and
    the rest waits on it; after a training stopped half-way, the training is begun (its
    time counted), its evaluation waits; once all ran, every step is done. Nothing is
    written, and the output directory is not even created."""

    from kinbi.cli import main

    new = tmp_path / "new"
    d = run_study("sanity", "ci", new, policies=("fm",), dry_run=True)
    assert d["done"] == 0 and [k for k, _ in d["pending"]] == ["collect"]
    assert not d["results"]
    assert d["steps"] == 3 and d["waiting"] == 2 and not new.exists()
    (tmp_path / "notes.txt").write_text("mine")
    assert main(["experiment", "sanity", "--preset", "ci", "--out", str(tmp_path / "notes.txt"),
                 "--dry-run"]) == 2
    assert "notes.txt: exists and is not a directory" in capsys.readouterr().err

    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt), stopped_after_one_epoch(monkeypatch):
        run_study("sanity", "ci", out, policies=("fm",))
    before = _files(out)
    capsys.readouterr()
    assert main(["experiment", "sanity", "--preset", "ci", "--out", str(out), "--policies",
                 "fm", "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "collect lift x2" in text and ": cached" in text
    assert ": begun, " in text and " min spent" in text  # the stopped training
    assert f"{out}: sanity (ci): 1 of 3 steps done, 1 to run or begun, 1 waiting" in text
    assert _files(out) == before  # not a byte, not a timestamp

    r = run_study("sanity", "ci", out, policies=("fm",))
    d = run_study("sanity", "ci", out, policies=("fm",), dry_run=True)
    assert (d["done"], d["pending"], d["waiting"]) == (3, [], 0)
    # what it has measured so far: the rows of the study's own JSON
    assert [(x["policy"], x["successes"], x["rollouts"]) for x in d["results"]] == [
        (x["policy"], x["successes"], x["rollouts"]) for x in r["results"]]
    assert r["compute"]["steps_executed"] == 2  # the training finished, then its rollouts


def test_two_workers_train_the_same_models_as_one(tmp_path):
    """--workers 2 trains the ci sanity study's two models in two processes: the same keys,
    the same weights to the bit and the same results as one worker; a rerun is cached."""
    two = run_study("sanity", "ci", tmp_path / "two", workers=2)
    check_outputs(tmp_path / "two", two, "sanity")
    kinds = [s["kind"] for s in executed(tmp_path / "two")]
    assert kinds.count("train") == 2 and kinds.count("eval") == 2
    assert two["compute"]["steps_executed"] == 5
    one = run_study("sanity", "ci", tmp_path / "one", workers=1)
    assert [m["key"] for m in one["models"]] == [m["key"] for m in two["models"]]
    for m in one["models"]:
        weights = [(tmp_path / run / "steps" / f"train-{m['key']}" / "checkpoint" /
                    "model.safetensors").read_bytes() for run in ("one", "two")]
        assert weights[0] == weights[1]
    assert one["results"] == two["results"]
    again = run_study("sanity", "ci", tmp_path / "two", workers=1)
    assert again["compute"]["steps_executed"] == 0 and again["compute"]["steps_cached"] == 5


def test_a_second_run_elsewhere_reproduces_every_steps_outputs(invariance_run, tmp_path):
    """Every step records the machine and a content hash of what it made; a fresh cache on
    this machine reproduces the dataset's arrays, the weights and the rollouts bit for bit."""
    again = run_study("invariance", "ci", tmp_path)
    assert again["compute"]["steps_executed"] == 5  # nothing shared: all run again
    for a, b in ((invariance_run, again),):
        assert [d["arrays_sha256"] for d in a["datasets"].values()] == \
            [d["arrays_sha256"] for d in b["datasets"].values()]
        assert [m["weights_sha256"] for m in a["models"]] == \
            [m["weights_sha256"] for m in b["models"]]
        assert [e["outputs_sha256"] for e in a["episodes"]] == \
            [e["outputs_sha256"] for e in b["episodes"]]
    assert all(len(e["outputs_sha256"]) == 64 for e in again["episodes"])
    assert again["compute"]["machine"]["versions"]["torch"] == torch.__version__
    for done in tmp_path.glob("steps/*/done.json"):
        record = json.loads(done.read_text())
        assert record["machine"]["cpu"] and len(record["outputs_sha256"]) == 64, done


def test_vector_policies_evaluations_name_their_sampler_in_the_key(invariance_run, ci_out):
    """DP / FM evaluations cached with the TorchScript trace are not taken for those of the
    C sampler (other last bits): their eval steps' keys name it; ActionFlow's keep theirs."""
    import json

    run_study("sample_efficiency", "ci", ci_out)  # FM cells beside invariance's ActionFlow
    kinds = {}
    for step in (ci_out / "steps").glob("eval-*"):
        inputs = json.loads((step / "inputs.json").read_text())["inputs"]
        model = json.loads((ci_out / "steps" / f"train-{inputs['model']}" / "inputs.json")
                           .read_text())["inputs"]["config"]["policy"]["kind"]
        kinds.setdefault(model, set()).add(inputs.get("sampler"))
    assert kinds["fm"] == {"native"} and kinds["actionflow"] == {None}
