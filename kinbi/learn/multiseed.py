"""Several seeds of one training run in one process: stacked weights, one batched step.

The seeds' weights are stacked along a leading axis (``torch.func.stack_module_state``) and
one call of ``torch.func.vmap(torch.func.grad(loss))`` computes every seed's gradient of
its own batch: each matrix product runs once for all seeds (a batched product), so the
per-operator overhead of the small networks is paid once, not once per seed. AdamW and the
EMA are elementwise, so one optimiser over the stacked tensors is exactly S independent
optimisers.

Every seed s keeps what :func:`kinbi.learn.train.train` would give it: its initial weights
(``torch.manual_seed(s)``), its data order and noise (generators seeded from (s, epoch)),
its own run directory with the same files, log and checkpoints (each epoch committed as one
unit), resumable by this trainer or by :func:`~kinbi.learn.train.train` alone. The losses
match the seed trained alone to float32 rounding (batched products round differently), not
bit for bit; the same seeds trained together again give the same bits.

On the CPU this pays only where the operators' overhead dominates (small batches, small
networks); on a GPU, where a batch-128 step of these networks is launch-bound, it trains S
seeds for little more than the time of one (``bench/gpu_check.py`` measures it). Dropout
is refused (vmap would draw it from one generator for all seeds).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time
from pathlib import Path
from types import SimpleNamespace

import torch

from kinbi.errors import ConfigError
from kinbi.learn.checkpoint import PolicyBundle
from kinbi.learn.data import WindowConfig, WindowDataset
from kinbi.learn.devices import resolve_device
from kinbi.learn.policies.registry import data_form
from kinbi.learn.tracking import RunLog
from kinbi.learn.train import (
    LOG_COLUMNS,
    MonitorBatches,
    RankBatches,
    TrainConfig,
    TrainingDivergedError,
    _log_header,
    _lr_factor,
    _resume,
    _save,
    check_run_directory,
    make_optimizer,
    policy_for_dataset,
    resident_windows,
)
from kinbi.outputs import OutputLock

MAX_SEEDS = 64


def check_seed_configs(configs: list[TrainConfig]) -> None:
    """ConfigError unless ``configs`` are 1-64 runs that differ in their seed and output
    only, distinct in both, without dropout or a periodic evaluation, on one device."""
    if not 1 <= len(configs) <= MAX_SEEDS:
        raise ConfigError(f"train 1 to {MAX_SEEDS} seeds together, got {len(configs)}")
    base = dataclasses.replace(configs[0], seed=0, out=Path("."))
    for c in configs[1:]:
        if dataclasses.replace(c, seed=0, out=Path(".")) != base:
            raise ConfigError("seeds trained together must share every setting but their "
                              "seed and --out")
    if len({c.seed for c in configs}) != len(configs):
        raise ConfigError("seeds trained together must be distinct")
    outs = [Path(c.out).resolve() for c in configs]
    if len(set(outs)) != len(outs):
        raise ConfigError("seeds trained together need one --out each")
    if base.policy.dropout > 0:
        raise ConfigError("seeds trained together cannot use dropout (one generator would "
                          "draw every seed's masks); train them one by one")
    if base.eval_every:
        raise ConfigError("seeds trained together run no periodic evaluation; evaluate "
                          "each checkpoint afterwards")


class _Loss(torch.nn.Module):
    """``policy.training_loss`` as a module's forward (for ``functional_call``)."""

    def __init__(self, policy):
        super().__init__()
        self.policy = policy

    def forward(self, inputs):
        return self.policy.training_loss(inputs)


def stacked_step(policies: list, compile_step: bool = False):
    """The several-seeds gradient: (``params``, ``step``) with ``params`` the policies'
    parameters stacked along a leading seed axis (leaf tensors, name -> (S, ...)) and
    ``step(params, inputs) -> (grads, losses (S,))`` for training inputs stacked the same
    way: one ``vmap`` of ``grad_and_value`` of ``training_loss`` (the policies share their
    buffers), compiled with ``compile_step``."""
    from torch.func import functional_call, grad_and_value, stack_module_state, vmap

    names = [n for n, _ in policies[0].named_parameters()]
    stacked, _ = stack_module_state(policies)
    params = {n: stacked[n].detach().clone() for n in names}
    fixed = {f"policy.{n}": b for n, b in policies[0].named_buffers()}
    wrapper = _Loss(policies[0])

    def loss_of(p: dict, inputs: dict) -> torch.Tensor:
        return functional_call(wrapper, ({f"policy.{n}": v for n, v in p.items()}, fixed),
                               (inputs,))
    step = vmap(grad_and_value(loss_of))
    return params, torch.compile(step) if compile_step else step


def train_seeds(configs: list[TrainConfig], progress: bool = False) -> list[dict]:
    """Train (or resume) the runs ``configs`` together (module doc); one summary per seed,
    as :func:`~kinbi.learn.train.train` returns it (without periodic evaluation)."""
    from contextlib import ExitStack

    check_seed_configs(configs)
    device = resolve_device(configs[0].device)
    for c in configs:
        check_run_directory(Path(c.out), c.policy.kind)
    with ExitStack() as locks:
        for c in configs:
            locks.enter_context(OutputLock(Path(c.out), "training run"))
        return _train_seeds(configs, progress, device)


def _train_seeds(configs: list[TrainConfig], progress: bool, device: torch.device
                 ) -> list[dict]:
    from tqdm import tqdm

    from kinbi.learn.commit import recover

    base, S = configs[0], len(configs)
    pc = base.policy
    for c in configs:
        recover(Path(c.out))
    data = WindowDataset(base.dataset, WindowConfig(pc.obs_horizon, pc.pred_horizon,
                                                    data_form(pc.kind).name, base.demos))
    if len(data) < base.batch_size:
        raise ConfigError(f"{base.dataset}: {len(data)} windows, fewer than one batch of "
                          f"{base.batch_size}")
    policies, sizes, keys = [], None, None
    for c in configs:
        policy, sizes, keys = policy_for_dataset(pc, data, c.seed)
        policies.append(policy.to(device))
    singles = [make_optimizer(p, base.lr, device) for p in policies]
    emas = [{k: v.detach().clone() for k, v in p.state_dict().items()}
            if base.ema_decay > 0 else None for p in policies]
    starts = [0] * S
    for s, c in enumerate(configs):
        if (Path(c.out) / "train_state.json").is_file():
            starts[s], _, emas[s] = _resume(Path(c.out), c, policies[s], emas[s], singles[s],
                                            data.content_sha256)
    if len(set(starts)) != 1:
        raise ConfigError(f"the runs stand at different epochs {starts}; resume them one by "
                          "one (kinbi train) or start them anew")
    start_epoch = starts[0]
    params, step_fn = stacked_step(policies, base.compile)
    by_id = {id(p): n for n, p in policies[0].named_parameters()}
    groups = [{**{k: v for k, v in g.items() if k != "params"},
               "params": [params[by_id[id(p)]] for p in g["params"]]}
              for g in singles[0].param_groups]
    opt = torch.optim.AdamW(groups, lr=base.lr, betas=(0.9, 0.95),
                            fused=device.type in ("cpu", "cuda") or None)
    if start_epoch:  # the seeds' optimiser moments, stacked
        for g_multi, *g_singles in zip(opt.param_groups, *(o.param_groups for o in singles),
                                       strict=True):
            for i, leaf in enumerate(g_multi["params"]):
                states = [o.state[g["params"][i]] for o, g in zip(singles, g_singles,
                                                                   strict=True)]
                opt.state[leaf] = {"step": states[0]["step"].clone(),
                                   "exp_avg": torch.stack([st["exp_avg"] for st in states]),
                                   "exp_avg_sq": torch.stack([st["exp_avg_sq"]
                                                              for st in states])}
    ema = None
    if base.ema_decay > 0:  # the stacked average; buffers stay as initialised (constant)
        ema = {k: torch.stack([e[k] for e in emas]) for k in emas[0]}
        averaged = [n for n in params if ema[n].dtype.is_floating_point]
    resident = resident_windows(data, device, force=True)
    monitor = MonitorBatches(data, base.batch_size, policies[0], device)
    steps_per_epoch = len(data) // base.batch_size
    total, warmup = steps_per_epoch * base.epochs, steps_per_epoch * base.warmup_epochs
    logs, writers = [], []
    for c in configs:
        Path(c.out).mkdir(parents=True, exist_ok=True)
        path = Path(c.out) / "log.csv"
        new = not path.exists() or start_epoch == 0
        columns = LOG_COLUMNS if new else _log_header(path)
        f = open(path, "w" if new else "a", newline="")
        w = csv.DictWriter(f, columns, extrasaction="ignore")
        if new:
            w.writeheader()
        logs.append(f)
        writers.append(w)
    bundles = [PolicyBundle(p, data.normalizer, data.env_args, keys) for p in policies]
    tracked = [RunLog(Path(c.out), c.log, start_epoch * steps_per_epoch, c.to_json(),
                      data.content_sha256) for c in configs]
    losses: list[list[float]] = [[] for _ in range(S)]
    monitored: list[dict] = [{} for _ in range(S)]
    step = start_epoch * steps_per_epoch
    bar = tqdm(total=total, initial=step, unit="step", disable=not progress,
               desc=f"{pc.kind} x{S} seeds on {Path(base.dataset).name}")
    from kinbi.learn.ema import ema_decay, ema_step

    try:
        for epoch in range(start_epoch, base.epochs):
            iters, noises = [], []
            for c in configs:
                order = torch.Generator().manual_seed(c.seed * 100_003 + epoch)
                noises.append(torch.Generator().manual_seed(c.seed * 100_003 + epoch + 7919))
                iters.append(resident.batches(RankBatches(data, base.batch_size, 0, 1, order),
                                              order))
            t0, epoch_losses = time.perf_counter(), [[] for _ in range(S)]
            for batches in zip(*iters, strict=True):
                for g in opt.param_groups:
                    g["lr"] = base.lr * _lr_factor(step, warmup, total)
                inputs = [policies[0].training_inputs(b, n)
                          for b, n in zip(batches, noises, strict=True)]
                stacked = {k: torch.stack([i[k] for i in inputs]) for k in inputs[0]}
                grads, value = step_fn(params, stacked)
                values = value.tolist()  # the step's one host sync
                if not all(math.isfinite(v) for v in values):
                    bad = [configs[s].seed for s, v in enumerate(values) if not math.isfinite(v)]
                    raise TrainingDivergedError(f"non-finite loss at step {step + 1} (epoch "
                                                f"{epoch + 1}) of seeds {bad}; every run keeps "
                                                f"the checkpoint of epoch {epoch}; lower --lr")
                for n, leaf in params.items():
                    leaf.grad = grads[n]
                norms = torch.stack([g.flatten(1).norm(dim=1) for g in grads.values()]) \
                    .norm(dim=0).tolist() if tracked[0].active else [None] * S
                opt.step()
                if ema is not None:
                    ema_step([ema[n] for n in averaged], [params[n] for n in averaged],
                             ema_decay(step, base.ema_decay, base.ema_power))
                step += 1
                for s, v in enumerate(values):
                    epoch_losses[s].append(v)
                    tracked[s].scalars(step, {"train/loss": v, "train/grad_norm": norms[s],
                                              "train/lr": opt.param_groups[0]["lr"]})
                bar.update(1)
            rate = len(epoch_losses[0]) * base.batch_size * S / (time.perf_counter() - t0)
            for s, c in enumerate(configs):
                _unstack_into(policies[s], params, s)
                ema_s = None if ema is None else {k: v[s].clone() for k, v in ema.items()}
                _load_moments(singles[s], opt, s)
                monitored[s] = monitor.losses(policies[s], None if ema_s is None
                                              else SimpleNamespace(state=ema_s), base.precision)
                _save(Path(c.out), bundles[s], sizes, ema_s, singles[s], c, epoch + 1,
                      {"success_rate": -1.0, "epoch": None}, device, data.content_sha256)
                losses[s].extend(epoch_losses[s])
                writers[s].writerow({"epoch": epoch + 1, "step": step,
                                     "loss": f"{sum(epoch_losses[s]) / len(epoch_losses[s]):.6f}",
                                     "lr": f"{opt.param_groups[0]['lr']:.3e}",
                                     "samples_per_s": f"{rate / S:.1f}", "eval_success": "",
                                     **{k: f"{v:.6f}" for k, v in monitored[s].items()}})
                logs[s].flush()
                tracked[s].scalars(step, {"train/samples_per_s": rate / S,
                                          "monitor/raw_loss": monitored[s].get("monitor_loss"),
                                          "monitor/ema_loss":
                                              monitored[s].get("ema_monitor_loss")})
                tracked[s].flush()
    finally:
        bar.close()
        for f in logs:
            f.close()
        for t in tracked:
            t.close()
    return [{"epochs": base.epochs, "steps": step, "losses": losses[s],
             "final_loss": losses[s][-1] if losses[s] else None,
             "final_monitor_loss": monitored[s].get("monitor_loss"),
             "final_ema_loss": monitored[s].get("ema_monitor_loss"),
             "best": {"success_rate": -1.0, "epoch": None}, "out": str(c.out), "rank": 0,
             "world_size": 1, "seed": c.seed} for s, c in enumerate(configs)]


@torch.no_grad()
def _unstack_into(policy, params: dict[str, torch.Tensor], s: int) -> None:
    for n, p in policy.named_parameters():
        p.copy_(params[n][s])


def _load_moments(single: torch.optim.AdamW, multi: torch.optim.AdamW, s: int) -> None:
    """Seed ``s``'s AdamW state (its slice of the stacked moments) into ``single``, whose
    parameter groups are the stacked optimiser's, tensor for tensor."""
    for g_one, g_all in zip(single.param_groups, multi.param_groups, strict=True):
        g_one["lr"] = g_all["lr"]
        for p, leaf in zip(g_one["params"], g_all["params"], strict=True):
            st = multi.state.get(leaf)
            if st:
                single.state[p] = {"step": st["step"].clone(),
                                   "exp_avg": st["exp_avg"][s].clone(),
                                   "exp_avg_sq": st["exp_avg_sq"][s].clone()}


__all__ = ["MAX_SEEDS", "check_seed_configs", "train_seeds"]
