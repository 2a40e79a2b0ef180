"""``kinbi experiment``: the thesis studies and their tables."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

from kinbi.cli.base import EXIT_INTERRUPTED, EXIT_TERMINATED, Terminated
from kinbi.errors import ConfigError, KinbiError
from kinbi.outputs import os_reason, write_text_atomic


@dataclass(frozen=True)
class Experiment:
    """Rerun a thesis study (sanity, sample_efficiency, invariance) or transfer: JSON + figure;
    cached."""

    name: tyro.conf.Positional[str]
    """sanity (9.1), sample_efficiency (9.2), invariance (9.3), transfer (across arms and
    controllers) or recipe (training settings at a fixed CPU budget)"""
    preset: str
    """ci (seconds), cpu (hours on 2 cores), budget (a fixed CPU time per model: about a
    day on 2 cores) or thesis (the thesis's protocol)"""
    out: Path | None = None
    """step cache and results (default runs/experiments/<preset>; studies share it)"""
    workers: int = 1
    """collection and evaluation processes, and models trained at once (one torch thread
    each)"""
    transform: tyro.conf.UseAppendAction[tuple[str, ...]] = ()
    """invariance: evaluate on global transform 'x y z yaw_deg' (repeatable; replaces the
    preset's extra transforms)"""
    tasks: tuple[str, ...] = ()
    """run only these tasks of the study (default: all; the rest can follow later, cached)"""
    policies: tuple[str, ...] = ()
    """run only these policies of the study (default: all)"""
    seeds: tuple[int, ...] = ()
    """run only these training seeds of the study (default: all), e.g. seed 0 of every cell
    before the rest"""
    device: str = "cpu"
    """where models train and run (auto, cpu, cuda, cuda:N, mps); cpu and auto without a
    GPU share the cache, other devices get their own steps (other bits)"""
    executor: str = "local"
    """where the steps run: local (--workers processes) or ray (every collect, train and
    evaluate step a Ray task, --workers at once, a GPU per train step with --device cuda;
    --out on storage every node reads); the cache keys and results do not depend on it"""
    ray_address: str | None = None
    """Ray cluster: HOST:PORT of its head, or auto (default: a private Ray on 127.0.0.1)"""
    dry_run: bool = False
    """run and write nothing: list every step with where it stands (cached, begun with the
    time spent and its last output's age, or to run) and count the steps still waiting on
    them; safe beside a run of the same study"""
    quiet: bool = False

    def run(self) -> int:
        from kinbi.experiments import run_study
        from kinbi.experiments.presets import check_preset
        from kinbi.experiments.studies import get_study

        get_study(self.name)
        check_preset(self.preset)
        out = self.out or Path("runs") / "experiments" / self.preset
        say = None if self.quiet else (lambda line: print(line, flush=True))
        try:
            r = run_study(self.name, self.preset, out, workers=self.workers,
                          transforms=self.transform, say=say, tasks=self.tasks,
                          policies=self.policies, seeds=self.seeds, device=self.device,
                          executor=self.executor, ray_address=self.ray_address,
                          dry_run=self.dry_run)
        except KeyboardInterrupt as exc:
            print(f"kinbi: interrupted: {out} keeps every finished step; run the same command "
                  "again to continue", file=sys.stderr)
            return EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED
        if self.dry_run:
            print(f"{out}: {self.name} ({self.preset}): {r['done']} of {r['steps']} steps "
                  f"done, {len(r['pending'])} to run or begun, {r['waiting']} waiting on them"
                  + ("; measured so far:" if r["results"] else ""))
        for row in r["results"]:
            ref = row["thesis"]
            lo, hi = row["wilson95"]
            print(f"  {row['policy']:10s} {row['task']:15s} K={row['demos']:<5d} "
                  f"{row['setup']:18s} {row['mean']:.2f} [{row['min']:.2f}-{row['max']:.2f}] "
                  f"({row['successes']}/{row['rollouts']}, 95 % CI {lo:.2f}-{hi:.2f})"
                  + (f"  thesis {ref['mean']:.2f}" if ref else ""))
        return 0


@dataclass(frozen=True)
class ExperimentReport:
    """The studies' tables (the thesis beside kinbi) from their JSONs; every cell measured."""

    results: tyro.conf.Positional[Path] = Path("docs/results")
    """a directory of study JSONs (a study's --out, or docs/results)"""
    preset: str = "cpu"
    doc: Path | None = None
    """rewrite the tables of this markdown file in place (between its kinbi-table markers)"""
    partial: bool = False
    """allow cells without a JSON (they read 'not run yet'); by default they are an error"""
    figures: Path | None = None
    """also draw every study's figure and its training-loss curves into this directory"""

    def run(self) -> int:

        from kinbi.experiments.presets import check_preset
        from kinbi.experiments.report import (
            missing_cells,
            tables_from,
            update_document,
            write_figures,
        )

        check_preset(self.preset)
        if not self.results.is_dir():
            raise ConfigError(f"{self.results}: not a directory of study JSONs")
        tables = tables_from(self.results, self.preset)
        missing = {name: missing_cells(t) for name, t in tables.items() if missing_cells(t)}
        if missing and not self.partial:
            raise KinbiError(f"{self.results}: cells without a JSON: " + ", ".join(
                f"{name} {n}" for name, n in missing.items()) + "; run them, or pass "
                "--partial to print them as 'not run yet'")
        if self.figures is not None:
            for path in write_figures(self.results, self.figures, self.preset):
                print(path)
        if self.doc is None:
            for name, table in tables.items():
                print(f"<!-- kinbi-table: {name} -->\n{table}\n")
            return 0
        try:
            text = self.doc.read_text()
            write_text_atomic(self.doc, update_document(text, tables))
        except OSError as exc:
            raise KinbiError(f"{self.doc}: cannot rewrite ({os_reason(exc)})") from None
        print(f"{self.doc}: {len(tables)} tables from {self.results}"
              + (f" ({sum(missing.values())} cells not run yet)" if missing else ""))
        return 0
