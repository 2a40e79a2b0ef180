"""Two runs of one study, step by step: which step first made other outputs.

A study JSON records, per step, its cache key and a SHA-256 of what the step made (the
dataset's arrays, the evaluated weights, the rollouts; :mod:`kinbi.experiments.provenance`)
and the machine it ran on. Two runs of the same plan (e.g. on two machines, or before and
after a library upgrade) are compared in the pipeline's order, datasets, then models, then
evaluations: the first step whose key matches but whose outputs differ is where the runs
diverged (everything downstream of it differs as a consequence).
"""

from __future__ import annotations

from dataclasses import dataclass

SAME, DIFFERS, UNHASHED, ONLY_ONE = "same", "differs", "no hash", "in one run only"


@dataclass(frozen=True)
class StepComparison:
    """One step of both runs: ``kind`` (collect, train, eval), its name, and the verdict."""

    kind: str
    name: str
    verdict: str
    machines: tuple[str, str] = ("", "")


def _steps(payload: dict) -> dict[tuple[str, str], tuple[str, str | None]]:
    """(kind, cache key) -> (name, outputs hash), in the pipeline's order; a step is known by
    its key, so a cell renamed between runs (a variant's name) is still the same step."""
    out: dict[tuple[str, str], tuple[str, str | None]] = {}
    for task, d in payload.get("datasets", {}).items():
        out[("collect", d.get("key") or task)] = (task, d.get("arrays_sha256"))
    for m in payload.get("models", []):
        name = f"{m['policy']} {m['task']} K={m['demos']} seed {m['seed']}"
        out[("train", m.get("key") or name)] = (name, m.get("weights_sha256"))
    for e in payload.get("episodes", []):
        name = f"{e['policy']} {e['task']} K={e['demos']} seed {e['seed']} on {e['setup']}"
        out[("eval", e.get("key") or name)] = (name, e.get("outputs_sha256"))
    return out


def compare_runs(a: dict, b: dict) -> list[StepComparison]:
    """Every step of either run, in the pipeline's order, with its verdict (steps of one
    run only: ``in one run only``, e.g. a key that changed)."""
    sa, sb = _steps(a), _steps(b)
    machines = tuple(p.get("compute", {}).get("machine", {}).get("cpu", "?") for p in (a, b))
    order = {"collect": 0, "train": 1, "eval": 2}
    rows = []
    for step in sorted(dict.fromkeys([*sa, *sb]), key=lambda s: order[s[0]]):
        name = (sa.get(step) or sb[step])[0]
        if step not in sa or step not in sb:
            verdict = ONLY_ONE
        elif sa[step][1] is None or sb[step][1] is None:
            verdict = UNHASHED
        else:
            verdict = SAME if sa[step][1] == sb[step][1] else DIFFERS
        rows.append(StepComparison(step[0], name, verdict, machines))
    return rows


def first_difference(rows: list[StepComparison]) -> StepComparison | None:
    """The first step (pipeline order) whose key matches and whose outputs differ."""
    return next((r for r in rows if r.verdict == DIFFERS), None)


def main(argv: list[str] | None = None) -> int:
    """``python -m kinbi.experiments.compare A.json B.json``: every step's verdict; exit 1
    where some step's outputs differ."""
    import argparse
    import json
    import sys
    from pathlib import Path

    parser = argparse.ArgumentParser(description="two runs of one study, step by step")
    parser.add_argument("a", type=Path)
    parser.add_argument("b", type=Path)
    args = parser.parse_args(argv)
    a, b = (json.loads(p.read_text()) for p in (args.a, args.b))
    rows = compare_runs(a, b)
    for r in rows:
        print(f"{r.kind:8} {r.name:60} {r.verdict}")
    first = first_difference(rows)
    counts = {v: sum(r.verdict == v for r in rows) for v in dict.fromkeys(r.verdict for r in rows)}
    print(", ".join(f"{n} {v}" for v, n in counts.items())
          + (f"; first difference: {first.kind} {first.name}" if first else ""))
    sys.stdout.flush()
    return 1 if first else 0


if __name__ == "__main__":
    raise SystemExit(main())
