"""Markdown tables of a study: the thesis's figures (tables C.1-C.3) next to kinbi's.

    kinbi experiment report docs/results [--doc docs/results.md] [--partial]
    python -m kinbi.experiments.report runs/experiments/cpu/invariance.json [more.json ...]
    python -m kinbi.experiments.report --study sanity      # the thesis's column only

Rates print as ``mean [min-max]`` (the thesis's format; a single seed prints its rate) with
kinbi's successes / rollouts and their Wilson 95 % interval; a cell kinbi has not measured
reads "not run yet". docs/results.md holds these tables between
``<!-- kinbi-table: NAME -->`` and ``<!-- /kinbi-table -->`` markers, generated from the
study JSONs of a directory (:func:`tables_from`, merging the JSONs of one study run in
parts, e.g. ``sanity-cpu-lift.json``), never by hand: :func:`update_document` rewrites them
and a test checks the committed ones.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import kinbi.experiments.thesis_results as thesis
from kinbi.experiments.budget_report import budget_table
from kinbi.experiments.table_format import (
    NOT_IN_PRESET,
    NOT_RUN,
    fmt_kinbi,
    fmt_thesis,
    short_label,
)
from kinbi.learn.policies.registry import data_form


def _index(payload: dict | None) -> dict[tuple, dict]:
    rows = payload["results"] if payload else []
    return {(r["task"], r["policy"], r["demos"], r["setup"]): r for r in rows}


def _find(index: dict, task: str, policy: str, setup: str, demos: int | None = None):
    """kinbi's row of a cell (any K where ``demos`` is None: the largest)."""
    hits = [r for (t, p, k, s), r in index.items()
            if t == task and p == policy and s == setup and (demos is None or k == demos)]
    return max(hits, key=lambda r: r["demos"]) if hits else None


def sanity_table(payload: dict | None = None) -> str:
    index = _index(payload)
    head = "| task | " + " | ".join(f"{short_label(p)} thesis | {short_label(p)} kinbi"
                                    for p in thesis.POLICIES) + " |"
    lines = [head, "|---|" + "---:|" * (2 * len(thesis.POLICIES))]
    for task in thesis.SANITY_TASKS:
        cells = []
        for p in thesis.POLICIES:
            cells += [fmt_thesis(thesis.SANITY[task][p]),
                      fmt_kinbi(_find(index, task, p, "train_task"))]
        lines.append(f"| `{task}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def sample_efficiency_table(payload: dict | None = None) -> str:
    """Table C.2: every K the thesis reports (and any kinbi measured); kinbi's cells that
    the payload's preset (default ``cpu``) does not plan read :data:`NOT_IN_PRESET`."""
    from kinbi.experiments.studies import get_study

    index = _index(payload)
    preset = (payload or {}).get("preset", "cpu")
    planned = {c.demos for c in get_study("sample_efficiency").plan(preset, ()).cells}
    ks = sorted(set(thesis.SAMPLE_EFFICIENCY_DEMOS) | {k for (_, _, k, _) in index})
    lines = ["| task | policy | | " + " | ".join(f"K = {k}" for k in ks) + " |",
             "|---|---|---|" + "---:|" * len(ks)]
    for task in thesis.SAMPLE_EFFICIENCY_TASKS:
        for p in thesis.POLICIES:
            ref = thesis.SAMPLE_EFFICIENCY[task][p]
            lines.append(f"| `{task}` | {short_label(p)} | thesis | "
                         + " | ".join(fmt_thesis(ref.get(k)) for k in ks) + " |")
            row = {k: _find(index, task, p, "train_task", k) for k in ks}
            lines.append("| | | kinbi | " + " | ".join(
                NOT_IN_PRESET if row[k] is None and k not in planned else fmt_kinbi(row[k])
                for k in ks) + " |")
    return "\n".join(lines)


def invariance_table(payload: dict | None = None) -> str:
    from kinbi.experiments.invariance import EXTRA_TRANSFORMS
    from kinbi.experiments.plan import EvalSetup

    index = _index(payload)
    setups = ["lift", "lift_rotated"]
    measured = list(dict.fromkeys(s for (_, _, _, s) in index))
    setups += [s for s in measured or [EvalSetup.from_text(t).label for t in EXTRA_TRANSFORMS]
               if s not in setups]
    head = ["| policy"]
    for s in setups:
        head += [f"{s} thesis", f"{s} kinbi"] if s in thesis.INVARIANCE else [f"{s} kinbi"]
    lines = [" | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for p in thesis.POLICIES:
        cells = []
        for s in setups:
            if s in thesis.INVARIANCE:
                cells.append(fmt_thesis(thesis.INVARIANCE[s][p]))
            cells.append(fmt_kinbi(_find(index, "lift", p, s)))
        lines.append(f"| {short_label(p)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _is_pose(policy: str) -> bool:
    """A result row's policy (``actionflow[noise=thesis]``) is of a registered pose kind."""
    from kinbi.errors import UnknownNameError

    try:
        return data_form(policy.split("[")[0]).name == "pose"
    except UnknownNameError:  # a kind not registered here (a plugin's): not in the table
        return False


def variants_table(payload: dict | None = None) -> str:
    """The invariance study's ActionFlow and noIPA models, variants included (policy names
    such as ``actionflow[noise=thesis]``), on every evaluation setup: one row per model."""
    rows = payload["results"] if payload else []
    names = list(dict.fromkeys(r["policy"] for r in rows if _is_pose(r["policy"])))
    setups = list(dict.fromkeys(r["setup"] for r in rows))
    index = _index(payload)
    lines = ["| model | " + " | ".join(setups) + " |", "|---|" + "---:|" * len(setups)]
    for name in names:
        cells = []
        for s in setups:
            row = _find(index, "lift", name, s)
            cells.append(NOT_RUN if row is None else
                         f"{row['successes']}/{row['rollouts']} [{row['wilson95'][0]:.2f}-"
                         f"{row['wilson95'][1]:.2f}]")
        lines.append(f"| `{name}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def transfer_table(payload: dict | None = None) -> str:
    """Across arms and controllers: per policy, the Panda's rate and each other setup's
    with its share of the Panda's (ActionFlow's goal: at least 80 % on every arm)."""
    from kinbi.experiments.transfer import PANDA, SETUPS

    index = _index(payload)
    setups = [s.label for s in SETUPS]
    lines = [f"| policy | Panda ({PANDA.label}, osc) | " + " | ".join(setups) + " |",
             "|---|" + "---:|" * (len(setups) + 1)]
    for p in thesis.POLICIES:
        base = _find(index, "lift", p, PANDA.label)
        cells = [fmt_kinbi(base)]
        for s in setups:
            row = _find(index, "lift", p, s)
            text = fmt_kinbi(row)
            if row is not None and base is not None and base["mean"] > 0:
                text += f", {row['mean'] / base['mean']:.0%} of Panda"
            cells.append(text)
        lines.append(f"| {short_label(p)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def transfer_ik_table(payload: dict | None = None) -> str:
    """The reverse direction: trained on ``ik`` data, rolled out with ``ik`` and ``osc``."""
    from kinbi.experiments.transfer import IK, OSC

    index = _index(payload)
    lines = [f"| policy | Panda ({IK.label}, its training tracker) | {OSC.label} |",
             "|---|---:|---:|"]
    for p in thesis.POLICIES:
        base, row = _find(index, "lift", p, IK.label), _find(index, "lift", p, OSC.label)
        text = fmt_kinbi(row)
        if row is not None and base is not None and base["mean"] > 0:
            text += f", {row['mean'] / base['mean']:.0%} of ik"
        lines.append(f"| {short_label(p)} | {fmt_kinbi(base)} | {text} |")
    return "\n".join(lines)


def loss_drop(curve: list[list[float]]) -> float | None:
    """Relative fall of the training loss over the last fifth of the steps (0.1: the loss
    fell 10 % there, so the model was still learning when its budget ended)."""
    if len(curve) < 5:
        return None
    last = curve[-1][0]
    before = [loss for step, loss in curve if step <= 0.8 * last]
    return None if not before else 1.0 - curve[-1][1] / before[-1]


def below_thesis_table(payload: dict | None = None) -> str:
    """Every cell whose Wilson interval lies below the thesis's smallest single-model rate,
    with the evidence the JSONs hold: the episodes' failure reasons (most frequent first),
    the final training loss and how much it still fell in the last fifth of the run."""
    from kinbi.learn.evaluate import wilson_interval

    if not payload:
        return "(no cells measured yet)"
    models = {(m["task"], m["policy"], m["demos"]): m for m in payload.get("models", [])}
    failures: dict[tuple, Counter] = {}
    for e in payload.get("episodes", []):
        counts = failures.setdefault((e["task"], e["policy"], e["demos"]), Counter())
        counts.update(f for f in (e.get("failures") or []) if f)
    lines = ["| task | policy | K | kinbi | thesis | steps | final loss | loss fall, last "
             "fifth | failures (episodes) |", "|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in sorted(payload["results"], key=lambda r: (
            thesis.SANITY_TASKS.index(r["task"]) if r["task"] in thesis.SANITY_TASKS else 99,
            r["demos"], r["policy"])):
        ref = r.get("thesis")
        # the interval from the counts: a JSON written before wilson_interval's exact ends
        # holds 0.9999999999999999 for n of n
        if not ref or wilson_interval(r["successes"], r["rollouts"])[1] >= ref["min"]:
            continue
        m = models.get((r["task"], r["policy"], r["demos"]), {})
        drop = loss_drop(m.get("loss_curve") or [])
        reasons = failures.get((r["task"], r["policy"], r["demos"]), Counter())
        top = "; ".join(f"{why} ({n})" for why, n in _grouped(reasons).most_common(2))
        lines.append(
            f"| `{r['task']}` | {short_label(r['policy'])} | {r['demos']} | "
            f"{r['successes']}/{r['rollouts']} | {fmt_thesis(thesis.Rate(**ref))} | "
            f"{m.get('steps', '?')} | "
            + (f"{m['final_loss']:.3f}" if "final_loss" in m else "?")
            + f" | {'?' if drop is None else f'{drop:.0%}'} | {top or '?'} |")
    return "\n".join(lines) if len(lines) > 2 else "(none of the measured cells)"


def _grouped(reasons: Counter[str]) -> Counter[str]:
    """Failure reasons with their numbers bucketed (``cup raised 2.7 cm of 10`` and ``cup
    raised 5.5 cm of 10`` count as ``cup raised < 10 cm`` unless nothing moved)."""
    import re

    out: Counter[str] = Counter()
    for why, n in reasons.items():
        value = re.search(r"(-?\d+(?:\.\d+)?) cm of (\d+)", why)
        distance = re.search(r"(\d+(?:\.\d+)?) mm", why)
        if value and abs(float(value.group(1))) < 0.5:
            why = why[:value.start()] + "0 cm (not lifted)"
        elif value:
            why = why[:value.start()] + f"< {value.group(2)} cm"
        elif distance:
            why = why[:distance.start()] + _mm_bucket(float(distance.group(1))) \
                + why[distance.end():]
        out[why] += n
    return out


MM_BUCKETS = (10, 50, 100, 200, 500)
"""Bounds [mm] of the distance buckets of failure reasons (``pins 238.7 mm off their
holes`` counts as ``pins 200-500 mm off their holes``)."""


def _mm_bucket(mm: float) -> str:
    lower = 0
    for upper in MM_BUCKETS:
        if mm < upper:
            return f"< {upper} mm" if lower == 0 else f"{lower}-{upper} mm"
        lower = upper
    return f">= {MM_BUCKETS[-1]} mm"


def compute_table(payload: dict | None = None) -> str:
    """Per cell of a study (task, policy, K) kinbi's optimiser steps (mean over its seeds),
    the thesis's for the same cell (:mod:`kinbi.experiments.compute`: epochs x windows /
    128) and their ratio; kinbi's core-minutes per model where the JSON records them."""
    from kinbi.experiments.compute import thesis_model_steps

    payload = payload or {}
    models = payload.get("models", [])
    cells: dict[tuple, list[dict]] = {}
    for m in models:
        cells.setdefault((m["task"], m["policy"], m["demos"]), []).append(m)
    lines = ["| task | policy | K | kinbi steps | thesis steps | thesis / kinbi | "
             "kinbi core-min per model |", "|---|---|---:|---:|---:|---:|---:|"]
    order = {t: i for i, t in enumerate(thesis.SANITY_TASKS)}
    kinds = {p: i for i, p in enumerate(thesis.POLICIES)}
    for (task, policy, k), ms in sorted(cells.items(), key=lambda kv: (
            order.get(kv[0][0], 99), kv[0][2], kinds.get(kv[0][1].split("[")[0], 9),
            kv[0][1])):
        steps = sum(m["steps"] for m in ms) / len(ms)
        ref = thesis_model_steps(task, k if payload.get("study") != "sanity" else None)
        minutes = [m["train_seconds"] / 60 for m in ms if m.get("train_seconds")]
        lines.append(f"| `{task}` | {policy} | {k} | {steps:,.0f} | {ref:,} | "
                     f"{ref / max(1.0, steps):,.0f}x | "
                     + (f"{sum(minutes) / len(minutes):.0f}" if minutes else "—") + " |")
    return "\n".join(lines)


def recipe_table(payload: dict | None = None) -> str:
    """The recipe comparison: per task and policy each recipe's steps, its validation rate
    (seeds 200 000, ...: what a choice is made on) and its evaluation rate (100 000, ...:
    what is reported), and the evaluation rate's difference to ``base``; the recipe the
    study chooses per policy (:func:`~kinbi.experiments.recipe.chosen_recipes`) in bold."""
    from kinbi.experiments.recipe import chosen_recipes

    index = _index(payload)
    chosen = set(chosen_recipes(payload or {}).values())
    steps = {(m["task"], m["policy"]): m["steps"] for m in (payload or {}).get("models", [])}
    lines = ["| task | policy | recipe | steps | validation | evaluation | vs base |",
             "|---|---|---|---:|---:|---:|---:|"]
    for (task, policy), n in steps.items():
        kind, _, rest = policy.partition("[")
        base = _find(index, task, kind, "train_task")
        row = _find(index, task, policy, "train_task")
        val = _find(index, task, policy, "validation")
        delta = "—" if row is None or base is None or policy == kind else \
            f"{row['mean'] - base['mean']:+.2f}"
        name = rest.rstrip("]") or "base"
        name = f"**{name}** (chosen)" if policy in chosen else name
        lines.append(f"| `{task}` | {short_label(kind)} | {name} | "
                     f"{n:,} | {fmt_kinbi(val)} | {fmt_kinbi(row)} | {delta} |")
    return "\n".join(lines)


TABLES = {"sanity": sanity_table, "sample_efficiency": sample_efficiency_table,
          "invariance": invariance_table, "transfer": transfer_table,
          "transfer_ik": transfer_ik_table, "recipe": recipe_table}

DOCUMENT_TABLES = {"sanity": ("sanity", sanity_table),
                   "sample_efficiency": ("sample_efficiency", sample_efficiency_table),
                   "invariance": ("invariance", invariance_table),
                   "invariance_variants": ("invariance", variants_table),
                   "transfer": ("transfer", transfer_table),
                   "transfer_ik": ("transfer_ik", transfer_ik_table),
                   "sanity_below": ("sanity", below_thesis_table),
                   "sample_efficiency_below": ("sample_efficiency", below_thesis_table),
                   "sanity_compute": ("sanity", compute_table),
                   "sample_efficiency_compute": ("sample_efficiency", compute_table),
                   "recipe": ("recipe", recipe_table)}
"""The tables of docs/results.md: marker name -> (study, table function)."""

BEGIN, END = "<!-- kinbi-table: {} -->", "<!-- /kinbi-table -->"


def merged_results(directory: Path, study: str, preset: str = "cpu") -> dict | None:
    """One payload holding the result rows of every ``<study>.json`` and
    ``<study>-<preset>*.json`` of ``directory`` whose preset is ``preset`` (a study run in
    parts); where two files hold the same cell, the later file in name order wins."""
    paths = sorted(set(directory.glob(f"{study}.json")) | set(directory.glob(f"{study}-*.json")))
    rows: dict[tuple, dict] = {}
    models: dict[tuple, dict] = {}
    episodes: dict[tuple, dict] = {}
    for path in paths:
        payload = json.loads(path.read_text())
        if payload.get("study") != study or payload.get("preset") != preset:
            continue
        for r in payload["results"]:
            rows[(r["task"], r["policy"], r["demos"], r["setup"])] = r
        for m in payload.get("models", []):
            models[(m["task"], m["policy"], m["demos"], m["seed"])] = m
        for e in payload.get("episodes", []):
            episodes[(e["task"], e["policy"], e["demos"], e["seed"], e["setup"])] = e
    return {"study": study, "preset": preset, "results": list(rows.values()),
            "models": list(models.values()), "episodes": list(episodes.values())} \
        if rows else None


def write_figures(directory: Path, out: Path, preset: str = "cpu") -> list[Path]:
    """Every study's figure (thesis style) from the merged JSONs of ``directory`` into
    ``out/<study>.png``, and ``out/<study>-loss.png`` (training loss over optimiser steps)
    where its models carry loss curves; returns the paths written."""
    from kinbi.experiments.figures import loss_figure
    from kinbi.experiments.studies import STUDIES
    from kinbi.outputs import check_writable_dir

    check_writable_dir(out)  # before any figure is drawn
    written = []
    for name, study in STUDIES.items():
        merged = merged_results(directory, name, preset)
        if merged is None:
            continue
        title = (f"kinbi {name} ({preset} preset)"
                 + (f" vs thesis section {study.section}" if study.section else ""))
        written.append(study.figure(merged["results"], out / f"{name}.png", title))
        curves = [m for m in merged["models"] if m.get("loss_curve")]
        if curves:
            written.append(loss_figure(curves, out / f"{name}-loss.png",
                                       f"kinbi {name} ({preset} preset): training loss"))
    return written


def missing_cells(table: str) -> int:
    """Cells of a rendered table that kinbi has not measured."""
    return table.count(NOT_RUN)


def tables_from(directory: Path, preset: str = "cpu") -> dict[str, str]:
    """Every table of docs/results.md from the study JSONs in ``directory``, and the
    chapter-9 claims checked on them (:mod:`kinbi.experiments.claims`)."""
    from kinbi.experiments.claims import claims_table

    tables = {name: fn(merged_results(directory, study, preset))
              for name, (study, fn) in DOCUMENT_TABLES.items()}
    tables["claims"] = claims_table(merged_results(directory, "sanity", preset),
                                    merged_results(directory, "sample_efficiency", preset))
    for study in ("sanity", "sample_efficiency"):  # the budget preset beside cpu's
        budget = merged_results(directory, study, "budget")
        tables[f"{study}_budget"] = budget_table(
            study, merged_results(directory, study, "cpu"), budget)
        tables[f"{study}_budget_below"] = below_thesis_table(budget)
    return tables


def update_document(text: str, tables: dict[str, str]) -> str:
    """``text`` with the block after each ``<!-- kinbi-table: NAME -->`` marker (up to its
    ``<!-- /kinbi-table -->``) replaced by ``tables[NAME]``; a marker without its end, or
    a marker naming no table, raises ConfigError."""
    from kinbi.errors import ConfigError

    if "<!-- kinbi-table: " not in text:  # rewriting it would change nothing, silently
        raise ConfigError("results document: it has no <!-- kinbi-table: NAME --> marker; "
                          "add one where a table goes")
    out, rest = [], text
    while (start := rest.find("<!-- kinbi-table: ")) >= 0:
        head = rest.index("-->", start) + 3
        name = rest[start + len("<!-- kinbi-table: "):head - 3].strip()
        end = rest.find(END, head)
        if end < 0 or name not in tables:
            raise ConfigError(f"results document: marker {name!r} "
                              + ("has no end" if end < 0 else "names no table"))
        out += [rest[:head], "\n", tables[name], "\n"]
        rest = rest[end:]
    return "".join(out) + rest


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="thesis vs kinbi tables (markdown)")
    parser.add_argument("results", nargs="*", type=Path, help="<study>.json files")
    parser.add_argument("--study", choices=sorted(TABLES), help="thesis column only")
    args = parser.parse_args(argv)
    if args.study:
        print(TABLES[args.study]())
    for path in args.results:
        payload = json.loads(path.read_text())
        print(f"{path}: {payload['study']}, preset {payload['preset']}, "
              f"{payload['compute']['total_seconds'] / 3600:.2f} h of compute\n")
        print(TABLES[payload["study"]](payload) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
