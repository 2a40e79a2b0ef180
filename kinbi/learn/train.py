"""Training a policy on a dataset: AdamW, warm-up + cosine schedule, EMA, CSV log,
safetensors checkpoints every epoch, bit-exact resume.

Determinism: the data order and the noise of epoch e come from generators seeded with
(seed, e), so a run resumed at an epoch boundary (weights, EMA, optimiser moments and the
step counter restored from the last checkpoint) continues with exactly the losses the
uninterrupted run would have had. Hyperparameters default to the thesis's appendix B:
AdamW lr 1e-4; flow policies β = (0.9, 0.95), weight decay 1e-4; Diffusion Policy weight
decay 1e-3 on the noise network and 1e-6 on the observation encoder; cosine schedule with
5 warm-up epochs; batch 128.

Data-parallel training: started by ``torchrun`` (the environment variables ``RANK``,
``WORLD_SIZE`` and ``LOCAL_RANK`` set), :func:`train` joins a ``gloo`` process group and wraps
the policy in ``DistributedDataParallel``. Every rank draws the same seeded permutation of the
windows; the global batch of step s is the single-process batch of step s, and rank r takes
its rows ``[r b, (r + 1) b)`` with ``b = batch_size / world_size`` (``batch_size`` stays the
global batch and must be divisible by the world size). Gradients are averaged across ranks,
so every rank holds the same weights, EMA and optimiser state; rank r draws its noise from
the generator seeded with (seed, e, r) (rank 0's is the single-process one). Only rank 0
writes checkpoints, the CSV log and the progress bar; the logged loss is the mean over ranks.
A run with ``KINBI_RANK_DIGEST=PATH`` set writes the SHA-256 of each rank's final weights to
``PATH.<rank>`` (to check that the ranks agree).

The pieces: :class:`Trainer` is one run in its steps (set up, one optimiser step, one
epoch, the epoch's commit, the periodic evaluation, the epoch's log row);
:mod:`kinbi.learn.batches` the data order and batches, :mod:`kinbi.learn.monitor` the
monitor losses, :mod:`kinbi.learn.ema` the weight average, :mod:`kinbi.learn.checkpoint`
the run directory, its commit and resume, :mod:`kinbi.learn.tracking` ``log.csv`` and
TensorBoard; :mod:`kinbi.learn.multiseed` trains several seeds with the same pieces.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from kinbi.errors import ConfigError
from kinbi.learn.batches import (
    RESIDENT_FRACTION,
    RankBatches,
    ResidentWindows,
    epoch_batches,
    epoch_generators,
    resident_windows,
)
from kinbi.learn.checkpoint import (
    RUN_FILES,
    STATE_FILES,
    CheckpointError,
    PolicyBundle,
    build_policy,
    check_run_directory,
    commit_checkpoint,
    copy_best,
    recover_run,
    resume_run,
)
from kinbi.learn.data import WindowConfig, WindowDataset
from kinbi.learn.devices import autocast, check_precision, resolve_device
from kinbi.learn.distributed import join_process_group, leave_process_group, weights_digest
from kinbi.learn.ema import EMA_POWER, WeightEMA
from kinbi.learn.monitor import MonitorBatches
from kinbi.learn.policies.base import Policy, PolicyConfig
from kinbi.learn.policies.registry import data_form
from kinbi.learn.tracking import LOG_COLUMNS, EpochLog, RunLog, check_tracker
from kinbi.outputs import OutputLock, write_text_atomic

if TYPE_CHECKING:
    from tqdm import tqdm

__all__ = [  # with what moved out and is still imported from here
    "LOG_COLUMNS", "RESIDENT_FRACTION", "RUN_FILES", "STATE_FILES", "MonitorBatches",
    "RankBatches", "ResidentWindows", "TrainConfig", "Trainer", "TrainingDivergedError",
    "check_run_directory", "lr_factor", "make_optimizer", "policy_for_dataset",
    "resident_windows", "train", "training_windows"]


@dataclass(frozen=True)
class TrainConfig:
    """One training run.

    Attributes:
        dataset: the HDF5 demonstrations.
        out: checkpoint directory (resumed if it holds a run with the same config).
        policy: the policy's configuration (kind, horizons, sizes).
        epochs: passes over the training windows.
        batch_size: windows per optimiser step.
        lr: peak learning rate (AdamW; cosine decay after the warm-up).
        warmup_epochs: epochs of linear learning-rate warm-up.
        demos: train on the first ``demos`` demonstrations (``None``: all).
        seed: data order, noise and initial weights.
        ema_decay: largest decay β_max of the weight average (0: no EMA).
        ema_power: warm-up power of the EMA's decay schedule (:mod:`kinbi.learn.ema`;
            0: the constant decay ``ema_decay`` from the first step, kinbi's EMA before the
            warm-up, which leaves a share ``ema_decay^steps`` of the initialisation).
        eval_every: roll the policy out every ``eval_every`` epochs (0: never); the best
            success rate's weights are kept in ``out/best``.
        eval_episodes: rollouts per periodic evaluation.
        device: where to train (:func:`~kinbi.learn.devices.resolve_device`: ``auto``,
            ``cpu``, ``cuda[:N]``, ``mps``); a run may resume on another device.
        precision: ``fp32``, or ``bf16`` (bfloat16 autocast, float32 master weights).
        compile: run the loss and its gradient through ``torch.compile`` (Inductor; the
            first step compiles for ~20 s, then each step is 1.0-1.9x faster on CPU, see
            docs/policies.md; the same losses to float32 rounding, not bit for bit).
        log: experiment tracking beside ``log.csv``: ``tensorboard`` (event files in
            ``out/tb``, :mod:`kinbi.learn.tracking`), ``wandb`` (Weights & Biases, offline
            unless ``WANDB_MODE`` says otherwise; the ``wandb`` extra) or ``none``.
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
    ema_power: float = EMA_POWER
    eval_every: int = 0
    eval_episodes: int = 10
    device: str = "cpu"
    precision: str = "fp32"
    compile: bool = False
    log: str = "tensorboard"

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or not 0 < self.lr <= 1.0:  # NaN, inf too
            raise ConfigError(f"epochs and batch_size must be >= 1 and lr in (0, 1], got "
                              f"{self.epochs}, {self.batch_size}, {self.lr}")
        check_precision(self.precision)
        check_tracker(self.log)
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError(f"ema_decay must be in [0, 1), got {self.ema_decay}")
        if not 0.0 <= self.ema_power <= 10.0:  # NaN fails too
            raise ConfigError(f"ema_power must be in [0, 10] (0: constant decay), got "
                              f"{self.ema_power}")
        if self.eval_every < 0 or self.eval_episodes < 1 or self.warmup_epochs < 0:
            raise ConfigError(f"eval_every must be >= 0 (0: never), eval_episodes >= 1 and "
                              f"warmup_epochs >= 0; got {self.eval_every}, "
                              f"{self.eval_episodes}, {self.warmup_epochs}")

    def to_json(self) -> dict:
        d = asdict(self)
        d["policy"] = self.policy.to_dict()  # its fields as policy.json writes them
        d["dataset"], d["out"] = str(self.dataset), str(self.out)
        return d


class TrainingDivergedError(CheckpointError):
    """The loss became NaN or infinite; the last checkpoint (of the last finished epoch)
    is kept as it was."""


def make_optimizer(policy: Policy, lr: float, device: torch.device) -> torch.optim.AdamW:
    """AdamW with the thesis's β = (0.9, 0.95) and per-kind weight decay
    (:meth:`~kinbi.learn.policies.policy.Policy.param_groups`), as one fused kernel on the
    CPU and CUDA (elementwise, so the same update as the per-tensor loop to float32
    rounding, in one call)."""
    fused = device.type in ("cpu", "cuda")
    return torch.optim.AdamW(policy.param_groups(), lr=lr, betas=(0.9, 0.95),
                             fused=fused or None)


def lr_factor(step: int, warmup: int, total: int) -> float:
    """The learning rate of optimiser step ``step`` (0-based) over the peak: linear warm-up
    (s + 1) / W for s < W, then the cosine ½ (1 + cos(π min(1, (s − W) / (S − W)))) over the
    run's S = ``total`` steps (W = ``warmup``)."""
    if step < warmup:
        return (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


def _grad_norm(policy: Policy) -> float:
    """Global L2 norm of the policy's gradient (over every parameter that has one)."""
    grads = [p.grad for p in policy.parameters() if p.grad is not None]
    if not grads:
        return 0.0
    return float(torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads))))


def train(config: TrainConfig, progress: bool = True,
          allow_other_dataset: bool = False) -> dict:
    """Train (or resume) and return a summary: epochs, final loss, samples/s, best eval.

    Resuming refuses a dataset whose content differs from the one the run began on
    (:attr:`~kinbi.learn.data.WindowDataset.content_sha256`) unless
    ``allow_other_dataset``. Under ``torchrun`` every rank runs this; see the module
    docstring.
    """
    device = resolve_device(config.device)  # an unavailable device fails before any work
    rank, world, owns_group = join_process_group("nccl" if device.type == "cuda" else "gloo")
    if device.type == "cuda" and world > 1:  # one GPU per rank
        device = torch.device(f"cuda:{int(os.environ['LOCAL_RANK'])}")
    try:
        return _train(config, progress, rank, world, device, allow_other_dataset)
    finally:
        if owns_group:
            leave_process_group()


def policy_for_dataset(config: PolicyConfig, data: WindowDataset, seed: int
                       ) -> tuple[Policy, dict[str, int], tuple[str, ...]]:
    """A fresh policy of ``config`` for the windows of ``data`` (weights from
    ``torch.manual_seed(seed)``, on the CPU), its sizes and its observation keys (vector
    form) or pose names (pose form, whose two TCPs it is told)."""
    sizes, keys = data.form.sizes(data[0], data)
    torch.manual_seed(seed)
    policy = build_policy(config, sizes)
    policy.name_observations(keys)  # e.g. which observed poses are the two TCPs
    return policy, sizes, keys


def training_windows(config: TrainConfig) -> WindowDataset:
    """The windows ``config`` trains on (its policy's horizons and data form, its first
    ``demos``); ConfigError when they make less than one batch."""
    pc = config.policy
    data = WindowDataset(config.dataset, WindowConfig(pc.obs_horizon, pc.pred_horizon,
                                                      data_form(pc.kind).name, config.demos,
                                                      obs_frames=pc.obs_frames))
    if len(data) < config.batch_size:
        raise ConfigError(f"{config.dataset}: {len(data)} windows ({len(data.episodes)} "
                          f"demos), fewer than one batch of {config.batch_size}")
    return data


def _train(config: TrainConfig, progress: bool, rank: int, world: int,
           device: torch.device, allow_other_dataset: bool = False) -> dict:
    pc = config.policy
    if config.batch_size % world:
        raise ConfigError(f"batch_size {config.batch_size} is not divisible by the world size "
                          f"{world} (the global batch is split evenly across ranks)")
    check_run_directory(Path(config.out), pc.kind)  # before anything is read or written
    lock = OutputLock(Path(config.out), "training run") if rank == 0 \
        else contextlib.nullcontext()
    with lock:
        return Trainer(config, rank, world, device, allow_other_dataset).run(progress)


def _save(out: Path, bundle: PolicyBundle, sizes: dict, ema: dict[str, torch.Tensor] | None,
          opt: torch.optim.Optimizer, config: TrainConfig, epoch: int, best: dict,
          device: torch.device, dataset_sha256: str) -> None:
    """The trainer's commit of the checkpoint of ``epoch``
    (:func:`~kinbi.learn.checkpoint.commit_checkpoint` with ``config``'s JSON); looked up
    here at every commit, so that a test may stop a run right after one."""
    commit_checkpoint(out, bundle, sizes, ema, opt, config.to_json(), epoch, best, device,
                      dataset_sha256)


class Trainer:
    """One run of :func:`train` on one rank, in its steps: built (:meth:`__init__`: the
    windows, the policy, its optimiser and EMA, a resumed run's state), then per epoch
    :meth:`train_epoch` (its optimiser steps, :meth:`optimiser_step`) and, on rank 0 only,
    :meth:`end_epoch`: the monitor losses, :meth:`commit`, :meth:`periodic_evaluation` and
    the log row. :meth:`run` does them all and returns :func:`train`'s summary.
    :func:`train` is the entry point: it joins the process group, checks the run directory
    and holds its lock before it builds one."""

    def __init__(self, config: TrainConfig, rank: int = 0, world: int = 1,
                 device: torch.device | None = None, allow_other_dataset: bool = False):
        self.config, self.rank, self.world = config, rank, world
        self.device = device = device or resolve_device(config.device)
        self.lead = rank == 0  # the one rank that writes files and shows progress
        self.out = Path(config.out)
        if self.lead:  # a commit a kill cut short: finished (journal written) or undone
            recover_run(self.out)
        self.data = data = training_windows(config)
        # initialised on the CPU: the same weights on any device
        self.policy, self.sizes, keys = policy_for_dataset(config.policy, data, config.seed)
        self.policy.to(device)
        self.opt = make_optimizer(self.policy, config.lr, device)
        self.steps_per_epoch = len(data) // config.batch_size
        self.total = self.steps_per_epoch * config.epochs
        self.warmup = self.steps_per_epoch * config.warmup_epochs
        self.start_epoch, self.best, ema_state = self._restore(allow_other_dataset)
        self.ema = WeightEMA(self.policy, config.ema_decay, config.ema_power, ema_state) \
            if ema_state is not None else None
        self.monitor = MonitorBatches(data, config.batch_size, self.policy, device) \
            if self.lead else None
        self.loss_of = torch.compile(self.policy.training_loss) if config.compile \
            else self.policy.training_loss
        self.bundle = PolicyBundle(self.policy, data.normalizer, data.env_args, keys)
        self.model: torch.nn.Module = self.policy  # what the loss's gradient runs through
        if world > 1:  # all-reduces gradients
            self.model = torch.nn.parallel.DistributedDataParallel(
                self.policy, device_ids=[device.index] if device.type == "cuda" else None)
        self.resident = resident_windows(data, device) if device.type != "cpu" else None
        self.step = self.start_epoch * self.steps_per_epoch  # optimiser steps done
        self.losses: list[float] = []
        self.monitored: dict[str, float] = {}
        self.tracked = RunLog(self.out, "none", 0, {}, "")  # run()'s while it runs

    def _restore(self, allow_other_dataset: bool) -> tuple[int, dict, dict | None]:
        """(start epoch, best eval, EMA state): a fresh run's, or those of the run in
        ``out`` (resumed into the policy and optimiser)."""
        config = self.config
        ema_state = {k: v.detach().clone() for k, v in self.policy.state_dict().items()} \
            if config.ema_decay > 0 else None
        self.out.mkdir(parents=True, exist_ok=True)
        if not (self.out / "train_state.json").is_file():
            return 0, {"success_rate": -1.0, "epoch": None}, ema_state
        return resume_run(self.out, config.to_json(), self.policy, ema_state, self.opt,
                          None if allow_other_dataset else self.data.content_sha256)

    def run(self, progress: bool = False) -> dict:
        """Train from the start epoch to the last (module doc); the summary."""
        from tqdm import tqdm

        config = self.config
        log: EpochLog | None = None
        bar = None
        try:  # whatever fails to start, the files opened before it are closed
            self.tracked = RunLog(self.out, config.log if self.lead else "none", self.step,
                                  config.to_json(), self.data.content_sha256)
            log = EpochLog(self.out, self.start_epoch) if self.lead else None
            bar = tqdm(total=self.total, initial=self.step, unit="step",
                       desc=f"{config.policy.kind} on {Path(config.dataset).name}",
                       disable=not progress or not self.lead)
            for epoch in range(self.start_epoch, config.epochs):
                t0 = time.perf_counter()
                epoch_losses = self.train_epoch(epoch, bar)
                rate = len(epoch_losses) * config.batch_size / (time.perf_counter() - t0)
                self.losses.extend(epoch_losses)
                if log is not None:  # the lead rank's
                    self.end_epoch(epoch + 1, epoch_losses, rate, log)
        finally:
            self.tracked.close()
            if bar is not None:
                bar.close()
            if log is not None:
                log.close()
        if self.world > 1:
            torch.distributed.barrier()  # rank 0's last checkpoint is written when all return
        if os.environ.get("KINBI_RANK_DIGEST"):
            write_text_atomic(f"{os.environ['KINBI_RANK_DIGEST']}.{self.rank}",
                              weights_digest(self.policy))
        return self.summary()

    def train_epoch(self, epoch: int, bar: tqdm) -> list[float]:
        """The optimiser steps of ``epoch`` (0-based), in its seeded order and noise; the
        steps' losses (the global batch's)."""
        config = self.config
        order, noise = epoch_generators(config.seed, epoch, self.rank)
        sampler = RankBatches(self.data, config.batch_size, self.rank, self.world, order)
        batches = epoch_batches(self.data, sampler, order, self.device, self.resident)
        self.policy.train()
        losses = []
        for batch in batches:
            losses.append(self.optimiser_step(batch, noise, epoch))
            bar.update(1)
            bar.set_postfix(loss=f"{losses[-1]:.4f}")
        return losses

    def optimiser_step(self, batch: dict[str, torch.Tensor], noise: torch.Generator,
                       epoch: int) -> float:
        """One step on ``batch`` with noise from ``noise``: the loss, its gradient (averaged
        over the ranks), AdamW at the scheduled learning rate, the EMA; the loss
        (TrainingDivergedError if it is not finite)."""
        config = self.config
        for group in self.opt.param_groups:
            group["lr"] = config.lr * lr_factor(self.step, self.warmup, self.total)
        with autocast(self.device, config.precision):
            if self.world > 1:
                loss = self.model(batch, noise)  # through DDP: synced gradients
            else:  # = policy(batch, noise), the loss maybe compiled
                loss = self.loss_of(self.policy.training_inputs(batch, noise))
        value = loss.item()  # the step's one host sync: checked, then logged
        if not math.isfinite(value):
            kept = f"the checkpoint of epoch {epoch}" if epoch else "no checkpoint"
            raise TrainingDivergedError(
                f"non-finite loss ({value:g}) at step {self.step + 1} (epoch "
                f"{epoch + 1}); {self.out} keeps {kept}; lower --lr or check the data")
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = _grad_norm(self.policy) if self.tracked.active else None
        self.opt.step()
        if self.world > 1:  # log the global batch's loss
            loss = loss.detach().clone()
            torch.distributed.all_reduce(loss)
            loss /= self.world
            value = loss.item()
        if self.ema is not None:
            self.ema.update(self.step)
        self.step += 1
        self.tracked.scalars(self.step, {"train/loss": value, "train/grad_norm": grad_norm,
                                         "train/lr": self.opt.param_groups[0]["lr"]})
        return value

    def end_epoch(self, epoch: int, epoch_losses: list[float], rate: float,
                  log: EpochLog) -> None:
        """After ``epoch`` (1-based) on rank 0: the monitor losses, the checkpoint, the
        periodic evaluation, the log row and curves (``rate``: samples/s)."""
        if self.monitor is None:
            raise ConfigError(f"Trainer.end_epoch runs on rank 0 only, not {self.rank}")
        self.monitored = self.monitor.losses(self.policy, self.ema, self.config.precision)
        self.commit(epoch)
        success = self.periodic_evaluation(epoch)
        log.row(epoch, self.step, sum(epoch_losses) / len(epoch_losses),
                self.opt.param_groups[0]["lr"], rate, success, self.monitored)
        self.tracked.scalars(self.step, {
            "train/samples_per_s": rate, "monitor/raw_loss": self.monitored.get("monitor_loss"),
            "monitor/ema_loss": self.monitored.get("ema_monitor_loss"),
            "eval/success_rate": float(success) if success else None})
        self.tracked.flush()

    def commit(self, epoch: int) -> None:
        """The checkpoint of ``epoch`` (1-based), committed as one unit (:func:`_save`)."""
        _save(self.out, self.bundle, self.sizes, None if self.ema is None else self.ema.state,
              self.opt, self.config, epoch, self.best, self.device, self.data.content_sha256)

    def periodic_evaluation(self, epoch: int) -> str:
        """Every ``eval_every`` epochs: roll the checkpoint just committed out; a better
        success rate than the best so far is kept in ``out/best`` and recorded (the
        checkpoint committed again). The success rate as logged (empty: not evaluated)."""
        out, config = self.out, self.config
        if not (config.eval_every and epoch % config.eval_every == 0):
            return ""
        from kinbi.learn.evaluate import evaluate

        r = evaluate(out, config.eval_episodes, seed=10_000)
        success = f"{r['success_rate']:.3f}"
        if r["success_rate"] > self.best["success_rate"]:
            self.best = {"success_rate": r["success_rate"], "epoch": epoch}
            copy_best(out)
        self.commit(epoch)
        return success

    def summary(self) -> dict:
        """:func:`train`'s summary of the run so far."""
        return {"epochs": self.config.epochs, "steps": self.step, "losses": self.losses,
                "final_loss": self.losses[-1] if self.losses else None,
                "final_monitor_loss": self.monitored.get("monitor_loss"),
                "final_ema_loss": self.monitored.get("ema_monitor_loss"),
                "best": self.best, "out": str(self.out), "rank": self.rank,
                "world_size": self.world}
