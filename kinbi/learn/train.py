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
"""

from __future__ import annotations

import contextlib
import copy
import csv
import hashlib
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from kinbi.errors import ConfigError
from kinbi.learn.checkpoint import (
    CheckpointError,
    PolicyBundle,
    build_policy,
    policy_writers,
)
from kinbi.learn.data import WindowConfig, WindowDataset
from kinbi.learn.devices import autocast, check_precision, resolve_device
from kinbi.learn.ema import EMA_POWER, WeightEMA
from kinbi.learn.policies.base import Policy, PolicyConfig
from kinbi.learn.policies.registry import data_form
from kinbi.learn.tracking import RunLog, check_tracker
from kinbi.outputs import OutputLock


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
            ``out/tb``, :mod:`kinbi.learn.tracking`) or ``none``.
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
        d["dataset"], d["out"] = str(self.dataset), str(self.out)
        return d


class TrainingDivergedError(CheckpointError):
    """The loss became NaN or infinite; the last checkpoint (of the last finished epoch)
    is kept as it was."""


def _to(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    if device.type == "cpu":
        return batch
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


RESIDENT_FRACTION = 0.25
"""The whole training set moves to an accelerator when it takes at most this fraction of
the device's free memory."""


class ResidentWindows:
    """Every window of a dataset, normalised, stacked as tensors on one device; batches are
    index lookups there (no per-sample collation, no host-to-device copy per step)."""

    def __init__(self, tensors: dict[str, torch.Tensor]):
        self.tensors = tensors

    def batches(self, sampler: RankBatches, order: torch.Generator):
        """The batches of ``sampler``, drawing from ``order`` exactly what a DataLoader with
        ``generator=order`` draws (its base seed first), so the data order is the same."""
        torch.empty((), dtype=torch.int64).random_(generator=order)
        device = next(iter(self.tensors.values())).device
        for rows in sampler:
            index = torch.as_tensor(rows, device=device)
            yield {k: v.index_select(0, index) for k, v in self.tensors.items()}


def resident_windows(data: WindowDataset, device: torch.device,
                     force: bool = False) -> ResidentWindows | None:
    """:class:`ResidentWindows` of ``data`` on ``device`` when they fit (see
    :data:`RESIDENT_FRACTION`; ``force``: always), else None (batches then move to the device
    one by one, from pinned memory on CUDA)."""
    first = data[0]
    nbytes = len(data) * sum(v.numel() * v.element_size() for v in first.values())
    if not force:
        if device.type != "cuda":
            return None
        free, _ = torch.cuda.mem_get_info(device)
        if nbytes > RESIDENT_FRACTION * free:
            return None
    loader = torch.utils.data.DataLoader(data, batch_size=4096, shuffle=False)
    parts = [_normalise(b, data) for b in loader]
    return ResidentWindows({k: torch.cat([p[k] for p in parts]).to(device) for k in first})


def _param_groups(policy) -> list[dict]:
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
    return dataset.form.normalise(batch, dataset.normalizer)


class RankBatches(torch.utils.data.Sampler):
    """One rank's share of the batches of a seeded shuffle (see the module docstring).

    The global batches are those of ``DataLoader(shuffle=True, drop_last=True,
    generator=generator)``; rank ``rank`` of ``world`` gets rows ``[rank b, (rank + 1) b)``
    of each, ``b = batch_size // world``. With ``world = 1`` the batches are the
    DataLoader's own, provided the DataLoader is given the same ``generator`` (it draws its
    base seed from it before the shuffle).
    """

    def __init__(self, data, batch_size: int, rank: int, world: int,
                 generator: torch.Generator):
        if batch_size % world:
            raise ConfigError(f"batch_size {batch_size} is not divisible by the world size "
                              f"{world} (the global batch is split evenly across ranks)")
        self.batches = torch.utils.data.BatchSampler(
            torch.utils.data.RandomSampler(data, generator=generator), batch_size, True)
        self.rank, self.per_rank = rank, batch_size // world

    def __len__(self) -> int:
        return len(self.batches)

    def __iter__(self):
        lo = self.rank * self.per_rank
        for batch in self.batches:
            yield batch[lo:lo + self.per_rank]


def _distributed(backend: str = "gloo") -> tuple[int, int, bool]:
    """(rank, world size, whether this call started the process group): joins a
    ``backend`` group (NCCL on CUDA, gloo on the CPU) when torchrun's environment variables
    are set."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size(), False
    if not all(k in os.environ for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK")) \
            or int(os.environ["WORLD_SIZE"]) < 2:
        return 0, 1, False
    if not dist.is_available():
        raise ConfigError("WORLD_SIZE > 1 but this torch build has no torch.distributed")
    dist.init_process_group(backend)
    return dist.get_rank(), dist.get_world_size(), True


def _config_diff(old: dict, new: dict, prefix: str = "") -> list[str]:
    """``key: old -> new`` for every differing entry of two (nested) config dicts."""
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "(absent)"), new.get(k, "(absent)")
        if isinstance(a, dict) and isinstance(b, dict):
            out += _config_diff(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: {a!r} there, {b!r} asked")
    return out


def _weights_digest(policy) -> str:
    h = hashlib.sha256()
    for k, v in sorted(policy.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().contiguous().cpu().numpy().tobytes())
    return h.hexdigest()


def train(config: TrainConfig, progress: bool = True,
          allow_other_dataset: bool = False) -> dict:
    """Train (or resume) and return a summary: epochs, final loss, samples/s, best eval.

    Resuming refuses a dataset whose content differs from the one the run began on
    (:attr:`~kinbi.learn.data.WindowDataset.content_sha256`) unless
    ``allow_other_dataset``. Under ``torchrun`` every rank runs this; see the module
    docstring.
    """
    device = resolve_device(config.device)  # an unavailable device fails before any work
    rank, world, owns_group = _distributed("nccl" if device.type == "cuda" else "gloo")
    if device.type == "cuda" and world > 1:  # one GPU per rank
        device = torch.device(f"cuda:{int(os.environ['LOCAL_RANK'])}")
    try:
        return _train(config, progress, rank, world, device, allow_other_dataset)
    finally:
        if owns_group:
            import torch.distributed as dist

            dist.destroy_process_group()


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
        return _train_locked(config, progress, rank, world, device, allow_other_dataset)


def _train_locked(config: TrainConfig, progress: bool, rank: int, world: int,
                  device: torch.device, allow_other_dataset: bool = False) -> dict:
    from tqdm import tqdm

    from kinbi.learn.commit import recover

    pc = config.policy
    if rank == 0:  # a commit a kill cut short: finished (journal written) or undone
        for directory in (Path(config.out), Path(config.out) / "best"):
            if directory.is_dir():
                recover(directory)
    data = WindowDataset(config.dataset, WindowConfig(pc.obs_horizon, pc.pred_horizon,
                                                      data_form(pc.kind).name, config.demos))
    if len(data) < config.batch_size:
        raise ConfigError(f"{config.dataset}: {len(data)} windows ({len(data.episodes)} "
                          f"demos), fewer than one batch of {config.batch_size}")
    # initialised on the CPU: the same weights on any device
    policy, sizes, keys = policy_for_dataset(pc, data, config.seed)
    policy.to(device)
    opt = make_optimizer(policy, config.lr, device)
    steps_per_epoch = len(data) // config.batch_size
    total = steps_per_epoch * config.epochs
    warmup = steps_per_epoch * config.warmup_epochs
    ema_state = {k: v.detach().clone() for k, v in policy.state_dict().items()} \
        if config.ema_decay > 0 else None
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    start_epoch, best = 0, {"success_rate": -1.0, "epoch": None}
    state_json = out / "train_state.json"
    if state_json.is_file():  # resume
        start_epoch, best, ema_state = _resume(
            out, config, policy, ema_state, opt,
            None if allow_other_dataset else data.content_sha256)
    ema = WeightEMA(policy, config.ema_decay, config.ema_power, ema_state) \
        if ema_state is not None else None
    monitor = MonitorBatches(data, config.batch_size, policy, device) if rank == 0 else None
    loss_of = torch.compile(policy.training_loss) if config.compile else policy.training_loss
    bundle = PolicyBundle(policy, data.normalizer, data.env_args, keys)
    lead = rank == 0  # the one rank that writes files and shows progress
    model = policy
    if world > 1:  # all-reduces gradients
        model = torch.nn.parallel.DistributedDataParallel(
            policy, device_ids=[device.index] if device.type == "cuda" else None)
    resident = resident_windows(data, device) if device.type != "cpu" else None
    log_path = out / "log.csv"
    new_log = not log_path.exists() or start_epoch == 0
    columns = LOG_COLUMNS if new_log else _log_header(log_path)  # an older run's: its own
    log = open(log_path, "w" if new_log else "a", newline="") if lead else None
    writer = csv.DictWriter(log, columns, extrasaction="ignore") if lead else None
    if new_log and lead:
        writer.writeheader()
    losses: list[float] = []
    monitored: dict[str, float] = {}
    tracked = RunLog(out, config.log if lead else "none", start_epoch * steps_per_epoch,
                     config.to_json(), data.content_sha256)
    bar = tqdm(total=total, initial=start_epoch * steps_per_epoch, unit="step",
               desc=f"{pc.kind} on {Path(config.dataset).name}", disable=not progress or not lead)
    step = start_epoch * steps_per_epoch
    try:
        for epoch in range(start_epoch, config.epochs):
            order = torch.Generator().manual_seed(config.seed * 100_003 + epoch)
            noise = torch.Generator().manual_seed(config.seed * 100_003 + epoch + 7919
                                                  + rank * 1_000_003)
            batches = RankBatches(data, config.batch_size, rank, world, order)
            if resident is not None:
                loader = resident.batches(batches, order)
            else:
                loader = (_to(_normalise(b, data), device) for b in torch.utils.data.DataLoader(
                    data, batch_sampler=batches, generator=order,
                    pin_memory=device.type == "cuda"))
            policy.train()
            t0, epoch_losses = time.perf_counter(), []
            for batch in loader:
                for group in opt.param_groups:
                    group["lr"] = config.lr * _lr_factor(step, warmup, total)
                with autocast(device, config.precision):
                    if world > 1:
                        loss = model(batch, noise)  # through DDP: synced gradients
                    else:  # = policy(batch, noise), the loss maybe compiled
                        loss = loss_of(policy.training_inputs(batch, noise))
                value = loss.item()  # the step's one host sync: checked, then logged
                if not math.isfinite(value):
                    kept = f"the checkpoint of epoch {epoch}" if epoch else "no checkpoint"
                    raise TrainingDivergedError(
                        f"non-finite loss ({value:g}) at step {step + 1} (epoch "
                        f"{epoch + 1}); {out} keeps {kept}; lower --lr or check the data")
                opt.zero_grad(set_to_none=True)
                loss.backward()
                grad_norm = _grad_norm(policy) if tracked.active else None
                opt.step()
                if world > 1:  # log the global batch's loss
                    loss = loss.detach().clone()
                    torch.distributed.all_reduce(loss)
                    loss /= world
                    value = loss.item()
                if ema is not None:
                    ema.update(step)
                step += 1
                epoch_losses.append(value)
                tracked.scalars(step, {"train/loss": value, "train/grad_norm": grad_norm,
                                       "train/lr": opt.param_groups[0]["lr"]})
                bar.update(1)
                bar.set_postfix(loss=f"{epoch_losses[-1]:.4f}")
            rate = len(epoch_losses) * config.batch_size / (time.perf_counter() - t0)
            losses.extend(epoch_losses)
            if not lead:
                continue
            success = ""
            monitored = monitor.losses(policy, ema, config.precision)
            ema_tensors = None if ema is None else ema.state
            _save(out, bundle, sizes, ema_tensors, opt, config, epoch + 1, best, device,
                  data.content_sha256)
            if config.eval_every and (epoch + 1) % config.eval_every == 0:
                from kinbi.learn.evaluate import evaluate

                r = evaluate(out, config.eval_episodes, seed=10_000)
                success = f"{r['success_rate']:.3f}"
                if r["success_rate"] > best["success_rate"]:
                    best = {"success_rate": r["success_rate"], "epoch": epoch + 1}
                    _copy_best(out)
                _save(out, bundle, sizes, ema_tensors, opt, config, epoch + 1, best, device,
                      data.content_sha256)
            writer.writerow({"epoch": epoch + 1, "step": step,
                             "loss": f"{sum(epoch_losses) / len(epoch_losses):.6f}",
                             "lr": f"{opt.param_groups[0]['lr']:.3e}",
                             "samples_per_s": f"{rate:.1f}", "eval_success": success,
                             **{k: f"{v:.6f}" for k, v in monitored.items()}})
            log.flush()
            tracked.scalars(step, {"train/samples_per_s": rate,
                                   "monitor/raw_loss": monitored.get("monitor_loss"),
                                   "monitor/ema_loss": monitored.get("ema_monitor_loss"),
                                   "eval/success_rate": float(success) if success else None})
            tracked.flush()
    finally:
        tracked.close()
        bar.close()
        if log is not None:
            log.close()
    if world > 1:
        torch.distributed.barrier()  # rank 0's last checkpoint is written when all return
    if os.environ.get("KINBI_RANK_DIGEST"):
        Path(f"{os.environ['KINBI_RANK_DIGEST']}.{rank}").write_text(_weights_digest(policy))
    return {"epochs": config.epochs, "steps": step, "losses": losses,
            "final_loss": losses[-1] if losses else None,
            "final_monitor_loss": monitored.get("monitor_loss"),
            "final_ema_loss": monitored.get("ema_monitor_loss"),
            "best": best, "out": str(out), "rank": rank, "world_size": world}


LOG_COLUMNS = ("epoch", "step", "loss", "lr", "samples_per_s", "eval_success",
               "monitor_loss", "ema_monitor_loss")
"""``log.csv``'s columns, one row per epoch: the epoch's mean training loss (raw weights,
each step's own batch), the learning rate at its end, samples/s, the periodic success rate
(if evaluated), and the loss of the raw and of the evaluated (EMA) weights on the same
fixed windows and noise (:class:`MonitorBatches`), comparable from epoch to epoch and run to
run. Runs begun before the last two columns existed keep their header when resumed."""


def _grad_norm(policy: Policy) -> float:
    """Global L2 norm of the policy's gradient (over every parameter that has one)."""
    grads = [p.grad for p in policy.parameters() if p.grad is not None]
    if not grads:
        return 0.0
    return float(torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads))))


def _log_header(path: Path) -> tuple[str, ...]:
    with path.open(newline="") as f:
        return tuple(next(csv.reader(f), LOG_COLUMNS))


def make_optimizer(policy: Policy, lr: float, device: torch.device) -> torch.optim.AdamW:
    """AdamW with the thesis's β = (0.9, 0.95) and per-kind weight decay
    (:func:`_param_groups`), as one fused kernel on the CPU and CUDA (elementwise, so
    the same update as the per-tensor loop to float32 rounding, in one call)."""
    fused = device.type in ("cpu", "cuda")
    return torch.optim.AdamW(_param_groups(policy), lr=lr, betas=(0.9, 0.95),
                             fused=fused or None)


MONITOR_BATCHES = 4
"""Batches of :class:`MonitorBatches` (at most; a smaller dataset gives fewer)."""

MONITOR_SEED = 20_011
"""Seed of the monitored windows and their noise: the same for every run of a dataset."""


class MonitorBatches:
    """A few fixed batches of training windows with fixed noise
    (:meth:`~kinbi.learn.policies.base.Policy.training_inputs`, drawn once), on which a
    trainer measures the loss of its raw and of its evaluated (EMA) weights after every
    epoch: the same windows and noise whatever the run's seed, epoch or length, so the two
    curves compare across epochs and runs, which the epoch-mean loss (other batches, other
    noise every step) does only roughly."""

    def __init__(self, data: WindowDataset, batch_size: int, policy: Policy,
                 device: torch.device):
        g = torch.Generator().manual_seed(MONITOR_SEED)
        count = max(1, min(MONITOR_BATCHES, len(data) // batch_size))
        order = torch.randperm(len(data), generator=g)[:count * batch_size].tolist()
        self.inputs = []
        for i in range(count):
            rows = [data[j] for j in order[i * batch_size:(i + 1) * batch_size]]
            batch = _to(_normalise(torch.utils.data.default_collate(rows), data), device)
            self.inputs.append(policy.training_inputs(batch, g))
        self._shadow: Policy | None = None

    @torch.no_grad()
    def losses(self, policy: Policy, ema: WeightEMA | None, precision: str = "fp32"
               ) -> dict[str, float]:
        """``monitor_loss`` (the raw weights) and ``ema_monitor_loss`` (the evaluated ones:
        the EMA, or the raw weights without one), means over the batches, dropout off."""
        if ema is not None and self._shadow is None:  # a copy that holds the EMA weights
            self._shadow = copy.deepcopy(policy)
        was_training = policy.training
        policy.eval()
        device = next(policy.parameters()).device
        try:
            with autocast(device, precision):
                raw = [float(policy.training_loss(i)) for i in self.inputs]
                avg = raw
                if ema is not None:
                    self._shadow.load_state_dict(ema.state)
                    self._shadow.eval()
                    avg = [float(self._shadow.training_loss(i)) for i in self.inputs]
        finally:
            policy.train(was_training)
        return {"monitor_loss": sum(raw) / len(raw), "ema_monitor_loss": sum(avg) / len(avg)}


RUN_FILES = frozenset({"model.safetensors", "ema.safetensors", "policy.json", "log.csv",
                       "train_state.json", "train_state.safetensors", "best", "commit.json",
                       "tb"})
"""What a run directory holds (``*.tmp`` and ``*.next`` files of an interrupted write
aside)."""


def check_run_directory(out: Path, kind: str) -> None:
    """``out`` can take a run of policy ``kind``: absent, empty, a run to resume
    (``train_state.json``), or a run of ``kind`` begun here (its ``log.csv``) whose first
    checkpoint was never completed. Anything else is refused before a byte is written
    (CheckpointError naming it): a directory of other files (a dataset's, a project's), a
    checkpoint copied or exported without its training state (no log: a ``best/`` copy),
    or a checkpoint of another kind, which a fresh run would overwrite."""
    if not out.is_dir():
        return
    entries = {p.name for p in out.iterdir() if not p.name.endswith((".tmp", ".next"))}
    if not entries or "train_state.json" in entries:
        return
    others = sorted(entries - RUN_FILES)
    if others:
        raise CheckpointError(f"{out}: holds files that are not a training run's ("
                              f"{', '.join(others[:3])}{', ...' if len(others) > 3 else ''})"
                              "; choose a new or empty --out")
    held = _held_kind(out) if "policy.json" in entries else None
    if held is not None and held != kind:
        raise CheckpointError(f"{out}: holds a {held!r} checkpoint, not {kind!r}; "
                              "choose another --out")
    if "log.csv" not in entries:
        raise CheckpointError(f"{out}: holds a checkpoint without its training state "
                              "(train_state.json) or log: a copy, which a new run would "
                              "overwrite; choose another --out")


def _held_kind(out: Path) -> str | None:
    try:
        return json.loads((out / "policy.json").read_text()).get("kind")
    except (OSError, ValueError, AttributeError):
        return None


def _resume(out: Path, config: TrainConfig, policy, ema, opt, dataset_sha256: str | None
            ) -> tuple[int, dict, dict | None]:
    """Restore weights, EMA and optimiser from ``out``; (start epoch, best eval, EMA).
    ``dataset_sha256``: the content hash the run must have begun on (None: not checked;
    runs written before the hash was recorded are not checked either)."""
    try:
        meta = json.loads((out / "train_state.json").read_text())
        # fields older runs lack: what they were trained with (the EMA without warm-up)
        held = {"device": config.device, "precision": "fp32", "ema_power": 0.0,
                "compile": False, "log": config.log, **meta["config"]}
        held["policy"] = PolicyConfig.from_dict(held["policy"]).to_dict()  # older fields
        same = {k: held[k] for k in ("epochs", "out", "device", "compile", "log")}  # may
        # differ on resume
        if meta.get("dataset_sha256") is not None:  # the content decides, not its spelling
            same["dataset"] = held["dataset"]  # (w/x.hdf5, ./w/x.hdf5, a moved copy)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{out / 'train_state.json'}: corrupt ({exc!r}); delete the "
                              "directory or choose another --out") from None
    if held != config.to_json() | same:
        diff = _config_diff(held, config.to_json() | same)
        raise CheckpointError(f"{out}: holds a run with another configuration ("
                              f"{'; '.join(diff)}); choose another --out")
    from kinbi.learn.commit import CommitError, verify

    try:  # the files of one epoch, as committed (runs from before the manifest: unchecked)
        verify(out, meta.get("files", {}))
    except CommitError as exc:
        raise CheckpointError(f"{out}: cannot resume: {exc}; the files there are not one "
                              "epoch's whole checkpoint; delete the directory or choose "
                              "another --out") from None
    began_on = meta.get("dataset_sha256")
    if dataset_sha256 is not None and began_on is not None and began_on != dataset_sha256:
        raise CheckpointError(f"{out}: this run began on other data than {config.dataset} "
                              "holds now (its content hash differs); pass "
                              "--allow-other-dataset to continue on it, or choose another --out")
    try:
        policy.load_state_dict(load_file(str(out / "model.safetensors")))
        if ema is not None:
            device = next(policy.parameters()).device
            ema = {k: v.to(device) for k, v in load_file(str(out / "ema.safetensors")).items()}
        opt.load_state_dict(_unflat_optimizer(load_file(str(out / "train_state.safetensors")),
                                              meta["optimizer"]))
        return meta["epoch"], meta["best"], ema
    except (OSError, ValueError, KeyError, TypeError, RuntimeError, SafetensorError) as exc:
        raise CheckpointError(f"{out}: cannot resume, the checkpoint is corrupt or incomplete "
                              f"({type(exc).__name__}: {exc}); delete the directory or choose "
                              "another --out") from None


COMMIT_HOOK = None
"""Called at every point of a checkpoint's commit where a kill could land
(:func:`kinbi.learn.commit.commit_files`); tests set it to interrupt one there."""

STATE_FILES = ("model.safetensors", "ema.safetensors", "policy.json",
               "train_state.safetensors")
"""The files ``train_state.json`` vouches for (by SHA-256), every one of them committed
with it as one unit."""


def _save(out: Path, bundle: PolicyBundle, sizes: dict, ema, opt, config: TrainConfig,
          epoch: int, best: dict, device: torch.device, dataset_sha256: str) -> None:
    """Commit the checkpoint of ``epoch`` as one unit (:mod:`kinbi.learn.commit`): a kill
    or a full disk at any point leaves the previous epoch's files whole, or this epoch's
    once its journal is written; ``train_state.json`` holds the SHA-256 of every other file
    (checked on resume). Tensors are written from the CPU (safetensors keep no device): it
    loads anywhere; ``trained_on`` only records where it was made. SIGINT / SIGTERM take
    effect only once the commit is done."""
    from kinbi.learn.commit import NEXT, commit_files, file_sha256, recover
    from kinbi.outputs import os_reason
    from kinbi.workers import signals_deferred

    writers = policy_writers(bundle, sizes, ema, extra={
        "epoch": epoch, "trained_on": str(device), "precision": config.precision})
    tensors, meta = _flat_optimizer(opt)
    tensors = {k: v.detach().contiguous().cpu() for k, v in tensors.items()}
    writers["train_state.safetensors"] = lambda path: save_file(tensors, str(path))

    def write_state(path: Path) -> None:  # last: the sums of the files staged before it
        files = {name: file_sha256(out / (name + NEXT)) for name in writers
                 if name != "train_state.json"}
        path.write_text(json.dumps({"config": config.to_json(), "epoch": epoch,
                                    "best": best, "optimizer": meta,
                                    "dataset_sha256": dataset_sha256, "files": files},
                                   indent=1))
    writers["train_state.json"] = write_state
    try:
        with signals_deferred():
            commit_files(out, writers, COMMIT_HOOK)
    except (OSError, SafetensorError) as exc:
        held = epoch if recover(out) == "completed" else epoch - 1
        raise CheckpointError(f"{out}: cannot write the checkpoint of epoch {epoch} "
                              f"({os_reason(exc)}); the files there "
                              f"hold epoch {held}; free space and run the same command "
                              "again to resume") from None


def _copy_best(out: Path) -> None:
    """``out``'s weights and ``policy.json`` into ``out/best``, committed as one unit."""
    from kinbi.learn.commit import commit_files

    names = [n for n in ("model.safetensors", "ema.safetensors", "policy.json")
             if (out / n).is_file()]
    commit_files(out / "best", {
        n: (lambda path, src=out / n: path.write_bytes(src.read_bytes())) for n in names})
