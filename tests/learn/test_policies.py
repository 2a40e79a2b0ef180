"""Diffusion Policy and Flow Matching: learning, checkpoints, resume, evaluation, bad input."""

import json

import numpy as np
import pytest
import torch

from kinbi.cli import main
from kinbi.errors import ConfigError
from kinbi.learn.checkpoint import CheckpointError, load_policy
from kinbi.learn.evaluate import evaluate, parse_transform, wilson_interval
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.policies.registry import build_policy
from kinbi.learn.train import TrainConfig, train

TINY = dict(d_emb=32, heads=2, layers=1, inference_steps=4)


@pytest.mark.parametrize("kind", ["dp", "fm"])
def test_each_vector_policy_overfits_a_tiny_dataset(kind):
    """Four windows: the loss on fixed noise and times falls at least tenfold."""
    torch.manual_seed(0)
    policy = build_policy(PolicyConfig(kind=kind, d_emb=32, heads=2, layers=1),
                          {"obs_dim": 10, "action_dim": 14})
    tiny = {"obs": torch.randn(4, 4, 10), "action": torch.rand(4, 8, 14) * 2 - 1}
    batch = {k: v.repeat(16, 1, 1) for k, v in tiny.items()}  # many noise draws per step

    def held_out() -> float:
        with torch.no_grad():
            return policy(batch, torch.Generator().manual_seed(123)).item()

    before = held_out()
    opt = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(250):
        loss = policy(batch, g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert held_out() < before / 10
    chunk = policy.eval().sample({"obs": tiny["obs"][:2]}, g)["action"]
    assert chunk.shape == (2, 8, 14) and torch.isfinite(chunk).all()


def test_policy_config_rejects_impossible_horizons():
    with pytest.raises(ConfigError, match="exceeds"):
        PolicyConfig(action_horizon=9, pred_horizon=8)
    with pytest.raises(ConfigError):
        PolicyConfig(d_emb=30, heads=4)
    with pytest.raises(ConfigError):
        PolicyConfig(inference_steps=0)


def test_checkpoint_round_trip_resume_and_evaluation(lift2, tmp_path, monkeypatch):
    import kinbi.learn.train as trainer

    def config(out):
        return TrainConfig(lift2, out, PolicyConfig(kind="fm", **TINY), epochs=3,
                           batch_size=32, warmup_epochs=1)
    full = train(config(tmp_path / "full"), progress=False)
    # the same run killed after its first epoch's checkpoint, then run again
    save = trainer._save

    class Killed(Exception):
        pass

    def save_then_die(*args, **kwargs):
        save(*args, **kwargs)
        raise Killed
    monkeypatch.setattr(trainer, "_save", save_then_die)
    with pytest.raises(Killed):
        train(config(tmp_path / "resumed"), progress=False)
    monkeypatch.setattr(trainer, "_save", save)
    rest = train(config(tmp_path / "resumed"), progress=False)
    per_epoch = len(full["losses"]) // 3
    assert rest["losses"] == full["losses"][per_epoch:]  # bit for bit
    # checkpoints: safetensors + JSON, identical predictions after loading
    out = tmp_path / "full"
    a, b = load_policy(out), load_policy(out)
    obs = torch.randn(1, 4, a.policy.obs_dim)
    x = a.policy.sample({"obs": obs}, torch.Generator().manual_seed(3))["action"]
    y = b.policy.sample({"obs": obs}, torch.Generator().manual_seed(3))["action"]
    assert torch.equal(x, y)
    assert not list(out.glob("*.pt")) and (out / "model.safetensors").is_file()
    with pytest.raises(CheckpointError, match="'fm' policy, not 'dp'"):
        load_policy(out, kind="dp")
    # a short evaluation: JSON fields and a Wilson interval
    r = evaluate(out, 1, seed=0)
    assert r["episodes"] == 1 and set(r) >= {"success_rate", "episodes", "ci95"}
    assert 0.0 <= r["ci95"][0] <= r["success_rate"] <= r["ci95"][1] <= 1.0


def test_corrupt_checkpoint_and_too_small_dataset(lift2, tmp_path, capsys):
    out = tmp_path / "c"
    train(TrainConfig(lift2, out, PolicyConfig(kind="dp", **TINY), epochs=1, batch_size=32,
                      ema_decay=0.0), progress=False)
    (out / "model.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_policy(out)
    with pytest.raises(CheckpointError, match="no policy.json"):
        load_policy(tmp_path)
    with pytest.raises(ConfigError, match="fewer than one batch"):
        train(TrainConfig(lift2, tmp_path / "d", PolicyConfig(kind="fm", **TINY),
                          batch_size=100_000), progress=False)
    assert main(["eval", "--checkpoint", str(tmp_path), "--episodes", "1"]) == 2
    assert "no policy.json" in capsys.readouterr().err


def test_wilson_interval_and_transform_parsing():
    assert wilson_interval(50, 50)[1] == 1.0 and wilson_interval(0, 50)[0] == 0.0  # exact
    assert wilson_interval(50, 50)[0] == pytest.approx(0.9287, abs=1e-4)
    lo, hi = wilson_interval(90, 100)
    assert lo == pytest.approx(0.8256, abs=1e-3) and hi == pytest.approx(0.9448, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)
    T = parse_transform("0.1 -0.2 0 90")
    assert np.allclose(T.translation, [0.1, -0.2, 0]) and np.allclose(T.rotation[:, 0], [0, 1, 0])
    with pytest.raises(ConfigError):
        parse_transform("1 2")


def test_config_fields_of_older_checkpoints_and_model_identity(lift2, tmp_path):
    """A checkpoint written before ``ipa`` existed holds the point IPA; the model identity
    (the studies' cache keys) names ``ipa`` / ``noise`` only where they change the model."""
    legacy = {k: v for k, v in PolicyConfig(kind="actionflow").to_dict().items()
              if k not in ("ipa", "noise")}
    assert PolicyConfig.from_dict(legacy).ipa == "points"
    assert PolicyConfig.from_dict(PolicyConfig(kind="actionflow").to_dict()).ipa == "thesis"
    for kind in ("dp", "fm", "noipa"):
        assert set(PolicyConfig(kind=kind).model_fields()) == set(legacy)
    assert set(PolicyConfig(kind="actionflow", ipa="points").model_fields()) == set(legacy)
    assert PolicyConfig(kind="actionflow").model_fields()["ipa"] == "thesis"
    assert PolicyConfig(kind="noipa", noise="thesis").model_fields()["noise"] == "thesis"
    assert "noise" not in PolicyConfig(kind="fm", noise="thesis").model_fields()
    thesis = tmp_path / "thesis"  # the default: recorded, and loaded as the frame attention
    train(TrainConfig(lift2, thesis, PolicyConfig(kind="actionflow", **TINY),
                      epochs=1, batch_size=32), progress=False)
    assert json.loads((thesis / "policy.json").read_text())["config"]["ipa"] == "thesis"
    assert type(load_policy(thesis).policy.encoder.blocks[0].attn).__name__ == "FrameAttention"
    out = tmp_path / "points"
    train(TrainConfig(lift2, out, PolicyConfig(kind="actionflow", ipa="points", **TINY),
                      epochs=1, batch_size=32), progress=False)
    assert json.loads((out / "policy.json").read_text())["config"]["ipa"] == "points"
    meta = json.loads((out / "policy.json").read_text())
    del meta["config"]["ipa"], meta["config"]["noise"]  # as written before the fields
    (out / "policy.json").write_text(json.dumps(meta))
    bundle = load_policy(out)
    assert bundle.policy.config.ipa == "points"
    assert type(bundle.policy.encoder.blocks[0].attn).__name__ == "InvariantPointAttention"


def test_network_sizes_from_the_command_line_reach_the_checkpoint(lift2, tmp_path):
    """``kinbi train --d-emb --heads --layers --dropout --train-steps --inference-steps
    --warmup-epochs --ema-decay``: the run's policy.json holds them, the network has that
    shape, and the EMA decay given is the one in the training state."""
    out = tmp_path / "sized"
    assert main(["train", "--dataset", str(lift2), "--policy", "dp", "--out", str(out),
                 "--epochs", "1", "--batch-size", "32", "--d-emb", "24", "--heads", "3",
                 "--layers", "2", "--dropout", "0.1", "--train-steps", "50",
                 "--inference-steps", "5", "--warmup-epochs", "0", "--ema-decay", "0.9",
                 "--quiet"]) == 0
    config = json.loads((out / "policy.json").read_text())["config"]
    assert {k: config[k] for k in ("d_emb", "heads", "layers", "dropout", "train_steps",
                                   "inference_steps")} == {
        "d_emb": 24, "heads": 3, "layers": 2, "dropout": 0.1, "train_steps": 50,
        "inference_steps": 5}
    policy = load_policy(out).policy
    blocks = [m for m in policy.modules() if isinstance(m, torch.nn.TransformerDecoderLayer)]
    assert len(blocks) == 2
    assert {(b.self_attn.embed_dim, b.self_attn.num_heads) for b in blocks} == {(24, 3)}
    assert {b.dropout.p for b in blocks} == {0.1}
    state = json.loads((out / "train_state.json").read_text())
    assert state["config"]["ema_decay"] == 0.9 and state["config"]["warmup_epochs"] == 0
