"""The ``budget`` preset's tables beside the ``cpu`` preset's and the thesis's: per model
(task, policy kind, K) the three success rates, the budget model's optimiser steps, its
core-hours (steps times the measured cost of one, :mod:`kinbi.experiments.compute`) and
the thesis's steps for the same cell over the budget's. Rows are the budget plan's cells,
so a model not run yet shows as such; the budget's policies carry their recipe in their
names (``dp[lr=0.001]``) and are matched to the cpu and thesis columns by kind. A model
measured on fewer seeds than the plan trains (a part run with ``--seeds``) says so."""

from __future__ import annotations

import kinbi.experiments.thesis_results as thesis
from kinbi.experiments.table_format import (
    NOT_IN_PRESET,
    NOT_RUN,
    fmt_kinbi,
    fmt_thesis,
    short_label,
)
from kinbi.learn.policies.config import kind_of


def _row(payload: dict | None, task: str, kind: str, demos: int | None) -> dict | None:
    """The evaluation row of ``kind`` on ``task`` at K = ``demos`` (None: the largest K)."""
    rows = [r for r in (payload or {}).get("results", [])
            if r["task"] == task and kind_of(r["policy"]) == kind and r["setup"] == "train_task"
            and (demos is None or r["demos"] == demos)]
    return max(rows, key=lambda r: r["demos"]) if rows else None


def _steps(payload: dict | None, task: str, name: str, demos: int) -> list[int]:
    return [m["steps"] for m in (payload or {}).get("models", [])
            if m["task"] == task and m["policy"] == name and m["demos"] == demos]


def _thesis_rate(study: str, task: str, kind: str, demos: int):
    if study == "sanity":
        return thesis.SANITY.get(task, {}).get(kind)
    return thesis.SAMPLE_EFFICIENCY.get(task, {}).get(kind, {}).get(demos)


def budget_table(study: str, cpu: dict | None, budget: dict | None) -> str:
    """``study``'s (``sanity``: table C.1, ``sample_efficiency``: C.2) budget models, one row
    each (module docstring); ``cpu``, ``budget``: the presets' merged result payloads."""
    from kinbi.experiments.compute import cell_core_seconds, thesis_model_steps
    from kinbi.experiments.studies import get_study

    plan = get_study(study).plan("budget", ())
    cpu_cells = {(c.task, c.policy, c.demos) for c in get_study(study).plan("cpu", ()).cells}
    lines = ["| task | policy | K | thesis | kinbi cpu | kinbi budget | budget recipe | "
             "steps | core-h per model | thesis steps / budget steps |",
             "|---|---|---:|---:|---:|---:|---|---:|---:|---:|"]
    seed_groups = plan.seed_groups()
    for cell in dict.fromkeys(c for c in plan.cells if c.seed == 0):
        same_k = None if study == "sanity" else cell.demos  # C.1: cpu trained K = 100
        cpu_row = _row(cpu, cell.task, cell.policy, same_k)
        in_cpu = same_k is None or (cell.task, cell.policy, same_k) in cpu_cells
        steps = _steps(budget, cell.task, cell.name, cell.demos)
        mean = sum(steps) / len(steps) if steps else None
        seconds = cell_core_seconds(cell, plan.train, int(mean)) if mean else None
        ref = thesis_model_steps(cell.task, cell.demos if study != "sanity" else None)
        recipe = cell.name.partition("[")[2].rstrip("]") or "base"
        budget_row = _row(budget, cell.task, cell.policy, cell.demos)
        planned = len(seed_groups[(cell.task, cell.name, cell.demos)])
        partial = (f", {len(budget_row['seeds'])} of {planned} seeds so far"
                   if budget_row and len(budget_row["seeds"]) < planned else "")
        lines.append(
            f"| `{cell.task}` | {short_label(cell.policy)} | {cell.demos} | "
            f"{fmt_thesis(_thesis_rate(study, cell.task, cell.policy, cell.demos))} | "
            f"{fmt_kinbi(cpu_row) if cpu_row or in_cpu else NOT_IN_PRESET} | "
            f"{fmt_kinbi(budget_row)}{partial} | {recipe} | "
            + (f"{mean:,.0f}" if mean else NOT_RUN) + " | "
            + (f"{seconds / 3600:.2f}" if seconds else "—") + " | "
            + (f"{ref / mean:,.0f}x" if mean else "—") + " |")
    return "\n".join(lines)
