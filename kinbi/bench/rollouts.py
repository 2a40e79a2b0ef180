"""Batched-rollout throughput: episodes per minute, policy and simulation milliseconds per
control step, for several lockstep batch sizes (:func:`kinbi.learn.evaluate.run_evaluation`).

The policy has the real shapes (thesis appendix B defaults, the ``lift`` task's
observations) and random weights: it never succeeds, so every episode runs the full
``horizon`` and all batch sizes do the same work. ``policy_ms_per_step`` and
``sim_ms_per_step`` are per episode and control step (the policy's batched call divided
among the episodes it served); ``speedup`` is episodes per minute against the first batch
size given.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from kinbi.learn.checkpoint import PolicyBundle, save_policy
from kinbi.learn.data import WindowConfig, WindowDataset
from kinbi.learn.evaluate import EvalConfig, run_evaluation
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.policies.registry import data_form
from kinbi.learn.train import policy_for_dataset

TASK = "lift"
DEFAULT_HORIZON = 100
"""Control steps per benchmark episode (5 s of the task at 20 Hz)."""


def random_checkpoint(kind: str, out: Path, demos: Path) -> Path:
    """A checkpoint of a ``kind`` policy with random weights for the observations of the
    dataset ``demos`` (its normaliser, keys and env_args)."""
    config = PolicyConfig(kind=kind)
    form = data_form(kind).name
    data = WindowDataset(demos, WindowConfig(config.obs_horizon, config.pred_horizon, form))
    policy, sizes, keys = policy_for_dataset(config, data, seed=0)
    save_policy(out, PolicyBundle(policy, data.normalizer, data.env_args, keys), sizes)
    return out


def bench_eval(kind: str, episodes: int = 100, batches: tuple[int, ...] = (1, 8, 32, 100),
               device: str = "cpu", horizon: int = DEFAULT_HORIZON, workers: int = 1,
               say: Callable[[dict[str, Any]], object] | None = None, executor: str = "local",
               ray_address: str | None = None) -> dict:
    """Throughput of ``kind`` per batch size (module doc), the rollouts on ``executor``
    (:mod:`kinbi.exec`, ``workers`` shards at once), with the executor's overhead per
    shard [ms]."""
    from kinbi.bench.executors import shard_overhead_ms
    from kinbi.data.collect import CollectConfig, collect

    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="kinbi-bench-eval-") as tmp:
        demos = Path(tmp) / f"{TASK}.hdf5"
        collect(CollectConfig(TASK, 2, demos), progress=False)
        checkpoint = random_checkpoint(kind, Path(tmp) / kind, demos)
        for batch in batches:
            r = run_evaluation(EvalConfig(checkpoint, episodes, seed=0, device=device,
                                          batch=batch, horizon=horizon, workers=workers,
                                          executor=executor, ray_address=ray_address))
            row = {"batch": r.batch, "episodes": r.episodes,
                   "episodes_per_minute": 60.0 * r.episodes / r.seconds,
                   "policy_ms_per_step": r.policy_ms_per_step,
                   "sim_ms_per_step": r.sim_ms_per_step, "seconds": r.seconds,
                   "sampler": r.sampler, "device": r.device, "shards": r.shards,
                   "workers": workers, "executor": executor}
            rows.append(row)
            if say:
                say(row)
    base = rows[0]["episodes_per_minute"]
    for row in rows:
        row["speedup"] = row["episodes_per_minute"] / base
    return {"policy": kind, "task": TASK, "horizon": horizon, "workers": workers,
            "executor": executor,
            "overhead_ms_per_task": shard_overhead_ms(executor, workers, ray_address),
            "threads": torch.get_num_threads(), "runs": rows}
