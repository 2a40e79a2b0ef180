"""Training a policy on a dataset: AdamW, warm-up + cosine schedule, EMA, CSV log,
safetensors checkpoints every epoch, bit-exact resume.

Determinism: the data order and the noise of epoch e come from generators seeded with
(seed, e), so a run resumed at an epoch boundary (weights, EMA, optimiser moments and the
step counter restored from the last checkpoint) continues with exactly the losses the
uninterrupted run would have had. Hyperparameters default to the thesis's appendix B:
AdamW lr 1e-4; flow policies β = (0.9, 0.95), weight decay 1e-4; Diffusion Policy weight
decay 1e-3 on the noise network and 1e-6 on the observation encoder; cosine schedule with
5 warm-up epochs; batch 128.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from safetensors.torch import load_file

from kinbi.errors import ConfigError
from kinbi.learn.checkpoint import (
    CheckpointError,
    PolicyBundle,
    _atomic_json,
    _atomic_tensors,
    build_policy,
    save_policy,
)
from kinbi.learn.data import WindowConfig, WindowDataset
from kinbi.learn.policies.base import PolicyConfig


@dataclass(frozen=True)
class TrainConfig:
    """One training run.

    Attributes:
        dataset: the HDF5 demonstrations.
        out: checkpoint directory (resumed if it holds a run with the same config).
        policy: the policy's configuration (kind, horizons, sizes).
        epochs, batch_size, lr, warmup_epochs: optimisation.
        demos: train on the first ``demos`` demonstrations (``None``: all).
        seed: data order, noise and initial weights.
        ema_decay: decay of the weight average (0: no EMA).
        eval_every, eval_episodes: rollouts every ``eval_every`` epochs (0: never); the
            best success rate's weights are kept in ``out/best``.
    """

    dataset: Path
    out: Path
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    epochs: int = 100
    batch_size: int = 128
    lr: float = 1e-4
    warmup_epochs: int = 5
    demos: int | None = None
    seed: int = 0
    ema_decay: float = 0.999
    eval_every: int = 0
    eval_episodes: int = 10

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or not self.lr > 0:
            raise ConfigError("epochs and batch_size must be >= 1 and lr > 0")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError(f"ema_decay must be in [0, 1), got {self.ema_decay}")

    def to_json(self) -> dict:
        d = asdict(self)
        d["dataset"], d["out"] = str(self.dataset), str(self.out)
        return d


def _form(kind: str) -> str:
    return "vector" if kind in ("dp", "fm") else "pose"


def _param_groups(policy, config: TrainConfig) -> list[dict]:
    if policy.config.kind != "dp":
        return [{"params": list(policy.parameters()), "weight_decay": 1e-4}]
    encoder = {id(p) for p in policy.net.obs_in.parameters()}
    return [{"params": [p for p in policy.parameters() if id(p) not in encoder],
             "weight_decay": 1e-3},
            {"params": [p for p in policy.parameters() if id(p) in encoder],
             "weight_decay": 1e-6}]


def _flat_optimizer(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    state = opt.state_dict()
    tensors = {f"state.{i}.{k}": v for i, s in state["state"].items() for k, v in s.items()
               if isinstance(v, torch.Tensor)}
    return tensors, {"param_groups": state["param_groups"]}


def _unflat_optimizer(tensors: dict[str, torch.Tensor], meta: dict) -> dict:
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        _, i, k = key.split(".", 2)
        state.setdefault(int(i), {})[k] = value
    return {"state": state, "param_groups": meta["param_groups"]}


def _lr_factor(step: int, warmup: int, total: int) -> float:
    if step < warmup:
        return (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


def _normalise(batch: dict, dataset: WindowDataset) -> dict:
    if dataset.config.form != "vector":
        return batch
    n = dataset.normalizer
    return {"obs": n.normalize("obs", batch["obs"]),
            "action": n.normalize("action", batch["action"])}


def train(config: TrainConfig, progress: bool = True) -> dict:
    """Train (or resume) and return a summary: epochs, final loss, samples/s, best eval."""
    from tqdm import tqdm

    pc = config.policy
    data = WindowDataset(config.dataset, WindowConfig(pc.obs_horizon, pc.pred_horizon,
                                                      _form(pc.kind), config.demos))
    if len(data) < config.batch_size:
        raise ConfigError(f"{config.dataset}: {len(data)} windows, fewer than one batch of "
                          f"{config.batch_size}")
    first = data[0]
    if data.config.form == "vector":
        sizes = {"obs_dim": first["obs"].shape[-1], "action_dim": first["action"].shape[-1]}
        keys = data.obs_keys
    else:
        sizes = {"poses": first["obs_poses"].shape[1],
                 "features": first["obs_features"].shape[2]}
        keys = tuple(data.pose_names)
    torch.manual_seed(config.seed)
    policy = build_policy(pc, sizes)
    if data.config.form == "pose":  # which observed poses are the two TCPs
        from kinbi.learn.policies.actionflow import tcp_index_from_names

        policy.tcp_index.copy_(torch.tensor(tcp_index_from_names(data.pose_names)))
    opt = torch.optim.AdamW(_param_groups(policy, config), lr=config.lr, betas=(0.9, 0.95))
    steps_per_epoch = len(data) // config.batch_size
    total = steps_per_epoch * config.epochs
    warmup = steps_per_epoch * config.warmup_epochs
    ema = {k: v.detach().clone() for k, v in policy.state_dict().items()} \
        if config.ema_decay > 0 else None
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    start_epoch, best = 0, {"success_rate": -1.0, "epoch": None}
    state_json = out / "train_state.json"
    if state_json.is_file():  # resume
        meta = json.loads(state_json.read_text())
        same = {k: meta["config"][k] for k in ("epochs", "out")}  # may differ on resume
        if meta["config"] != config.to_json() | same:
            raise CheckpointError(f"{out}: holds a run with another configuration; choose "
                                  "another --out")
        policy.load_state_dict(load_file(str(out / "model.safetensors")))
        if ema is not None:
            ema = load_file(str(out / "ema.safetensors"))
        opt.load_state_dict(_unflat_optimizer(load_file(str(out / "train_state.safetensors")),
                                              meta["optimizer"]))
        start_epoch, best = meta["epoch"], meta["best"]
    bundle = PolicyBundle(policy, data.normalizer, data.env_args, keys)
    log_path = out / "log.csv"
    new_log = not log_path.exists() or start_epoch == 0
    log = open(log_path, "w" if new_log else "a", newline="")
    writer = csv.writer(log)
    if new_log:
        writer.writerow(["epoch", "step", "loss", "lr", "samples_per_s", "eval_success"])
    losses: list[float] = []
    bar = tqdm(total=total, initial=start_epoch * steps_per_epoch, unit="step",
               desc=f"{pc.kind} on {Path(config.dataset).name}", disable=not progress)
    step = start_epoch * steps_per_epoch
    try:
        for epoch in range(start_epoch, config.epochs):
            order = torch.Generator().manual_seed(config.seed * 100_003 + epoch)
            noise = torch.Generator().manual_seed(config.seed * 100_003 + epoch + 7919)
            loader = torch.utils.data.DataLoader(data, batch_size=config.batch_size,
                                                 shuffle=True, drop_last=True,
                                                 generator=order)
            policy.train()
            t0, epoch_losses = time.perf_counter(), []
            for batch in loader:
                for group in opt.param_groups:
                    group["lr"] = config.lr * _lr_factor(step, warmup, total)
                loss = policy(_normalise(batch, data), noise)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                if ema is not None:
                    with torch.no_grad():
                        for k, v in policy.state_dict().items():
                            if v.dtype.is_floating_point:
                                ema[k].mul_(config.ema_decay).add_(v, alpha=1 - config.ema_decay)
                            else:
                                ema[k].copy_(v)
                step += 1
                epoch_losses.append(loss.item())
                bar.update(1)
                bar.set_postfix(loss=f"{epoch_losses[-1]:.4f}")
            rate = len(epoch_losses) * config.batch_size / (time.perf_counter() - t0)
            losses.extend(epoch_losses)
            success = ""
            _save(out, bundle, sizes, ema, opt, config, epoch + 1, best)
            if config.eval_every and (epoch + 1) % config.eval_every == 0:
                from kinbi.learn.evaluate import evaluate

                r = evaluate(out, config.eval_episodes, seed=10_000)
                success = f"{r['success_rate']:.3f}"
                if r["success_rate"] > best["success_rate"]:
                    best = {"success_rate": r["success_rate"], "epoch": epoch + 1}
                    _copy_best(out)
                _save(out, bundle, sizes, ema, opt, config, epoch + 1, best)
            writer.writerow([epoch + 1, step, f"{sum(epoch_losses) / len(epoch_losses):.6f}",
                             f"{opt.param_groups[0]['lr']:.3e}", f"{rate:.1f}", success])
            log.flush()
    finally:
        bar.close()
        log.close()
    return {"epochs": config.epochs, "steps": step, "losses": losses,
            "final_loss": losses[-1] if losses else None, "best": best, "out": str(out)}


def _save(out: Path, bundle: PolicyBundle, sizes: dict, ema, opt, config: TrainConfig,
          epoch: int, best: dict) -> None:
    save_policy(out, bundle, sizes, ema, extra={"epoch": epoch})
    tensors, meta = _flat_optimizer(opt)
    _atomic_tensors(out / "train_state.safetensors", tensors)
    _atomic_json(out / "train_state.json", {"config": config.to_json(), "epoch": epoch,
                                            "best": best, "optimizer": meta})


def _copy_best(out: Path) -> None:
    best = out / "best"
    best.mkdir(exist_ok=True)
    for name in ("model.safetensors", "ema.safetensors", "policy.json"):
        if (out / name).is_file():
            tmp = best / (name + ".tmp")
            tmp.write_bytes((out / name).read_bytes())
            os.replace(tmp, best / name)
