"""The three kinds of study step, each run through the :class:`StepCache`.

* :func:`collect_step`: expert demonstrations of a task (``demos.hdf5``; seeds 0, 1, ...);
* :func:`train_step`: one :class:`~kinbi.experiments.plan.Cell` on the first K demos of a
  dataset (``checkpoint/``, with ``checkpoint/best`` when trained with periodic
  evaluation);
* :func:`eval_step`: rollouts of a trained model on one :class:`EvalSetup` (the record is
  :func:`~kinbi.learn.evaluate.run_evaluation`'s result as JSON).

``workers`` (collection and evaluation processes) and the executor they run on
(:mod:`kinbi.exec`: local or Ray) are not part of any key: collection keeps the first
successful seeds and every rollout is seeded, whatever ran them where. An evaluation keeps
each finished shard of rollouts in its step's ``shards/`` directory, so an interrupted one
continues with the seeds it had not finished.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from kinbi.errors import ConfigError
from kinbi.experiments.cache import StepCache, StepResult
from kinbi.experiments.plan import Cell, EvalSetup, TrainSettings
from kinbi.experiments.provenance import dataset_sha256, rollouts_sha256

ARM = "panda"
COLLECT_SEED = 0


def collect_step(cache: StepCache, task: str, episodes: int, backend: str = "osc",
                 workers: int = 1, executor: str = "local",
                 ray_address: str | None = None) -> StepResult:
    """``episodes`` expert demonstrations of ``task`` (the first successful seeds from 0),
    ``workers`` episodes at once on ``executor`` (:mod:`kinbi.exec`; not in the key)."""
    from kinbi.data.collect import CollectConfig, collect
    from kinbi.portable_math import cache_key_part

    inputs = {"task": task, "episodes": episodes, "seed": COLLECT_SEED, "backend": backend,
              "arm": ARM} | cache_key_part()

    def work(where: Path) -> dict:
        r = collect(CollectConfig(task, episodes, where / "demos.hdf5", workers, COLLECT_SEED,
                                  backend, ARM, executor, ray_address), progress=False)
        return {"file": "demos.hdf5", "kept": r.kept, "tried": r.tried,
                "failures": r.failures, "new_episodes": r.new_episodes,
                "outputs_sha256": dataset_sha256(where / "demos.hdf5")}

    return cache.run("collect", inputs, work, f"{task} x{episodes}")


def dataset_windows(path: Path, demos: int) -> int:
    """Training windows (one per action step) of the first ``demos`` demos of a dataset."""
    from kinbi.data.store import demo_names, reading

    with reading(path) as f:
        names = demo_names(f)[:demos]
        return int(sum(int(f["data"][n].attrs["num_samples"]) for n in names))


def device_key(device: str) -> dict:
    """The part of a step's cache key that names where and how its arithmetic runs: the
    torch device (nothing on the CPU, so the keys of every step made before devices
    existed stay valid; ``auto`` without a GPU is the CPU; the device type elsewhere:
    other hardware, other bits; ``cuda`` and ``mps`` are named without this machine having
    them, as a Ray driver without a GPU schedules steps on nodes that have one; ``auto`` is
    resolved here) and ``"math": "portable"`` under ``KINBI_PORTABLE_MATH=1``
    (:mod:`kinbi.portable_math`: other kernels, other bits)."""
    from kinbi.learn.devices import resolve_device
    from kinbi.portable_math import cache_key_part

    text = str(device).strip().lower()
    kind = text.split(":")[0] if text in ("mps", "cuda") or text.startswith("cuda:") else \
        resolve_device(device).type
    return ({} if kind == "cpu" else {"device": kind}) | cache_key_part()


def train_config(cell: Cell, settings: TrainSettings, dataset: Path, out: Path,
                 device: str = "cpu"):
    """The :class:`~kinbi.learn.train.TrainConfig` of ``cell``: batch clipped to the
    dataset's windows, epochs from ``cell.step_budget`` where given."""
    from kinbi.learn.policies.base import PolicyConfig
    from kinbi.learn.train import TrainConfig

    settings = cell.settings(settings)
    windows = dataset_windows(dataset, cell.demos)
    batch = max(1, min(settings.batch_size, windows))
    epochs = cell.epochs
    if epochs is None:
        assert cell.step_budget is not None  # a cell has one of the two (Cell.__post_init__)
        epochs = max(1, math.ceil(cell.step_budget / max(1, windows // batch)))
    fields: dict[str, Any] = dict(settings.policy) | dict(cell.variant)  # PolicyConfig's
    policy = PolicyConfig(kind=cell.policy, **fields)
    return TrainConfig(dataset, out, policy,
                       epochs=epochs, batch_size=batch, lr=settings.lr,
                       warmup_epochs=settings.warmup(epochs),
                       demos=cell.demos, seed=cell.seed, ema_power=settings.ema_power,
                       compile=settings.compile, eval_every=settings.eval_every(epochs),
                       eval_episodes=max(1, settings.periodic_eval_episodes), device=device)


def train_step(cache: StepCache, cell: Cell, settings: TrainSettings,
               dataset: StepResult, device: str = "cpu") -> StepResult:
    """Train ``cell`` on ``dataset`` (a finished collect step) on ``device``; resumes an
    interrupted run."""
    from kinbi.learn.train import train

    path = dataset.path / dataset.record["file"]
    probe = train_config(cell, settings, path, Path("checkpoint"), device)
    # keys as before these fields where they hold what every run then did (fp32, the
    # EMA without warm-up); compiling changes rounding only, and a run may resume either way
    config_key = {k: v for k, v in probe.to_json().items()
                  if k not in ("dataset", "out", "device", "compile", "log")
                  and not (k == "precision" and v == "fp32")
                  and not (k == "ema_power" and v == 0.0)}
    config_key["policy"] = probe.policy.model_fields()
    inputs = {"dataset": dataset.key, "config": config_key} | device_key(device)

    def work(where: Path) -> dict:
        config = train_config(cell, settings, path, where / "checkpoint", device)
        summary = train(config, progress=False)
        best = summary["best"]
        weights = "best" if best.get("epoch") else "final"
        evaluated = where / "checkpoint" / ("best" if weights == "best" else "")
        sums = json.loads((evaluated / "policy.json").read_text()).get("sha256", {})
        return {"checkpoint": "checkpoint", "epochs": summary["epochs"],
                "steps": summary["steps"], "final_loss": summary["final_loss"],
                "final_ema_loss": summary["final_ema_loss"],
                "best": best, "batch_size": config.batch_size, "weights": weights,
                "outputs_sha256": sums.get("ema.safetensors", sums.get("model.safetensors"))}

    return cache.run("train", inputs, work, f"{cell.name} on {cell.task} K={cell.demos} "
                     f"seed {cell.seed} ({probe.epochs} epochs)")


def checkpoint_dir(model: StepResult) -> Path:
    """The weights a trained model is evaluated with: its best periodic checkpoint if it
    was trained with periodic evaluation, else its final weights."""
    base = model.path / model.record["checkpoint"]
    return base / "best" if model.record["weights"] == "best" else base


def training_log(model: StepResult) -> list[dict[str, str]]:
    """The rows of a trained model's ``log.csv`` (one per epoch, every attempt's; empty
    where the log is missing)."""
    import csv

    log = model.path / model.record["checkpoint"] / "log.csv"
    if not log.is_file():
        return []
    with log.open(newline="") as f:
        return list(csv.DictReader(f))


def loss_curve(model: StepResult) -> list[list[float]]:
    """``[[optimiser step, epoch-mean training loss], ...]`` of a trained model, from its
    :func:`training_log`."""
    return [[int(row["step"]), float(row["loss"])] for row in training_log(model)]


def training_seconds(model: StepResult) -> float:
    """What training ``model`` cost [s]: its record's seconds, or, where more, the time its
    ``log.csv`` accounts for (per epoch: optimiser steps x batch / samples per second, every
    attempt's epochs included). The log is the measure for runs whose killed attempts went
    uncounted (steps recorded before the cache counted them,
    :func:`~kinbi.experiments.cache.killed_attempt_seconds`); it leaves out checkpoint
    writes, so it is a lower bound."""
    logged, previous = 0.0, 0
    for row in training_log(model):
        step, rate = int(row["step"]), float(row["samples_per_s"])
        logged += (step - previous) * model.record["batch_size"] / rate if rate else 0.0
        previous = step
    return max(float(model.record["seconds"]), logged)


def arm_fingerprint(arm: str) -> str:
    """SHA-256 (16 hex digits) of the arm descriptions of rig ``arm`` (``ur5``,
    ``panda+ur5``): every field of each side's :class:`~kinbi.robots.spec.ArmSpec` (URDF,
    flange, home, base offset, gripper, gains), so that an evaluation on another arm is
    rerun when that arm's description changes, not taken from the cache."""
    import dataclasses
    import hashlib
    import json

    from kinbi.robots.rig import split_arms
    from kinbi.robots.spec import get_arm

    specs = [dataclasses.asdict(get_arm(name)) for name in split_arms(arm)]
    text = json.dumps(specs, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def eval_step(cache: StepCache, model: StepResult, train_task: str, setup: EvalSetup,
              episodes: int, seed: int, backend: str = "osc", workers: int = 1,
              label: str = "", device: str = "cpu", pose_limits: str = "none",
              executor: str = "local", ray_address: str | None = None,
              policy: str | None = None) -> StepResult:
    """Roll out ``model`` ``episodes`` times on ``setup`` (seeds ``seed, seed + 1, ...``),
    batched (:func:`~kinbi.learn.evaluate.run_evaluation`: the result, like the key, does not
    depend on the batch size). ``pose_limits``: of a pose policy's targets (``none``, the
    only behaviour before the option existed, keeps the keys of that time; vector policies
    pass ``none``: their delta actions are limited either way). The record holds every
    episode's seed, success, length and failure reason. ``setup.arm`` / ``setup.backend``:
    another arm type or tracker than the training data's (named in the key only when set,
    so the keys of evaluations on the training rig are those of before). ``policy``: the
    model's kind, whose registry entry may add its sampler to the key
    (:attr:`~kinbi.learn.policies.kind.PolicyKind.keys_sampler`: then the evaluation is
    refused if another sampler ran, e.g. the C sampler fell back for the model's sizes)."""
    from kinbi.learn.evaluate import EvalConfig, parse_transform, run_evaluation
    from kinbi.learn.policies.registry import policy_kind
    from kinbi.tasks.base import JOINT_NOISE_DRAWS

    task = setup.task or train_task
    backend = setup.backend or backend
    transform = setup.transform_text()
    inputs = {"model": model.key, "weights": model.record["weights"], "task": task,
              "transform": transform, "episodes": episodes, "seed": seed,
              "backend": backend} | device_key(device)
    if pose_limits != "none":
        inputs["pose_limits"] = pose_limits
    if setup.arm is not None:
        inputs["arm"] = setup.arm
        inputs["arm_spec"] = arm_fingerprint(setup.arm)
        # arms of fewer than 7 joints took fewer joint-noise draws before, so their scenes
        # differed from the Panda's for the same seed (kinbi.tasks.base.JOINT_NOISE_DRAWS)
        inputs["joint_noise_draws"] = JOINT_NOISE_DRAWS
    sampler = None
    if policy is not None and policy_kind(policy).keys_sampler:
        from kinbi.learn.inference.select import expected_sampler

        sampler = inputs["sampler"] = expected_sampler(policy, device)

    def work(where: Path) -> dict:
        # the transform as an SE(3) (the identity where none): journals keep its entries
        config = EvalConfig(checkpoint_dir(model), episodes, seed=seed, task=task,
                            backend=backend, transform=parse_transform(transform),
                            workers=workers, device=device, pose_limits=pose_limits,
                            arm=setup.arm, executor=executor, ray_address=ray_address,
                            journal=where / "shards")
        r = run_evaluation(config).to_json()
        r.pop("checkpoint", None)
        if sampler is not None and r["sampler"] != sampler:
            raise ConfigError(f"{label or model.key}: the evaluation ran the {r['sampler']} "
                              f"sampler, where its cache key names {sampler} (the C sampler "
                              "does not take this model's sizes: train a width that is a "
                              "multiple of 16)")
        return r | {"setup": setup.label, "transform": transform, "task": task,
                    "backend": backend,
                    "outputs_sha256": rollouts_sha256(r)}

    return cache.run("eval", inputs, work,
                     f"{label or model.key} on {setup.label} x{episodes}")
