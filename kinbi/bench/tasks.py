"""``kinbi bench tasks``: environment steps per second and expert episodes per minute.

Env steps: random delta actions in [-0.3, 0.3] (the arms move), each ``step`` including the
tracker's 25 substeps, the observation and the success check. Expert episodes: full
:class:`~kinbi.tasks.expert.WaypointExpert` rollouts with the plan check, on one core.
"""

from __future__ import annotations

import time

import numpy as np

from kinbi.tasks import make_task
from kinbi.tasks.expert import WaypointExpert


def bench_task(name: str, backend: str = "osc", env_steps: int = 300,
               episodes: int = 5) -> dict:
    env = make_task(name, backend=backend)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    shape = env.action_space.shape
    assert shape is not None  # a Box's (gymnasium types Env.action_space as any Space)
    actions = rng.uniform(-0.3, 0.3, size=(env_steps, *shape))
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset(seed=0)
    steps_per_second = env_steps / (time.perf_counter() - start)
    expert = WaypointExpert(env)
    start = time.perf_counter()
    results = [expert.rollout(seed) for seed in range(episodes)]
    elapsed = time.perf_counter() - start
    return {
        "task": name,
        "backend": backend,
        "env_steps_per_second": steps_per_second,
        "episodes_per_minute": 60.0 * episodes / elapsed,
        "expert_success": float(np.mean([r.success for r in results])),
        "mean_length": float(np.mean([r.length for r in results])),
    }
