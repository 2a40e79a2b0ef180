"""Torch devices on a machine without a GPU: explicit cpu, auto, an unavailable CUDA refused
in one line; bf16 autocast training; checkpoints that load whatever device made them; the
device-resident training set gives the DataLoader's batches."""

import json

import pytest
import torch

from kinbi.cli import main
from kinbi.errors import ConfigError
from kinbi.learn.batches import normalised
from kinbi.learn.checkpoint import load_policy
from kinbi.learn.data import WindowConfig, WindowDataset
from kinbi.learn.devices import available_devices, resolve_device
from kinbi.learn.evaluate import evaluate
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.train import RankBatches, TrainConfig, resident_windows, train

NO_CUDA = pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
TINY = dict(d_emb=16, heads=2, layers=1, inference_steps=2)


def test_device_names():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(" CPU ") == torch.device("cpu")
    assert "cpu" in available_devices()
    with pytest.raises(ConfigError, match=r"unknown device 'tpu'; valid: auto, cpu, cuda"):
        resolve_device("tpu")
    with pytest.raises(ConfigError, match="unknown device 'cuda:x'"):
        resolve_device("cuda:x")


@NO_CUDA
def test_auto_is_the_cpu_and_cuda_is_refused_without_a_gpu():
    assert resolve_device("auto") == torch.device("cpu")
    for name in ("cuda", "cuda:1"):
        with pytest.raises(ConfigError, match=f"device '{name}' is not available here; "
                                              "available: cpu"):
            resolve_device(name)


@NO_CUDA
def test_the_cli_refuses_an_unavailable_device_in_one_line(lift2, tmp_path, capsys):
    for argv in (["train", "--dataset", str(lift2), "--out", str(tmp_path / "run"),
                  "--device", "cuda", "--epochs", "1"],
                 ["bench", "policy", "--policies", "fm", "--device", "cuda:0"]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "'cuda" in err and "available: cpu" in err, err
    assert not (tmp_path / "run").exists()  # refused before any work


@pytest.mark.parametrize("kind", ["fm", "actionflow"])
def test_bf16_autocast_trains_with_a_finite_loss(lift2, tmp_path, kind):
    config = PolicyConfig(kind=kind, **TINY)
    r = train(TrainConfig(lift2, tmp_path / kind, config, epochs=1, batch_size=32,
                          precision="bf16", device="cpu"), progress=False)
    assert r["steps"] > 0 and all(torch.isfinite(torch.tensor(r["losses"])))
    meta = json.loads((tmp_path / kind / "policy.json").read_text())
    assert meta["precision"] == "bf16" and meta["trained_on"] == "cpu"
    weights = load_policy(tmp_path / kind).policy.state_dict()
    assert all(v.dtype in (torch.float32, torch.int64) for v in weights.values())  # fp32 master
    with pytest.raises(ConfigError, match="unknown precision 'fp8'"):
        TrainConfig(lift2, tmp_path / "x", config, precision="fp8")


def test_a_checkpoint_from_another_device_loads_and_evaluates_on_the_cpu(lift2, tmp_path):
    """Weights are stored device-free; a policy.json that says it was trained on cuda:1
    (as a GPU run writes it) loads on the CPU and evaluates."""
    out = tmp_path / "fm"
    train(TrainConfig(lift2, out, PolicyConfig(kind="fm", **TINY), epochs=1, batch_size=32),
          progress=False)
    meta = json.loads((out / "policy.json").read_text())
    meta["trained_on"] = "cuda:1"
    (out / "policy.json").write_text(json.dumps(meta))
    bundle = load_policy(out, device="cpu")
    assert all(t.device.type == "cpu" for t in bundle.policy.state_dict().values())
    r = evaluate(out, 2, device="cpu", horizon=5)
    assert r["episodes"] == 2 and r["device"] == "cpu"


def test_resume_on_another_device_string_continues_the_run(lift2, tmp_path):
    """The device is not part of a run's identity: a run begun with --device cpu resumes
    with --device auto (here the CPU again) to the same weights as one uninterrupted run."""
    config = PolicyConfig(kind="fm", **TINY)
    straight = train(TrainConfig(lift2, tmp_path / "a", config, epochs=2, batch_size=32,
                                 device="cpu"), progress=False)
    train(TrainConfig(lift2, tmp_path / "b", config, epochs=1, batch_size=32, device="cpu"),
          progress=False)
    resumed = train(TrainConfig(lift2, tmp_path / "b", config, epochs=2, batch_size=32,
                                device="auto"), progress=False)
    assert resumed["losses"] == straight["losses"][-len(resumed["losses"]):]


@pytest.mark.parametrize("form", ["vector", "pose"])
def test_resident_windows_give_the_dataloaders_batches(lift2, form):
    data = WindowDataset(lift2, WindowConfig(4, 8, form))
    resident = resident_windows(data, torch.device("cpu"), force=True)
    for epoch in range(2):
        order = torch.Generator().manual_seed(epoch)
        loader = torch.utils.data.DataLoader(
            data, batch_sampler=RankBatches(data, 16, 0, 1, order), generator=order)
        expected = [normalised(b, data) for b in loader]
        order = torch.Generator().manual_seed(epoch)
        got = list(resident.batches(RankBatches(data, 16, 0, 1, order), order))
        assert len(got) == len(expected) > 1
        for a, b in zip(got, expected, strict=True):
            assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
