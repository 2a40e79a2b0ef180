"""``kinbi experiment``: runs through the shared cache, repeatable --transform, bad input."""

from __future__ import annotations

import json

import pytest

from kinbi.cli import main


def test_cli_adds_a_transform_and_reuses_everything_else(invariance_run, ci_out, capsys):
    log = ci_out / "steps.log"
    before = len(log.read_text().splitlines())
    assert main(["experiment", "invariance", "--preset", "ci", "--out", str(ci_out),
                 "--transform", "0 0.2 0 30", "--transform", "0 -0.35 0 -90"]) == 0
    new = [json.loads(line) for line in log.read_text().splitlines()[before:]]
    assert [s["kind"] for s in new] == ["eval"]  # only the one unseen transform
    out = capsys.readouterr().out
    assert "T(0 0.2 0 30)" in out and "lift_rotated" in out and "thesis 0.99" in out
    payload = json.loads((ci_out / "invariance.json").read_text())
    assert [r["setup"] for r in payload["results"]] == [
        "lift", "lift_rotated", "T(0 0.2 0 30)", "T(0 -0.35 0 -90)"]


@pytest.mark.parametrize("argv, message", [
    (["experiment", "robustness", "--preset", "ci"], "unknown study 'robustness'"),
    (["experiment", "sanity", "--preset", "gpu"], "unknown preset 'gpu'; valid: budget, ci, cpu"),
    (["experiment", "invariance", "--preset", "ci", "--transform", "1 2 3"], "x y z yaw_deg"),
    (["experiment", "sanity", "--preset", "ci", "--transform", "0 0 0 90"],
     "--transform applies to: invariance"),
    (["experiment", "sanity", "--preset", "ci", "--workers", "0"], "--workers must be in [1, "),
    (["experiment", "sanity", "--preset", "ci", "--tasks", "transport"],
     "sanity (ci) has no task 'transport'; it has: lift"),
    (["experiment", "sanity", "--preset", "ci", "--policies", "bc", "fm"],
     "has no policy 'bc'; it has: actionflow, fm"),
    (["experiment", "sanity", "--preset", "ci", "--seeds", "3"],
     "sanity (ci) has no seed 3; it has: 0"),
    (["experiment", "sanity", "--preset", "ci", "--seeds", "zero"], "--seeds"),
])
def test_bad_input_one_line_exit_2_nothing_written(argv, message, tmp_path, capsys):
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()
