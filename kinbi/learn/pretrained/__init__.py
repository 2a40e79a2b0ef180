"""Policies that ship with kinbi, named ``pretrained:<name>`` wherever a checkpoint is
accepted (``kinbi eval --checkpoint``, ``kinbi view --checkpoint``,
``kinbi.learn.load_policy``); ``kinbi pretrained list`` shows them.

Each is a directory here holding what a checkpoint needs to act (``policy.json`` and the
evaluated, EMA weights ``ema.safetensors``; no optimiser state) and ``provenance.json``:
the study, preset and cell it was trained in, its dataset's SHA-256, its training config,
optimiser steps, core-minutes (steps times the measured CPU cost of one) and the wall
minutes it took on the shared machine, and its success on the held-out evaluation seeds.
:data:`CATALOGUE` names the cells; ``kinbi pretrained build --from OUT`` copies them again
from a study's step cache (:func:`build`).
"""

from __future__ import annotations

import json
from pathlib import Path

from kinbi.errors import KinbiError, UnknownNameError

HERE = Path(__file__).parent
PREFIX = "pretrained:"

CATALOGUE = {
    "dp-lift": {"study": "recipe", "preset": "cpu", "task": "lift", "policy": "dp", "seed": 0},
    "actionflow-lift": {"study": "recipe", "preset": "cpu", "task": "lift",
                        "policy": "actionflow", "seed": 0},
}
"""name -> the study cell it is copied from (the policy as the study names it)."""


def names() -> list[str]:
    """The shipped policies' names (those with a directory here)."""
    return sorted(p.name for p in HERE.iterdir() if (p / "provenance.json").is_file())


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint directory for ``path``: ``pretrained:<name>`` is the shipped one of that
    name (UnknownNameError listing them if none), anything else is a path."""
    text = str(path)
    if not text.startswith(PREFIX):
        return Path(path)
    name = text[len(PREFIX):]
    if name not in names():
        raise UnknownNameError("pretrained policy", name, names())
    return HERE / name


def provenance(name: str) -> dict:
    """What ``provenance.json`` of a shipped policy says (module doc)."""
    return json.loads((resolve_checkpoint(PREFIX + name) / "provenance.json").read_text())


def _core_minutes(cell, plan, steps: int) -> float | None:
    """CPU minutes of one core the training took: its optimiser steps times the measured
    cost of one (:mod:`kinbi.experiments.compute`; None where no cost was measured)."""
    from kinbi.experiments.compute import COMPILED_STEP_SECONDS, STEP_SECONDS

    settings = cell.settings(plan.train)
    table = COMPILED_STEP_SECONDS if settings.compile else STEP_SECONDS
    t_p = int(dict(cell.variant).get("pred_horizon", 8))
    cost = table.get((cell.policy, t_p, settings.batch_size))
    return None if cost is None else round(steps * cost / 60, 1)


def build(study_out: Path, names_: tuple[str, ...] = ()) -> list[Path]:
    """Copy the :data:`CATALOGUE` cells (or ``names_`` of them) from the finished steps of a
    study's step cache ``study_out`` into this package: the EMA weights, ``policy.json`` and
    the provenance. KinbiError naming the cell when its training or evaluation is not
    finished there."""
    from kinbi.experiments.cache import StepCache
    from kinbi.experiments.schedule import run_plan
    from kinbi.experiments.steps import training_seconds
    from kinbi.experiments.studies import get_study
    from kinbi.outputs import atomic_path

    chosen = names_ or tuple(CATALOGUE)
    for name in chosen:
        if name not in CATALOGUE:
            raise UnknownNameError("pretrained policy", name, CATALOGUE)
    written = []
    for name in chosen:
        spec = CATALOGUE[name]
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
        target = HERE / name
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
