"""The transfer study (issue 20, point 4): a policy trained on Panda data rolls out unchanged
on every other registered arm, on a mixed rig and with the other tracker; the Panda's row is
the invariance study's own evaluation step."""

from __future__ import annotations

import json

import pytest
from test_experiment_studies import check_outputs, executed

from kinbi.errors import KinbiError
from kinbi.experiments import run_study
from kinbi.experiments.steps import arm_fingerprint
from kinbi.experiments.transfer import ARMS, SETUPS


def test_transfer_ci_reuses_the_invariance_model_and_runs_every_setup(invariance_run, ci_out):
    before = {(s["kind"], s["key"]) for s in executed(ci_out)}
    r = run_study("transfer", "ci", ci_out)
    check_outputs(ci_out, r, "transfer")
    assert [row["setup"] for row in r["results"]] == ["lift", *(s.label for s in SETUPS)]
    new = [s for s in executed(ci_out) if (s["kind"], s["key"]) not in before]
    # the dataset, the model and the Panda's evaluation come from the invariance study
    assert [s["kind"] for s in new] == ["eval"] * len(SETUPS)
    assert r["models"][0]["key"] == invariance_run["models"][0]["key"]
    records = {e["setup"]: e for e in r["episodes"]}
    panda = next(e for e in invariance_run["episodes"] if e["setup"] == "lift")
    assert records["lift"]["key"] == panda["key"]
    for setup in SETUPS:  # every setup ran its own episodes, on its own rig and tracker
        done = json.loads((ci_out / "steps" / f"eval-{records[setup.label]['key']}"
                           / "done.json").read_text())
        assert done["arm"] == setup.arm
        if setup.arm is not None:  # the key names the arm's description, not only its name
            inputs = json.loads((ci_out / "steps" / f"eval-{records[setup.label]['key']}"
                                 / "inputs.json").read_text())["inputs"]
            assert inputs["arm_spec"] == arm_fingerprint(setup.arm)
        assert done["backend"] == (setup.backend or "osc")
        assert len(done["lengths"]) == 2 and all(n >= 1 for n in done["lengths"])
    assert set(ARMS) <= set(records)


def test_eval_on_an_unknown_arm_is_one_line(tmp_path, capsys):
    from kinbi.cli import main

    assert main(["eval", "--checkpoint", str(tmp_path / "none"), "--arm", "kuka"]) == 2
    err = capsys.readouterr().err
    assert "kuka" in err and err.count("\n") == 1
    with pytest.raises(KinbiError, match="mixed rig"):
        from kinbi.learn.evaluate import evaluate

        evaluate(tmp_path / "none", 1, arm="panda+")


def test_transfer_ik_trains_on_ik_data_and_runs_with_both_trackers(ci_out):
    r = run_study("transfer_ik", "ci", ci_out)
    check_outputs(ci_out, r, "transfer_ik")
    assert [row["setup"] for row in r["results"]] == ["ik", "osc"]
    inputs = json.loads((ci_out / "steps" / f"collect-{r['datasets']['lift']['key']}"
                         / "inputs.json").read_text())
    assert inputs["inputs"]["backend"] == "ik"
    for e in r["episodes"]:
        done = json.loads((ci_out / "steps" / f"eval-{e['key']}" / "done.json").read_text())
        assert done["backend"] == e["setup"]


def test_an_arms_fingerprint_follows_its_description(monkeypatch):
    import dataclasses

    import kinbi.robots.spec as spec

    ur5 = arm_fingerprint("ur5")
    assert ur5 == arm_fingerprint("ur5") != arm_fingerprint("xarm7")
    assert arm_fingerprint("panda+ur5") not in (ur5, arm_fingerprint("panda"))
    moved = dataclasses.replace(spec.get_arm("ur5"), base_offset=(0.01, 0.0, 0.0))
    real = spec.get_arm
    monkeypatch.setattr(spec, "get_arm", lambda name: moved if name == "ur5" else real(name))
    assert arm_fingerprint("ur5") != ur5
