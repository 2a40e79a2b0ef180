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

import dataclasses
import math
import time
from pathlib import Path
from types import SimpleNamespace
from typing import cast

import torch

from kinbi.errors import ConfigError
from kinbi.learn.batches import RankBatches, epoch_generators, resident_windows
from kinbi.learn.checkpoint import (
    PolicyBundle,
    check_run_directory,
    commit_checkpoint,
    recover_run,
    resume_run,
)
from kinbi.learn.devices import resolve_device
from kinbi.learn.ema import ema_decay, ema_step
from kinbi.learn.monitor import MonitorBatches
from kinbi.learn.policies.base import Policy
from kinbi.learn.tracking import EpochLog, RunLog
from kinbi.learn.train import (
    TrainConfig,
    TrainingDivergedError,
    lr_factor,
    make_optimizer,
    policy_for_dataset,
    training_windows,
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
        return SeedsTrainer(configs, device).run(progress)


NO_EVAL = {"success_rate": -1.0, "epoch": None}
"""The best evaluation of a run that evaluates none."""


class SeedsTrainer:
    """The runs ``configs`` (:func:`check_seed_configs`) trained together, in the steps of
    :class:`~kinbi.learn.train.Trainer`: built (:meth:`__init__`: the windows, one policy,
    AdamW and EMA per seed, a resumed run's state, then their stacked forms), then per
    epoch :meth:`train_epoch` (its stacked steps, :meth:`optimiser_step`) and
    :meth:`end_epoch` (per seed: its weights and moments unstacked, the monitor losses,
    the commit, the log row). :meth:`run` does them all."""

    def __init__(self, configs: list[TrainConfig], device: torch.device):
        self.configs, self.device = configs, device
        base = self.base = configs[0]
        for c in configs:
            recover_run(Path(c.out))
        self.data = data = training_windows(base)
        self.policies: list[Policy] = []
        for c in configs:  # at least one: configs[0] is the base
            policy, self.sizes, keys = policy_for_dataset(base.policy, data, c.seed)
            self.policies.append(policy.to(device))
        self.singles = [make_optimizer(p, base.lr, device) for p in self.policies]
        emas = [{k: v.detach().clone() for k, v in p.state_dict().items()}
                if base.ema_decay > 0 else None for p in self.policies]
        self.start_epoch = self._resume(emas)
        self.params, self.step_fn = stacked_step(self.policies, base.compile)
        self.opt = _stacked_optimizer(self.singles, self.params, self.policies[0], base.lr,
                                      device)
        if self.start_epoch:  # the seeds' optimiser moments, stacked
            _stack_moments(self.opt, self.singles)
        self.ema: dict[str, torch.Tensor] | None = None
        if base.ema_decay > 0:  # the stacked average; buffers stay as initialised (constant)
            seeds = cast("list[dict[str, torch.Tensor]]", emas)  # each seed's: made above
            self.ema = ema = {k: torch.stack([e[k] for e in seeds]) for k in seeds[0]}
            self.averaged = [n for n in self.params if ema[n].dtype.is_floating_point]
        self.resident = resident_windows(data, device, force=True)
        self.monitor = MonitorBatches(data, base.batch_size, self.policies[0], device)
        self.steps_per_epoch = len(data) // base.batch_size
        self.total = self.steps_per_epoch * base.epochs
        self.warmup = self.steps_per_epoch * base.warmup_epochs
        self.bundles = [PolicyBundle(p, data.normalizer, data.env_args, keys)
                        for p in self.policies]
        self.step = self.start_epoch * self.steps_per_epoch
        self.losses: list[list[float]] = [[] for _ in configs]
        self.monitored: list[dict] = [{} for _ in configs]
        self.tracked: list[RunLog] = []

    def _resume(self, emas: list) -> int:
        """Resume the seeds whose run directory holds a run (into their policy, optimiser
        and ``emas``); the epoch they all stand at (ConfigError if they differ)."""
        starts = [0] * len(self.configs)
        for s, c in enumerate(self.configs):
            if (Path(c.out) / "train_state.json").is_file():
                starts[s], _, emas[s] = resume_run(Path(c.out), c.to_json(), self.policies[s],
                                                   emas[s], self.singles[s],
                                                   self.data.content_sha256)
        if len(set(starts)) != 1:
            raise ConfigError(f"the runs stand at different epochs {starts}; resume them one "
                              "by one (kinbi train) or start them anew")
        return starts[0]

    def run(self, progress: bool = False) -> list[dict]:
        """Train every seed from the start epoch to the last; one summary per seed."""
        from tqdm import tqdm

        base, S = self.base, len(self.configs)
        logs: list[EpochLog] = []
        self.tracked = []
        bar = None
        try:  # whatever fails to start, the files opened before it are closed
            for c in self.configs:
                Path(c.out).mkdir(parents=True, exist_ok=True)
                self.tracked.append(RunLog(Path(c.out), c.log, self.step, c.to_json(),
                                           self.data.content_sha256))
                logs.append(EpochLog(Path(c.out), self.start_epoch))
            bar = tqdm(total=self.total, initial=self.step, unit="step", disable=not progress,
                       desc=f"{base.policy.kind} x{S} seeds on {Path(base.dataset).name}")
            for epoch in range(self.start_epoch, base.epochs):
                t0 = time.perf_counter()
                epoch_losses = self.train_epoch(epoch, bar)
                rate = len(epoch_losses[0]) * base.batch_size * S / (time.perf_counter() - t0)
                self.end_epoch(epoch + 1, epoch_losses, rate, logs)
        finally:
            if bar is not None:
                bar.close()
            for log in logs:
                log.close()
            for t in self.tracked:
                t.close()
        return [{"epochs": base.epochs, "steps": self.step, "losses": self.losses[s],
                 "final_loss": self.losses[s][-1] if self.losses[s] else None,
                 "final_monitor_loss": self.monitored[s].get("monitor_loss"),
                 "final_ema_loss": self.monitored[s].get("ema_monitor_loss"),
                 "best": dict(NO_EVAL), "out": str(c.out), "rank": 0, "world_size": 1,
                 "seed": c.seed} for s, c in enumerate(self.configs)]

    def train_epoch(self, epoch: int, bar) -> list[list[float]]:
        """The stacked steps of ``epoch`` (0-based), each seed in its own order and noise;
        per seed its steps' losses."""
        batches, noises = [], []
        for c in self.configs:
            order, noise = epoch_generators(c.seed, epoch)
            noises.append(noise)
            batches.append(self.resident.batches(
                RankBatches(self.data, self.base.batch_size, 0, 1, order), order))
        losses: list[list[float]] = [[] for _ in self.configs]
        for step_batches in zip(*batches, strict=True):
            for s, v in enumerate(self.optimiser_step(step_batches, noises, epoch)):
                losses[s].append(v)
            bar.update(1)
        return losses

    def optimiser_step(self, batches: tuple[dict, ...], noises: list[torch.Generator],
                       epoch: int) -> list[float]:
        """One stacked step, seed s on ``batches[s]`` with noise from ``noises[s]``; the
        seeds' losses (TrainingDivergedError naming the seeds whose loss is not finite)."""
        base, params = self.base, self.params
        for g in self.opt.param_groups:
            g["lr"] = base.lr * lr_factor(self.step, self.warmup, self.total)
        inputs = [self.policies[0].training_inputs(b, n)
                  for b, n in zip(batches, noises, strict=True)]
        stacked = {k: torch.stack([i[k] for i in inputs]) for k in inputs[0]}
        grads, value = self.step_fn(params, stacked)
        values = value.tolist()  # the step's one host sync
        if not all(math.isfinite(v) for v in values):
            bad = [self.configs[s].seed for s, v in enumerate(values) if not math.isfinite(v)]
            raise TrainingDivergedError(f"non-finite loss at step {self.step + 1} (epoch "
                                        f"{epoch + 1}) of seeds {bad}; every run keeps the "
                                        f"checkpoint of epoch {epoch}; lower --lr")
        for n, leaf in params.items():
            leaf.grad = grads[n]
        norms = torch.stack([g.flatten(1).norm(dim=1) for g in grads.values()]) \
            .norm(dim=0).tolist() if self.tracked[0].active else [None] * len(values)
        self.opt.step()
        if self.ema is not None:
            ema_step([self.ema[n] for n in self.averaged], [params[n] for n in self.averaged],
                     ema_decay(self.step, base.ema_decay, base.ema_power))
        self.step += 1
        for s, v in enumerate(values):
            self.tracked[s].scalars(self.step, {"train/loss": v, "train/grad_norm": norms[s],
                                                "train/lr": self.opt.param_groups[0]["lr"]})
        return values

    def end_epoch(self, epoch: int, epoch_losses: list[list[float]], rate: float,
                  logs: list[EpochLog]) -> None:
        """After ``epoch`` (1-based), per seed: its weights, EMA and moments unstacked, its
        monitor losses, its checkpoint committed, its log row and curves (``rate``:
        samples/s of all seeds together)."""
        S = len(self.configs)
        for s, c in enumerate(self.configs):
            _unstack_into(self.policies[s], self.params, s)
            ema_s = None if self.ema is None else {k: v[s].clone() for k, v in self.ema.items()}
            _load_moments(self.singles[s], self.opt, s)
            self.monitored[s] = self.monitor.losses(
                self.policies[s], None if ema_s is None else SimpleNamespace(state=ema_s),
                self.base.precision)
            commit_checkpoint(Path(c.out), self.bundles[s], self.sizes, ema_s, self.singles[s],
                              c.to_json(), epoch, dict(NO_EVAL), self.device,
                              self.data.content_sha256)
            self.losses[s].extend(epoch_losses[s])
            logs[s].row(epoch, self.step, sum(epoch_losses[s]) / len(epoch_losses[s]),
                        self.opt.param_groups[0]["lr"], rate / S, "", self.monitored[s])
            self.tracked[s].scalars(self.step, {
                "train/samples_per_s": rate / S,
                "monitor/raw_loss": self.monitored[s].get("monitor_loss"),
                "monitor/ema_loss": self.monitored[s].get("ema_monitor_loss")})
            self.tracked[s].flush()


def _stacked_optimizer(singles: list[torch.optim.AdamW], params: dict[str, torch.Tensor],
                       policy, lr: float, device: torch.device) -> torch.optim.AdamW:
    """One AdamW (peak learning rate ``lr``) over the stacked ``params`` with the parameter
    groups (weight decays) of the seeds' own optimisers ``singles`` (of policies shaped
    like ``policy``)."""
    by_id = {id(p): n for n, p in policy.named_parameters()}
    groups = [{**{k: v for k, v in g.items() if k != "params"},
               "params": [params[by_id[id(p)]] for p in g["params"]]}
              for g in singles[0].param_groups]
    return torch.optim.AdamW(groups, lr=lr, betas=(0.9, 0.95),
                             fused=device.type in ("cpu", "cuda") or None)


def _stack_moments(opt: torch.optim.AdamW, singles: list[torch.optim.AdamW]) -> None:
    """The seeds' resumed AdamW states (``singles``) stacked into ``opt``'s (the inverse of
    :func:`_load_moments`)."""
    for g_multi, *g_singles in zip(opt.param_groups, *(o.param_groups for o in singles),
                                   strict=True):
        for i, leaf in enumerate(g_multi["params"]):
            states = [o.state[g["params"][i]] for o, g in zip(singles, g_singles, strict=True)]
            opt.state[leaf] = {"step": states[0]["step"].clone(),
                               "exp_avg": torch.stack([st["exp_avg"] for st in states]),
                               "exp_avg_sq": torch.stack([st["exp_avg_sq"] for st in states])}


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
