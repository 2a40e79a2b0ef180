"""Success rates over seeds: one row per (task, policy, K, evaluation setup).

Each row holds the per-seed rates, their mean, min and max (the thesis's format), the
pooled rollouts (successes / rollouts over all seeds) with their Wilson 95 % interval, and
the thesis's figure for the same cell where it has one.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from kinbi.experiments.thesis_results import thesis_rate


@dataclass(frozen=True)
class Measured:
    """One model's evaluation on one setup."""

    task: str
    policy: str
    demos: int
    seed: int
    setup: str
    successes: int
    rollouts: int


def summarize(study: str, measured: Iterable[Measured]) -> list[dict]:
    """Rows grouped by (task, policy, demos, setup), in first-seen order."""
    from kinbi.learn.evaluate import wilson_interval

    groups: dict[tuple, list[Measured]] = {}
    for m in measured:
        groups.setdefault((m.task, m.policy, m.demos, m.setup), []).append(m)
    rows = []
    for (task, policy, demos, setup), ms in groups.items():
        ms = sorted(ms, key=lambda m: m.seed)
        rates = [m.successes / m.rollouts for m in ms]
        wins, n = sum(m.successes for m in ms), sum(m.rollouts for m in ms)
        lo, hi = wilson_interval(wins, n)
        ref = thesis_rate(study, task, policy.split("[")[0], demos, setup)  # variants too
        rows.append({
            "task": task, "policy": policy, "demos": demos, "setup": setup,
            "seeds": [m.seed for m in ms], "rates": rates,
            "mean": sum(rates) / len(rates), "min": min(rates), "max": max(rates),
            "successes": wins, "rollouts": n, "wilson95": [lo, hi],
            "thesis": None if ref is None else ref._asdict(),
        })
    return rows
