"""Markdown tables of a study: the thesis's figures (tables C.1-C.3) next to kinbi's.

    python -m kinbi.experiments.report runs/experiments/cpu/invariance.json [more.json ...]
    python -m kinbi.experiments.report --study sanity      # the thesis's column only

Rates print as ``mean [min-max]`` (the thesis's format; a single seed prints its rate) with
kinbi's rollouts; a cell kinbi has not measured reads "not run yet". docs/results.md holds
these tables.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from kinbi.experiments import thesis_results as thesis

NOT_RUN = "not run yet"
NAMES = {"dp": "DP", "fm": "FM", "noipa": "noIPA", "actionflow": "AF"}


def fmt_thesis(rate: thesis.Rate | None) -> str:
    return "—" if rate is None else f"{rate.mean:.2f} [{rate.min:.2f}-{rate.max:.2f}]"


def fmt_kinbi(row: dict | None) -> str:
    if row is None:
        return NOT_RUN
    if len(row["seeds"]) == 1:
        return f"{row['mean']:.2f} ({row['successes']}/{row['rollouts']})"
    return (f"{row['mean']:.2f} [{row['min']:.2f}-{row['max']:.2f}] "
            f"({row['successes']}/{row['rollouts']})")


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
    head = "| task | " + " | ".join(f"{NAMES[p]} thesis | {NAMES[p]} kinbi"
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
    index = _index(payload)
    ks = sorted(set(thesis.SAMPLE_EFFICIENCY_DEMOS) | {k for (_, _, k, _) in index})
    lines = ["| task | policy | | " + " | ".join(f"K = {k}" for k in ks) + " |",
             "|---|---|---|" + "---:|" * len(ks)]
    for task in thesis.SAMPLE_EFFICIENCY_TASKS:
        for p in thesis.POLICIES:
            ref = thesis.SAMPLE_EFFICIENCY[task][p]
            lines.append(f"| `{task}` | {NAMES[p]} | thesis | "
                         + " | ".join(fmt_thesis(ref.get(k)) for k in ks) + " |")
            lines.append("| | | kinbi | " + " | ".join(
                fmt_kinbi(_find(index, task, p, "train_task", k)) for k in ks) + " |")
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
        lines.append(f"| {NAMES[p]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


TABLES = {"sanity": sanity_table, "sample_efficiency": sample_efficiency_table,
          "invariance": invariance_table}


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
