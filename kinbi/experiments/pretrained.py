"""Regenerating the policies that ship with kinbi (:mod:`kinbi.learn.pretrained`) from a
study's step cache: the catalogued cells' evaluated weights, ``policy.json`` and provenance."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from kinbi.errors import KinbiError, UnknownNameError
from kinbi.learn.pretrained import CATALOGUE, HERE


def _core_minutes(cell, plan, steps: int) -> float | None:
    """CPU minutes of one core the training took: its optimiser steps times the measured
    cost of one (:mod:`kinbi.experiments.compute`; None where no cost was measured)."""
    from kinbi.experiments.compute import cell_core_seconds

    seconds = cell_core_seconds(cell, plan.train, steps)
    return None if seconds is None else round(seconds / 60, 1)


def build(study_out: Path, names_: tuple[str, ...] = (),
          catalogue: dict[str, dict[str, Any]] | None = None, into: Path = HERE) -> list[Path]:
    """Copy the :data:`CATALOGUE` cells (or ``names_`` of them) from the finished steps of a
    study's step cache ``study_out`` into this package: the EMA weights, ``policy.json`` and
    the provenance. KinbiError naming the cell when its training or evaluation is not
    finished there. ``catalogue``, ``into``: other cells and another directory (tests)."""
    from kinbi.experiments.cache import StepCache
    from kinbi.experiments.schedule import run_plan
    from kinbi.experiments.steps import training_seconds
    from kinbi.experiments.studies import get_study
    from kinbi.outputs import atomic_path

    catalogue = CATALOGUE if catalogue is None else catalogue
    chosen = names_ or tuple(catalogue)
    for name in chosen:
        if name not in catalogue:
            raise UnknownNameError("pretrained policy", name, catalogue)
    written = []
    for name in chosen:
        spec: dict[str, Any] = catalogue[name]
        plan = get_study(spec["study"]).plan(spec["preset"], ()).subset((spec["task"],))
        cache = StepCache(Path(study_out), dry=True)  # reads the finished steps only
        _, models, _, evals = run_plan(plan, cache)
        cell = next((c for c in models if c.name == spec["policy"] and c.seed == spec["seed"]),
                    None)
        if cell is None or (cell, "train_task") not in evals:
            raise KinbiError(f"{study_out}: {spec['study']} ({spec['preset']}) has no finished "
                             f"{spec['policy']} on {spec['task']} seed {spec['seed']} with its "
                             "evaluation; run the study first")
        model, result = models[cell], evals[(cell, "train_task")].record
        source = model.path / model.record["checkpoint"]
        meta = json.loads((source / "policy.json").read_text())
        target = Path(into) / name
        target.mkdir(exist_ok=True)
        for file in ("policy.json", "ema.safetensors"):
            with atomic_path(target / file) as tmp:
                tmp.write_bytes((source / file).read_bytes())
        successes = int(sum(result["success"]))
        record = {"name": name, **spec, "policy_name": cell.name, "demos": cell.demos,
                  "kind": meta["kind"], "config": meta["config"],
                  "dataset_sha256": json.loads((source / "train_state.json").read_text())
                  .get("dataset_sha256"),
                  "weights_sha256": meta["sha256"]["ema.safetensors"],
                  "steps": model.record["steps"],
                  "core_minutes": _core_minutes(cell, plan, model.record["steps"]),
                  "wall_minutes": round(training_seconds(model) / 60, 1),
                  "success": {"seeds": f"{result['seeds'][0]}-{result['seeds'][-1]}",
                              "successes": successes, "episodes": int(result["episodes"]),
                              "rate": successes / int(result["episodes"])}}
        with atomic_path(target / "provenance.json") as tmp:
            tmp.write_text(json.dumps(record, indent=1) + "\n")
        written.append(target)
    return written
