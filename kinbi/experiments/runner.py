"""Run a study: collect, train, select seeds, evaluate, summarise, plot.

``run_study(name, preset, out)`` executes the study's :class:`~kinbi.experiments.plan.Plan`
through the :class:`~kinbi.experiments.cache.StepCache` under ``out``, each step as soon as
its inputs exist (:mod:`kinbi.experiments.schedule`): a dataset, then its models, then
(after the thesis's best-seed selection where the plan asks for it) their evaluations. A
finished step is never recomputed, so a run that was interrupted (Ctrl-C, a crash, a
reboot, a killed node) continues where it stopped when started again with the same
arguments, and studies started with the same ``out`` share their datasets, models
and evaluations wherever their inputs agree.

Writes ``out/<study>.json`` (every measured success rate, see
:func:`kinbi.experiments.results.summarize`, plus the models, the compute and the plan)
and ``out/<study>.png`` (the thesis-style figure).
"""

from __future__ import annotations

import textwrap
import time
from collections.abc import Callable
from pathlib import Path

import kinbi
from kinbi.errors import ConfigError
from kinbi.exec import Executor
from kinbi.experiments.cache import StepCache, StepResult, atomic_json
from kinbi.experiments.plan import EvalSetup, Plan
from kinbi.experiments.provenance import machine
from kinbi.experiments.results import Measured, summarize
from kinbi.experiments.schedule import run_plan, select_seeds  # noqa: F401 -- (re-exported)
from kinbi.experiments.steps import loss_curve, training_seconds
from kinbi.experiments.studies import Study, get_study

EPISODE_FIELDS = ("seeds", "success", "lengths", "failures", "pose_limits")
"""What ``<study>.json`` keeps of every evaluation, episode by episode (``failures``: the
task's reason per failed episode; None for evaluations recorded before reasons were)."""


def dry_run_summary(plan: Plan, cache: StepCache,
                    evals: dict[tuple, StepResult] | None = None) -> dict:
    """A dry run's counts: ``steps`` in the plan, ``done`` (finished), ``pending`` (whose
    inputs are finished, begun or not: ``[kind, key]`` each) and ``waiting`` (on a pending
    step; their keys are not known yet); and ``results``, the rates of the evaluations
    already finished (rows as in the study's JSON, one per seed and setup), so that a
    study that runs for hours shows what it has measured so far."""
    total = plan.step_count()
    done, pending = len(cache.cached), len(cache.pending)
    measured = [Measured(cell.task, cell.name, cell.demos, cell.seed, label,
                         int(sum(r.record["success"])), int(r.record["episodes"]))
                for (cell, label), r in (evals or {}).items()]
    return {"study": plan.study, "preset": plan.preset, "dry_run": True, "steps": total,
            "done": done, "pending": [list(p) for p in cache.pending],
            "waiting": total - done - pending,
            "results": summarize(plan.study, measured)}


def tensorboard_name(cell) -> str:
    """A model's run name under ``OUT/tensorboard``: task, policy (with its variant), K
    and seed."""
    return f"{cell.task}-{cell.name}-K{cell.demos}-seed{cell.seed}"


def link_tensorboard_runs(out: Path, models: dict) -> None:
    """``OUT/tensorboard/<task>-<policy>-K<k>-seed<s>`` -> each trained model's event files
    (relative symbolic links, each made atomically), so that ``tensorboard --logdir
    OUT/tensorboard`` compares a study's runs by name."""
    import os

    from kinbi.outputs import symlink_atomic

    root = out / "tensorboard"
    for cell, model in models.items():
        target = model.path / model.record["checkpoint"] / "tb"
        if not target.is_dir():
            continue  # trained before kinbi logged to TensorBoard, or with --log none
        root.mkdir(parents=True, exist_ok=True)
        link = root / tensorboard_name(cell)
        relative = os.path.relpath(target, root)
        if link.is_symlink() and os.readlink(link) == relative:
            continue
        symlink_atomic(link, relative)


def _checked_plan(name: str, preset: str, out: Path, transforms: tuple[str, ...],
                  tasks: tuple[str, ...], policies: tuple[str, ...],
                  seeds: tuple[int, ...], device: str, executor: Executor,
                  dry_run: bool) -> tuple[Study, Plan]:
    """The study and the plan :func:`run_study` runs, every argument checked before any
    step (a device missing here refused where the executor runs its steps here)."""
    from kinbi.learn.devices import resolve_device
    from kinbi.outputs import OutputError, check_writable_dir

    if executor.runs_here:  # on Ray, the nodes that run the steps have the devices
        resolve_device(device)  # an unavailable device fails before any step
    study = get_study(name)
    if transforms and not study.transforms:
        raise ConfigError(f"study {name!r} evaluates on its training tasks only; --transform "
                          "applies to: invariance")
    plan = study.plan(preset, tuple(EvalSetup.from_text(t) for t in transforms)) \
        .subset(tuple(tasks), tuple(policies), tuple(seeds))
    if not dry_run:
        check_writable_dir(out)  # a file there, no way to write: one line, before any step
    elif out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a directory (not a study's --out)")
    return study, plan


def _episode_rows(plan: Plan, chosen: list, done: dict[tuple, StepResult]
                  ) -> tuple[list[Measured], list[StepResult], list[dict]]:
    """Per evaluation of the chosen cells: its rate (a :class:`Measured`), its step and
    its row of ``<study>.json``'s ``episodes`` (:data:`EPISODE_FIELDS`)."""
    measured, evals, episodes = [], [], []
    for cell in chosen:
        for setup in plan.evals:
            r = done[(cell, setup.label)]
            evals.append(r)
            episodes.append({"task": cell.task, "policy": cell.name, "demos": cell.demos,
                             "seed": cell.seed, "setup": setup.label, "key": r.key,
                             "outputs_sha256": r.record.get("outputs_sha256"),
                             **{k: r.record.get(k) for k in EPISODE_FIELDS}})
            measured.append(Measured(cell.task, cell.name, cell.demos, cell.seed,
                                     setup.label, int(sum(r.record["success"])),
                                     int(r.record["episodes"])))
    return measured, evals, episodes


def _model_rows(plan: Plan, models: dict, chosen: list, trained: dict) -> list[dict]:
    """``<study>.json``'s ``models``: one row per cell of the plan."""
    return [{"task": c.task, "policy": c.name, "demos": c.demos, "seed": c.seed,
             "key": models[c].key, "epochs": models[c].record["epochs"],
             "steps": models[c].record["steps"],
             "batch_size": models[c].record["batch_size"],
             "final_loss": models[c].record["final_loss"],
             "weights": models[c].record["weights"],
             "weights_sha256": models[c].record.get("outputs_sha256"),
             "best_periodic": models[c].record["best"], "evaluated": c in chosen,
             "loss_curve": loss_curve(models[c]),
             "train_seconds": trained[c]}
            for c in plan.cells]


def run_study(name: str, preset: str, out: str | Path, workers: int = 1,
              transforms: tuple[str, ...] = (),
              say: Callable[[str], None] | None = None, tasks: tuple[str, ...] = (),
              policies: tuple[str, ...] = (), seeds: tuple[int, ...] = (),
              device: str = "cpu", executor: str = "local",
              ray_address: str | None = None, dry_run: bool = False) -> dict:
    """Run study ``name`` at ``preset`` under ``out`` (see the module docstring) and return
    what ``out/<study>.json`` holds. ``transforms``: ``"x y z yaw_deg"`` texts replacing the
    study's extra evaluation transforms (studies without transforms refuse them).
    ``tasks``, ``policies``, ``seeds``: run only these cells of the study (empty: all); the
    rest of the study can follow later through the same cache. ``device``: where models
    train and run (steps off the CPU have their own cache keys). ``executor``: where the steps run
    (:mod:`kinbi.experiments.schedule`: ``local`` processes, or Ray tasks on the cluster at
    ``ray_address``, ``out`` then on storage every node reads); keys and results do not
    depend on it. ``dry_run``: run and write nothing; say where every step stands and
    return :func:`dry_run_summary`'s counts."""
    from kinbi.exec import make_executor

    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    # nothing starts before run_plan enters it (a dry run never does)
    ex = make_executor(executor, workers, ray_address, context="spawn")
    out = Path(out)
    study, plan = _checked_plan(name, preset, out, transforms, tasks, policies, seeds, device,
                                ex, dry_run)
    cache = StepCache(out, say=say, dry=dry_run)
    start = time.perf_counter()
    if say:
        say(f"{name} ({preset}): {plan.description}")

    datasets, models, chosen, done = run_plan(plan, cache, ex, device, say)
    if dry_run:
        return dry_run_summary(plan, cache, done)
    link_tensorboard_runs(out, models)
    measured, evals, episodes = _episode_rows(plan, chosen, done)
    rows = summarize(plan.study, measured)

    trained = {c: training_seconds(m) for c, m in models.items()}
    compute = {"collect": sum(d.record["seconds"] for d in datasets.values()),
               "train": sum(trained.values()),
               "eval": sum(e.record["seconds"] for e in evals)}
    payload = {
        "study": name, "section": study.section, "preset": preset,
        "description": plan.description, "kinbi_version": kinbi.__version__,
        "results": rows,
        "models": _model_rows(plan, models, chosen, trained),
        "episodes": episodes,
        "datasets": {t: {"key": d.key, "demos": d.record["kept"], "tried": d.record["tried"],
                         "arrays_sha256": d.record.get("outputs_sha256")}
                     for t, d in datasets.items()},
        "compute": {"seconds": compute, "total_seconds": sum(compute.values()),
                    "this_run_seconds": time.perf_counter() - start,
                    "steps_executed": len(cache.executed), "steps_cached": len(cache.cached),
                    "workers": workers, "executor": executor, "machine": machine()},
        "plan": plan.to_json(),
        "figure": f"{name}.png",
    }
    title = (f"kinbi {name} ({preset} preset)"
             + (f" vs thesis section {study.section}" if study.section else "") + "\n"
             + textwrap.fill(plan.description, 100))
    atomic_json(out / f"{name}.json", payload)  # first: a figure that fails loses no rate
    study.figure(rows, out / f"{name}.png", title)
    if say:
        say(f"{out / (name + '.json')}, {out / (name + '.png')}: {len(rows)} rates; "
            f"{len(cache.executed)} steps run, {len(cache.cached)} from the cache")
    return payload
