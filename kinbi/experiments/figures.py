"""Figures in the style of the thesis's figures 9.1-9.3, kinbi's rates beside the thesis's.

kinbi's bars are solid, the thesis's hatched and lighter in the same colour; black whiskers
span the smallest to the largest single-seed rate (the thesis's range marks). Rendered with
matplotlib's Agg canvas (no display, no pyplot state).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.artist import Artist
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Patch

import kinbi.experiments.thesis_results as thesis
from kinbi.learn.policies.config import kind_of
from kinbi.learn.policies.registry import POLICIES, policy_kind
from kinbi.outputs import atomic_path

ORDER = thesis.POLICIES
THESIS_STYLE: dict[str, Any] = {"alpha": 0.45, "hatch": "///", "edgecolor": "black",
                                "linewidth": 0.5}


def colour(name: str, default: str = "grey") -> str:
    """A policy's colour: its kind's registry entry's (``dp[lr=0.001]`` is drawn as
    ``dp``), ``default`` for another name."""
    kind = kind_of(name)
    return policy_kind(kind).colour if kind in POLICIES else default


def label(name: str) -> str:
    """A policy's name in figures: its kind's registry label, then its recipe if any
    (``DP [lr=0.001]``); another name as it is."""
    kind, bracket, recipe = name.partition("[")
    if kind not in POLICIES:
        return name
    return policy_kind(kind).label + (f" [{recipe}" if bracket else "")


def _policies(rows: list[dict], recipes: bool = False) -> list[str]:
    """The thesis's policies present in ``rows``, in its order; with ``recipes`` also
    their recipes' names (the budget preset's ``dp[lr=0.001]``), after their kind's."""
    present = {r["policy"] for r in rows}
    if not recipes:
        return [p for p in ORDER if p in present]
    return sorted((p for p in present if kind_of(p) in ORDER),
                  key=lambda p: (ORDER.index(kind_of(p)), p != kind_of(p), p))


def _whisker(row_or_rate) -> tuple[float, list[list[float]]]:
    mean, lo, hi = row_or_rate["mean"], row_or_rate["min"], row_or_rate["max"]
    return mean, [[mean - lo], [hi - mean]]


def _legend(ax, policies: list[str], with_thesis: bool) -> None:
    handles = [Patch(color=colour(p), label=label(p)) for p in policies]
    handles.append(Patch(facecolor="grey", label="kinbi"))
    if with_thesis:
        handles.append(Patch(facecolor="grey", label="thesis", **THESIS_STYLE))
    ax.legend(handles=handles, fontsize=8, ncol=len(handles), loc="upper center",
              bbox_to_anchor=(0.5, -0.12), frameon=False)


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=150, bbox_inches="tight", format=path.suffix.lstrip(".") or "png")
    return path


def _grouped_bars(ax, groups: list[str], rows: list[dict], policies: list[str],
                  thesis_of) -> bool:
    """Per group a block of bars: per policy kinbi's bar and the thesis's beside it."""
    width = 0.8 / (2 * len(policies))
    drew_thesis = False
    index = {(r["group"], r["policy"]): r for r in rows}
    for g, group in enumerate(groups):
        for j, policy in enumerate(policies):
            x = g - 0.4 + (2 * j + 0.5) * width
            row = index.get((group, policy))
            if row is not None:
                mean, err = _whisker(row)
                ax.bar(x, mean, width, color=colour(policy), yerr=err, capsize=2,
                       error_kw={"elinewidth": 0.8})
                ax.text(x, row["max"] + 0.015, f"{mean:.2f}", ha="center", va="bottom",
                        fontsize=5, rotation=90)  # a zero bar is visible by its label
            ref = thesis_of(group, policy)
            if ref is not None:
                mean, err = _whisker(ref._asdict())
                ax.bar(x + width, mean, width, color=colour(policy), yerr=err, capsize=2,
                       error_kw={"elinewidth": 0.8}, **THESIS_STYLE)
                drew_thesis = True
    ax.set_xticks(np.arange(len(groups)), groups, fontsize=8)
    ax.set_ylim(0, 1.12)
    ax.set_ylabel("success rate")
    ax.grid(axis="y", alpha=0.3)
    return drew_thesis


def sanity_figure(rows: list[dict], path: Path, title: str) -> Path:
    """Figure 9.1: success per task (groups) and policy (bars)."""
    tasks = [t for t in thesis.SANITY_TASKS if any(r["task"] == t for r in rows)]
    tasks += sorted({r["task"] for r in rows} - set(tasks))
    policies = _policies(rows, recipes=True)  # a recipe beside its kind's thesis rate
    fig = Figure(figsize=(max(5.0, 1.6 * len(tasks)), 3.6))
    ax = fig.add_subplot()
    grouped = [r | {"group": r["task"]} for r in rows]
    drew = _grouped_bars(ax, tasks, grouped, policies,
                         lambda t, p: thesis.thesis_rate("sanity", t, kind_of(p)))
    ax.set_title(title, fontsize=9)
    _legend(ax, policies, drew)
    return _save(fig, path)


def invariance_figure(rows: list[dict], path: Path, title: str) -> Path:
    """Figure 9.3: success per evaluation setup (groups) and policy (bars)."""
    setups = list(dict.fromkeys(r["setup"] for r in rows))
    policies = _policies(rows)
    fig = Figure(figsize=(max(5.0, 1.8 * len(setups)), 3.6))
    ax = fig.add_subplot()
    grouped = [r | {"group": r["setup"]} for r in rows]
    drew = _grouped_bars(ax, setups, grouped, policies,
                         lambda s, p: thesis.thesis_rate("invariance", "lift", p, setup=s))
    ax.set_title(title, fontsize=9)
    _legend(ax, policies, drew)
    return _save(fig, path)


def transfer_figure(rows: list[dict], path: Path, title: str) -> Path:
    """Across arms and controllers: success per setup (groups: the Panda, each other arm,
    the ik tracker) and policy (bars); the thesis measured none of it."""
    setups = list(dict.fromkeys(r["setup"] for r in rows))
    policies = _policies(rows)
    fig = Figure(figsize=(max(5.0, 1.8 * len(setups)), 3.6))
    ax = fig.add_subplot()
    grouped = [r | {"group": r["setup"]} for r in rows]
    drew = _grouped_bars(ax, setups, grouped, policies, lambda s, p: None)
    ax.set_title(title, fontsize=9)
    _legend(ax, policies, drew)
    return _save(fig, path)


def loss_figure(models: list[dict], path: Path, title: str) -> Path:
    """Training loss (epoch means, log axis) over optimiser steps: one panel per task, one
    line per policy (solid: the largest K; lighter: smaller K)."""
    order = list(thesis.SANITY_TASKS)
    tasks = sorted(dict.fromkeys(m["task"] for m in models),
                   key=lambda t: (order.index(t) if t in order else len(order), t))
    fig = Figure(figsize=(3.2 * len(tasks), 3.0))
    axes = fig.subplots(1, len(tasks), squeeze=False)[0]
    for ax, task in zip(axes, tasks, strict=True):
        mine = [m for m in models if m["task"] == task]
        top = max(m["demos"] for m in mine)
        for m in sorted(mine, key=lambda m: (m["policy"], m["demos"])):
            steps, loss = zip(*m["loss_curve"], strict=True)
            base = m["policy"].split("[")[0]
            ax.plot(steps, loss, color=colour(base, "gray"),
                    alpha=1.0 if m["demos"] == top else 0.45, linewidth=1.0,
                    label=m["policy"] + ("" if m["demos"] == top else f" K={m['demos']}"))
        ax.set_yscale("log")
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("optimiser step")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("training loss")
    axes[-1].legend(fontsize=6)
    fig.suptitle(title, fontsize=9)
    return _save(fig, path)


def sample_efficiency_figure(rows: list[dict], path: Path, title: str) -> Path:
    """Figure 9.2: success over K (log axis), one panel per task, one line per policy;
    the thesis's curves dashed and lighter."""
    tasks = [t for t in thesis.SAMPLE_EFFICIENCY_TASKS if any(r["task"] == t for r in rows)]
    tasks += sorted({r["task"] for r in rows} - set(tasks))
    policies = _policies(rows, recipes=True)
    fig = Figure(figsize=(4.0 * len(tasks), 3.4))
    axes = fig.subplots(1, len(tasks), squeeze=False)[0]
    drew_thesis = False
    for ax, task in zip(axes, tasks, strict=True):
        for policy in policies:
            ref = thesis.SAMPLE_EFFICIENCY.get(task, {}).get(kind_of(policy))
            if ref:
                ks = sorted(ref)
                ax.plot(ks, [ref[k].mean for k in ks], "--", color=colour(policy), alpha=0.5,
                        marker="s", markersize=3)
                drew_thesis = True
            mine = sorted((r for r in rows if r["task"] == task and r["policy"] == policy),
                          key=lambda r: r["demos"])
            if mine:
                ks = [r["demos"] for r in mine]
                means = [r["mean"] for r in mine]
                err = [[r["mean"] - r["min"] for r in mine], [r["max"] - r["mean"] for r in mine]]
                ax.errorbar(ks, means, yerr=err, color=colour(policy), marker="o",
                            markersize=4, capsize=2, linewidth=1.5)
        ax.set_xscale("log")
        ax.set_xticks(thesis.SAMPLE_EFFICIENCY_DEMOS,
                      [str(k) for k in thesis.SAMPLE_EFFICIENCY_DEMOS], fontsize=8)
        ax.minorticks_off()
        ax.set_ylim(-0.02, 1.05)
        ax.set_xlabel("demonstrations K")
        ax.set_title(task, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success rate")
    fig.suptitle(title, fontsize=9)
    handles: list[Artist] = [Patch(color=colour(p), label=label(p)) for p in policies]
    from matplotlib.lines import Line2D

    handles.append(Line2D([], [], color="grey", marker="o", label="kinbi"))
    if drew_thesis:
        handles.append(Line2D([], [], color="grey", linestyle="--", alpha=0.5, label="thesis"))
    fig.legend(handles=handles, fontsize=8, ncol=len(handles), loc="lower center",
               bbox_to_anchor=(0.5, -0.08), frameon=False)
    return _save(fig, path)


def recipe_figure(rows: list[dict], path: Path, title: str) -> Path:
    """The recipe comparison: per (task, policy) a panel of each recipe's success rate on
    the evaluation seeds (solid) and on the validation seeds (hollow), with the evaluation's
    Wilson 95 % interval."""
    panels = sorted({(r["task"], r["policy"].split("[")[0]) for r in rows})
    fig = Figure(figsize=(4.5 * max(1, len(panels)), 3.6))
    for i, (task, policy) in enumerate(panels):
        ax = fig.add_subplot(1, max(1, len(panels)), i + 1)
        mine = [r for r in rows if r["task"] == task and r["policy"].split("[")[0] == policy]
        names = list(dict.fromkeys(r["policy"] for r in mine))
        x = np.arange(len(names))
        styles: list[tuple[str, dict[str, Any]]] = [
            ("train_task", {"color": colour(policy)}),
            ("validation", {"facecolor": "none", "edgecolor": "black"})]
        for setup, style in styles:
            by = {r["policy"]: r for r in mine if r["setup"] == setup}
            heights = [by[n]["mean"] if n in by else 0.0 for n in names]
            offset = -0.2 if setup == "train_task" else 0.2
            ax.bar(x + offset, heights, 0.38, **style,
                   label="evaluation seeds" if setup == "train_task" else "validation seeds")
            if setup == "train_task":
                # clipped at 0: at 30/30 the interval's upper end is 1 to rounding, below it
                lo = [max(0.0, by[n]["mean"] - by[n]["wilson95"][0]) if n in by else 0
                      for n in names]
                hi = [max(0.0, by[n]["wilson95"][1] - by[n]["mean"]) if n in by else 0
                      for n in names]
                ax.errorbar(x + offset, heights, yerr=[lo, hi], fmt="none", ecolor="black",
                            capsize=2, linewidth=0.8)
        short = [n.split("[", 1)[1].rstrip("]") if "[" in n else "base" for n in names]
        ax.set_xticks(x, short, rotation=60, ha="right", fontsize=7)
        ax.set_ylim(0, 1.05)
        ax.set_title(f"{task}: {label(policy)}", fontsize=9)
        if i == 0:
            ax.set_ylabel("success rate")
            ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(title, fontsize=9)
    return _save(fig, path)
