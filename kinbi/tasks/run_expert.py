"""Run a task's waypoint expert over seeded episodes and summarise (``kinbi expert``)."""

from __future__ import annotations

from collections import Counter

import numpy as np
from tqdm import tqdm

from kinbi.tasks import make_task
from kinbi.tasks.expert import WaypointExpert


def run_expert(task: str, episodes: int, seed: int = 0, backend: str = "osc",
               arm: str = "panda", progress: bool = True) -> dict:
    """Episodes use seeds ``seed, seed + 1, …``; returns a JSON-ready summary."""
    expert = WaypointExpert(make_task(task, backend=backend, arm=arm))
    results = []
    warnings = 0
    bar = tqdm(range(seed, seed + episodes), desc=f"{task} ({backend})", disable=not progress,
               unit="ep")
    for s in bar:
        results.append((s, expert.rollout(s)))
        warnings += int(sum(w.number for w in expert.env.data.warning))
        bar.set_postfix(success=f"{np.mean([r.success for _, r in results]):.2f}")
    failures = Counter(r.reason.split(":")[0] for _, r in results if not r.success)
    return {
        "task": task,
        "backend": backend,
        "arm": arm,
        "episodes": episodes,
        "seed": seed,
        "success_rate": float(np.mean([r.success for _, r in results])),
        "mean_length": float(np.mean([r.length for _, r in results])),
        "seconds_per_episode": float(np.mean([r.seconds for _, r in results])),
        "failed_seeds": [s for s, r in results if not r.success],
        "failure_reasons": dict(failures),
        "mujoco_warnings": warnings,
    }
