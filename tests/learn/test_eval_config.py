"""Evaluation's one config and its result (kinbi.learn.eval_config, kinbi.learn.evaluate):
the record is the format ``kinbi eval --json`` and the study steps wrote before (keys in
order), a journal written before stands for its seeds, and every shard carries the
config it was asked with. The driver is exercised here without a checkpoint (rollouts
faked or journaled); the rollouts themselves: test_batched_eval.py, test_video.py."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from kinbi.errors import ConfigError
from kinbi.learn import evaluate as evaluate_module
from kinbi.learn.eval_config import EvalConfig, parse_transform, transform_entries
from kinbi.learn.evaluate import EvalResult, evaluate, run_evaluation

RECORD_KEYS = ["checkpoint", "task", "arm", "episodes", "action_horizon", "success_rate",
               "ci95", "seeds", "success", "lengths", "failures", "pose_limits",
               "actions_sha256", "video", "video_error", "sampler", "device", "executor",
               "shards", "retried", "batch", "control_steps", "policy_ms_per_step",
               "sim_ms_per_step", "seconds"]
"""The record's keys in their order (eval steps' records and ``--json`` files hold them
so; the order is part of their bytes)."""


def _row(seed: int, success: bool) -> dict:
    return {"seed": seed, "success": success, "length": 10 + seed % 3,
            "failure": None if success else "cup raised 0.0 cm of 10", "seconds": 0.5,
            "sampler": "native", "device": "cpu", "actions_sha256": f"{seed:064x}"}


def test_the_record_has_the_formats_keys_in_order_and_lists():
    r = EvalResult("ck", None, None, 2, None, 0.5, (0.1, 0.9), (3, 4), (True, False),
                   (10, 11), (None, "why"), "thesis", ("a", "b"), None, None, "native",
                   "cpu", "local", 1, 0, 2, 21, 0.25, 0.75, 1.5)
    d = r.to_json()
    assert list(d) == RECORD_KEYS
    assert d["ci95"] == [0.1, 0.9] and d["seeds"] == [3, 4] and d["failures"] == [None, "why"]
    assert json.dumps(d).startswith('{"checkpoint": "ck", "task": null, "arm": null, '
                                    '"episodes": 2, "action_horizon": null, '
                                    '"success_rate": 0.5, "ci95": [0.1, 0.9], "seeds": [3, 4]')


def test_every_shard_carries_the_config_and_the_record_gathers_them(monkeypatch, tmp_path):
    jobs = []

    def fake_roll_out(job):
        jobs.append(job)
        return ([_row(s, s % 2 == 0) for s in job.seeds],
                {"policy_s": 0.1, "sim_s": 0.3, "control_steps": 40, "policy_calls": 4})

    monkeypatch.setattr(evaluate_module, "roll_out", fake_roll_out)
    config = EvalConfig(tmp_path / "ck", 4, seed=6, transform="0.1 0 0 90", device="auto",
                        batch=3, video=tmp_path / "first.mp4")
    r = run_evaluation(config)
    assert [j.config for j in jobs] == [replace(config, device="cpu")]  # auto resolved here
    assert jobs[0].seeds == (6, 7, 8, 9) and jobs[0].video
    d = r.to_json()
    assert list(d) == RECORD_KEYS and d == evaluate(**{
        "checkpoint": config.checkpoint, "episodes": 4, "seed": 6, "transform": "0.1 0 0 90",
        "batch": 3, "video": tmp_path / "first.mp4"}) | {"seconds": d["seconds"]}
    assert (d["checkpoint"], d["seeds"], d["success"]) == \
        (str(tmp_path / "ck"), [6, 7, 8, 9], [True, False, True, False])
    assert (d["success_rate"], d["shards"], d["batch"], d["device"]) == (0.5, 1, 3, "cpu")
    assert d["video"] == str(tmp_path / "first.mp4") and d["video_error"] is None
    assert d["control_steps"] == 40 and d["policy_ms_per_step"] == pytest.approx(2.5)


def test_a_journal_written_before_stands_for_its_seeds(monkeypatch, tmp_path):
    """A shard file as evaluations wrote it before the config was one object (a study's
    eval step: the identity transform's entries, no video size): the same evaluation run
    again rolls out nothing and reports the journaled episodes."""
    def no_rollouts(job):
        raise AssertionError("a journaled seed was rolled out again")

    monkeypatch.setattr(evaluate_module, "roll_out", no_rollouts)
    ck, journal = tmp_path / "checkpoint", tmp_path / "shards"
    journal.mkdir()
    job = {"checkpoint": str(ck), "task": "lift", "backend": "osc",
           "transform": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
           "action_horizon": None, "video_size": None,
           "options": {"native": True, "compile": False, "native_threads": 1},
           "device": "cpu", "horizon": None, "pose_limits": "thesis", "arm": None}
    rows = [_row(100000, False), _row(100001, True)]
    (journal / "shard-000000100000-2.json").write_text(json.dumps(
        {"job": job, "rows": rows, "timing": {"policy_s": 0.0, "sim_s": 0.0,
                                              "control_steps": 300, "policy_calls": 19}}))
    r = run_evaluation(EvalConfig(ck, 2, seed=100000, task="lift", backend="osc",
                                  transform=parse_transform(None), journal=journal))
    assert (r.shards, r.seeds, r.success) == (0, (100000, 100001), (False, True))
    assert r.actions_sha256 == tuple(row["actions_sha256"] for row in rows)
    with pytest.raises(AssertionError, match="rolled out again"):  # another transform
        run_evaluation(EvalConfig(ck, 2, seed=100000, task="lift", backend="osc",
                                  transform="0 0 0 10", journal=journal))


def test_a_transform_as_text_or_se3_and_bad_text_refused_before_any_rollout():
    T = parse_transform("0.1 -0.2 0 90")
    assert transform_entries("0.1 -0.2 0 90") == transform_entries(T)
    assert transform_entries(None) is None and transform_entries("") == \
        (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="x y z yaw_deg"):
        run_evaluation(EvalConfig("no-checkpoint", 1, transform="1 2"))
