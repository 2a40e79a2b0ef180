"""How the study tables print a cell: the thesis's rates, kinbi's with their counts and
Wilson interval, the policy kinds' short names, and the words for a cell not measured."""

from __future__ import annotations

import kinbi.experiments.thesis_results as thesis
from kinbi.learn.policies.registry import POLICIES, policy_kind

NOT_RUN = "not run yet"


def short_label(kind: str) -> str:
    """A policy kind's name in tables (its registry entry's), else the name itself."""
    return policy_kind(kind).short_label if kind in POLICIES else kind


def fmt_thesis(rate: thesis.Rate | None) -> str:
    return "—" if rate is None else f"{rate.mean:.2f} [{rate.min:.2f}-{rate.max:.2f}]"


def fmt_kinbi(row: dict | None) -> str:
    """``mean (successes/rollouts; Wilson 95 % lo-hi)``, with ``[min-max]`` over seeds
    where there are several."""
    if row is None:
        return NOT_RUN
    lo, hi = row["wilson95"]
    counts = f"({row['successes']}/{row['rollouts']}; {lo:.2f}-{hi:.2f})"
    if len(row["seeds"]) == 1:
        return f"{row['mean']:.2f} {counts}"
    return f"{row['mean']:.2f} [{row['min']:.2f}-{row['max']:.2f}] {counts}"


NOT_IN_PRESET = "not in preset"
"""A cell the preset does not run (the cpu preset's K = 1, 256, 1 000): no JSON is missing."""
