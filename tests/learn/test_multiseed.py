"""Several seeds trained together: each seed's run is the run `train` gives it alone (to
float32 rounding), the same bits when run again, resumable alone, and bad groups refused."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from safetensors.torch import load_file

from kinbi.errors import ConfigError
from kinbi.learn.multiseed import train_seeds
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.train import TrainConfig, train

TINY = {"d_emb": 16, "heads": 2, "layers": 1}


def _configs(lift2, root, kind, seeds=(0, 1), epochs=2):
    base = TrainConfig(lift2, root / "x", PolicyConfig(kind=kind, **TINY), epochs=epochs,
                       batch_size=16, warmup_epochs=1)
    return [dataclasses.replace(base, seed=s, out=root / f"seed-{s}") for s in seeds]


@pytest.mark.parametrize("kind", ["dp", "actionflow"])
def test_each_seed_is_its_own_run(lift2, tmp_path, kind):
    together = train_seeds(_configs(lift2, tmp_path / "multi", kind))
    for config, got in zip(_configs(lift2, tmp_path / "single", kind), together, strict=True):
        alone = train(config, progress=False)
        assert got["steps"] == alone["steps"] and got["seed"] == config.seed
        assert got["losses"] == pytest.approx(alone["losses"], rel=1e-4, abs=1e-6)
        assert got["final_ema_loss"] == pytest.approx(alone["final_ema_loss"], rel=1e-4)
        a = load_file(str(tmp_path / "multi" / f"seed-{config.seed}" / "ema.safetensors"))
        b = load_file(str(config.out / "ema.safetensors"))
        for k in b:
            assert torch.allclose(a[k].double(), b[k].double(), rtol=1e-4, atol=1e-5), k
    seeds = [r["losses"] for r in together]
    assert seeds[0] != seeds[1]  # their own data order, noise and initial weights


def test_the_same_seeds_together_give_the_same_bits_and_resume_alone(lift2, tmp_path):
    first = _configs(lift2, tmp_path / "a", "fm")
    again = _configs(lift2, tmp_path / "b", "fm")
    train_seeds(first)
    train_seeds(again)
    for c1, c2 in zip(first, again, strict=True):
        for name in ("model.safetensors", "ema.safetensors", "train_state.safetensors"):
            assert (c1.out / name).read_bytes() == (c2.out / name).read_bytes(), name
    # a seed's run directory is an ordinary one: `train` continues it alone
    longer = dataclasses.replace(first[1], epochs=3)
    r = train(longer, progress=False)
    assert r["epochs"] == 3 and json.loads((longer.out / "train_state.json").read_text())[
        "epoch"] == 3


def test_bad_groups_are_refused(lift2, tmp_path):
    configs = _configs(lift2, tmp_path, "fm")
    with pytest.raises(ConfigError, match="share every setting"):
        train_seeds([configs[0], dataclasses.replace(configs[1], lr=1e-3)])
    with pytest.raises(ConfigError, match="distinct"):
        train_seeds([configs[0], dataclasses.replace(configs[1], seed=0)])
    with pytest.raises(ConfigError, match="one --out each"):
        train_seeds([configs[0], dataclasses.replace(configs[1], out=configs[0].out)])
    drop = [dataclasses.replace(c, policy=dataclasses.replace(c.policy, dropout=0.1))
            for c in configs]
    with pytest.raises(ConfigError, match="dropout"):
        train_seeds(drop)
    assert not any(c.out.exists() for c in configs)


def test_the_command_line_trains_seeds_together(lift2, tmp_path, capsys):
    from kinbi.cli import main

    out = tmp_path / "runs"
    assert main(["train", "--dataset", str(lift2), "--policy", "fm", "--out", str(out),
                 "--seeds", "3", "5", "--epochs", "1", "--batch-size", "16", "--d-emb", "16",
                 "--heads", "2", "--layers", "1", "--quiet"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["seed-3", "seed-5"]
    state = json.loads((out / "seed-5" / "train_state.json").read_text())
    assert state["config"]["seed"] == 5 and state["epoch"] == 1
    assert "seed-3: " in capsys.readouterr().out
    assert main(["train", "--dataset", str(lift2), "--policy", "fm", "--out", str(out),
                 "--seeds", "1", "1"]) == 2


def test_bench_seeds_reports_the_ratio_to_one_seed():
    from kinbi.bench.train import bench_seeds

    r = bench_seeds("fm", seeds=2, batch_size=8, repeats=2, network=TINY)
    assert r["samples_per_s"] == pytest.approx(2 * 8 / (r["step_ms"] / 1e3))
    assert r["speedup"] == pytest.approx(r["samples_per_s"] / r["single_samples_per_s"])
