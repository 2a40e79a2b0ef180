"""``kinbi pretrained``: the policies that ship with kinbi."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class PretrainedList:
    """The shipped policies (use them as --checkpoint pretrained:NAME): task, steps,
    core-minutes and success on held-out seeds."""

    def run(self) -> int:
        from kinbi.learn.pretrained import names, provenance

        width = max((len(n) for n in names()), default=0)
        for name in names():
            p = provenance(name)
            s = p["success"]
            print(f"pretrained:{name:{width}s} {p['kind']:10s} {p['task']:15s} K={p['demos']:<5d}"
                  f" {p['steps']:>7,d} steps, {p['core_minutes']} core-min; "
                  f"{s['successes']}/{s['episodes']} on seeds {s['seeds']} "
                  f"({p['study']} study, {p['preset']} preset, seed {p['seed']})")
        return 0


@dataclass(frozen=True)
class PretrainedBuild:
    """Copy the shipped policies again from a study's step cache (its finished training and
    evaluation steps; the catalogue in kinbi/learn/pretrained names the cells)."""

    source: Path
    """the study's --out (its step cache), e.g. runs/experiments/cpu"""
    names: tuple[str, ...] = ()
    """only these (default: every catalogued one)"""

    def run(self) -> int:
        from kinbi.experiments.pretrained import build

        for path in build(self.source, self.names):
            print(f"{path}: written")
        return 0
