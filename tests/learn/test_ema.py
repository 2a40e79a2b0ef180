"""The weight average: warm-up schedule, share of the initialisation, the trainer's use of
it, and the raw / evaluated losses on fixed windows in the log."""

from __future__ import annotations

import csv
import shutil

import pytest
import torch
from safetensors.torch import load_file

from kinbi.errors import ConfigError
from kinbi.learn.ema import WeightEMA, ema_decay, initialisation_share
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.train import MonitorBatches, TrainConfig, policy_for_dataset, train

TINY = {"d_emb": 16, "heads": 2, "layers": 1}


def _share_after(updates: int, power: float, max_decay: float = 0.999) -> float:
    """The EMA of a module whose weights start at 1 and are 0 after every update: what is
    left of the initialisation, measured through the trainer's own update."""
    module = torch.nn.Linear(3, 2)
    with torch.no_grad():
        for p in module.parameters():
            p.fill_(1.0)
    ema = WeightEMA(module, max_decay, power)
    with torch.no_grad():
        for p in module.parameters():
            p.zero_()
    for k in range(updates):
        ema.update(k)
    return max(float(v.abs().max()) for v in ema.state.values())


@pytest.mark.parametrize("updates", [1, 10, 300, 1500])
def test_warm_up_leaves_no_share_of_the_initialisation(updates):
    assert _share_after(updates, 0.75) < 1e-3
    assert initialisation_share(updates, 0.999, 0.75) == 0.0


def test_constant_decay_keeps_the_initialisation_it_was_measured_to():
    # the bug the warm-up fixes: 0.999^1500 = 22 % of the random weights after 1 500 steps
    assert _share_after(1500, 0.0) == pytest.approx(0.999 ** 1500, rel=1e-3)
    assert 0.2 < initialisation_share(1500, 0.999, 0.0) < 0.23
    assert 0.07 < initialisation_share(2500, 0.999, 0.0) < 0.09


def test_schedule_starts_at_zero_grows_and_is_capped():
    betas = [ema_decay(k, 0.999, 0.75) for k in range(20_000)]
    assert betas[0] == 0.0 and all(b <= 0.999 for b in betas)
    assert all(a <= b for a, b in zip(betas, betas[1:], strict=False))
    assert betas[1] == pytest.approx(1 - 2 ** -0.75)
    assert betas[-1] == 0.999 and ema_decay(5, 0.9, 0.0) == 0.9


def test_integer_buffers_are_copied_not_averaged():
    module = torch.nn.BatchNorm1d(2)  # num_batches_tracked: an integer buffer
    ema = WeightEMA(module, 0.999, 0.75)
    module.num_batches_tracked += 7
    ema.update(0)
    assert int(ema.state["num_batches_tracked"]) == 7


def _final_distance(lift2, out, power):
    """|EMA − final raw weights| / |initial − final raw weights| over all float tensors."""
    config = TrainConfig(lift2, out, PolicyConfig(kind="fm", **TINY), epochs=2,
                         batch_size=16, warmup_epochs=0, ema_power=power)
    summary = train(config, progress=False)
    initial = policy_for_dataset(config.policy, _data(lift2, config), 0)[0].state_dict()
    raw, ema = load_file(str(out / "model.safetensors")), load_file(str(out / "ema.safetensors"))
    num = sum(float((ema[k] - raw[k]).square().sum()) for k in raw if raw[k].is_floating_point())
    den = sum(float((initial[k] - raw[k]).square().sum()) for k in raw
              if raw[k].is_floating_point())
    return (num / den) ** 0.5, summary


def _data(path, config):
    from kinbi.learn.data import WindowConfig, WindowDataset
    from kinbi.learn.policies.registry import data_form

    pc = config.policy
    return WindowDataset(path, WindowConfig(pc.obs_horizon, pc.pred_horizon,
                                            data_form(pc.kind).name, config.demos))


def test_trained_ema_follows_the_weights_with_warm_up(lift2, tmp_path):
    warm, summary = _final_distance(lift2, tmp_path / "warm", 0.75)
    constant, _ = _final_distance(lift2, tmp_path / "constant", 0.0)
    steps = summary["steps"]
    # a constant 0.999 is still (almost) the initialisation after these few steps
    assert constant > 0.9 and warm < 0.5, (warm, constant, steps)
    # the log: raw and evaluated losses on the fixed windows, every epoch
    rows = list(csv.DictReader((tmp_path / "warm" / "log.csv").open()))
    assert len(rows) == 2 and all(float(r["ema_monitor_loss"]) > 0 for r in rows)
    assert summary["final_ema_loss"] == pytest.approx(float(rows[-1]["ema_monitor_loss"]),
                                                      rel=1e-5)
    assert summary["final_monitor_loss"] == pytest.approx(float(rows[-1]["monitor_loss"]),
                                                          rel=1e-5)


def test_monitor_losses_are_those_of_the_weights_they_name(lift2, tmp_path):
    config = TrainConfig(lift2, tmp_path / "m", PolicyConfig(kind="dp", **TINY), epochs=1,
                         batch_size=16, warmup_epochs=0)
    data = _data(lift2, config)
    a, _, _ = policy_for_dataset(config.policy, data, 0)
    b, _, _ = policy_for_dataset(config.policy, data, 1)
    monitor = MonitorBatches(data, 16, a, torch.device("cpu"))
    ema = WeightEMA(a, 0.999, 0.75, state={k: v.clone() for k, v in b.state_dict().items()})
    got = monitor.losses(a, ema)
    same = MonitorBatches(data, 16, a, torch.device("cpu"))  # fixed: the same windows, noise
    assert same.losses(a, None)["monitor_loss"] == got["monitor_loss"]
    swapped = monitor.losses(b, None)["monitor_loss"]
    assert got["ema_monitor_loss"] == pytest.approx(swapped, rel=1e-6)
    assert got["monitor_loss"] != pytest.approx(got["ema_monitor_loss"], rel=1e-3)
    assert a.training  # left in the mode it was in


def test_bad_ema_power_is_refused(lift2, tmp_path):
    for bad in (-0.5, float("nan"), 11.0):
        with pytest.raises(ConfigError, match="ema_power"):
            TrainConfig(lift2, tmp_path / "x", ema_power=bad)


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                    reason="torch.compile's CPU backend needs a C compiler")
def test_compiled_training_follows_the_eager_losses(lift2, tmp_path):
    """``compile=True``: the same run to float32 rounding (a few steps of a tiny network)."""
    losses = {}
    for compiled in (False, True):
        config = TrainConfig(lift2, tmp_path / f"c{compiled}", PolicyConfig(kind="fm", **TINY),
                             epochs=1, batch_size=16, warmup_epochs=0, compile=compiled)
        losses[compiled] = train(config, progress=False)["losses"]
    assert len(losses[True]) == len(losses[False]) >= 3
    assert losses[True] == pytest.approx(losses[False], rel=1e-4)
