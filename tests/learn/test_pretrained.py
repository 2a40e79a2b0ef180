"""The policies that ship with kinbi: each loads by name, holds the weights its provenance
records, and solves its task on held-out seeds."""

from __future__ import annotations

import pytest
from safetensors.torch import load_file

from kinbi.cli import main
from kinbi.errors import UnknownNameError
from kinbi.learn.checkpoint import load_policy, tensors_sha256
from kinbi.learn.evaluate import evaluate
from kinbi.learn.pretrained import CATALOGUE, HERE, names, provenance, resolve_checkpoint

SHIPPED = names()


def test_every_catalogued_policy_ships():
    assert SHIPPED and set(SHIPPED) <= set(CATALOGUE)


@pytest.mark.parametrize("name", SHIPPED)
def test_a_shipped_policy_loads_matches_its_hash_and_solves_its_task(name):
    record = provenance(name)
    bundle = load_policy(f"pretrained:{name}")
    assert bundle.policy.config.kind == record["kind"] == record["policy"].partition("[")[0]
    assert {k: record[k] for k in CATALOGUE[name]} == CATALOGUE[name]  # built from its cell
    weights = load_file(str(HERE / name / "ema.safetensors"))
    assert tensors_sha256(weights) == record["weights_sha256"]
    assert record["success"]["episodes"] >= 50 and record["success"]["rate"] >= 0.8
    assert record["steps"] > 0 and record["core_minutes"] > 0 and record["dataset_sha256"]
    r = evaluate(f"pretrained:{name}", 5, seed=100_000)
    assert r["episodes"] == 5 and sum(r["success"]) >= 3, r["success"]


def test_names_that_ship_nothing_are_refused(capsys):
    with pytest.raises(UnknownNameError, match="unknown pretrained policy 'ghost'"):
        resolve_checkpoint("pretrained:ghost")
    assert main(["eval", "--checkpoint", "pretrained:ghost", "--episodes", "1"]) == 2
    assert "valid: " in capsys.readouterr().err


def test_the_list_names_each_with_its_success(capsys):
    assert main(["pretrained", "list"]) == 0
    out = capsys.readouterr().out
    for name in SHIPPED:
        s = provenance(name)["success"]
        assert f"pretrained:{name}" in out and f"{s['successes']}/{s['episodes']}" in out


def test_the_policy_api_takes_a_pretrained_name():
    from kinbi.learn import load_policy as load

    policy = load("pretrained:actionflow-lift")
    env = policy.make_env()
    obs, _ = env.reset(seed=100_000)
    policy.reset(seed=100_000)
    assert policy.select_action(obs).shape == (2, 8)


def test_the_policy_demo_shows_the_pose_policy_moving_with_the_scene():
    import subprocess
    import sys
    from pathlib import Path

    demo = Path(__file__).parents[2] / "demos" / "policy_lift.py"
    out = subprocess.run([sys.executable, str(demo), "--episodes", "3"], capture_output=True,
                         text=True, timeout=300, check=True).stdout.splitlines()
    assert len(out) == 2 and "on lift:" in out[0] and "moved by T(0 -0.35 0 -90)" in out[1]
    rates = [line.split(": ")[1].split(" ")[0] for line in out]
    assert rates[0] == rates[1] == "3/3", out


def test_the_viewer_takes_a_pretrained_name():
    from kinbi.viewer.sources import PolicySource

    source = PolicySource("pretrained:actionflow-lift")
    assert source.task == "lift" and source.checkpoint == HERE / "actionflow-lift"
