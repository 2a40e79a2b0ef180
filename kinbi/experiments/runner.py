"""Run a study: collect, train, select seeds, evaluate, summarise, plot.

``run_study(name, preset, out)`` executes the study's :class:`~kinbi.experiments.plan.Plan`
step by step through the :class:`~kinbi.experiments.cache.StepCache` under ``out``: every
dataset first, then every model, then (after the thesis's best-seed selection where the
plan asks for it) every evaluation. A finished step is never recomputed, so a run that was
interrupted (Ctrl-C, a crash, a reboot) continues where it stopped when started again with
the same arguments, and studies started with the same ``out`` share their datasets, models
and evaluations wherever their inputs agree.

Writes ``out/<study>.json`` (every measured success rate, see
:func:`kinbi.experiments.results.summarize`, plus the models, the compute and the plan)
and ``out/<study>.png`` (the thesis-style figure).
"""

from __future__ import annotations

import multiprocessing
import textwrap
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import kinbi
from kinbi.errors import ConfigError
from kinbi.experiments.cache import StepCache, StepResult, atomic_json
from kinbi.experiments.plan import Cell, EvalSetup, Plan, TrainSettings
from kinbi.experiments.provenance import machine
from kinbi.experiments.results import Measured, summarize
from kinbi.experiments.steps import collect_step, eval_step, loss_curve, train_step
from kinbi.experiments.studies import get_study

EPISODE_FIELDS = ("seeds", "success", "lengths", "failures", "pose_limits")
"""What ``<study>.json`` keeps of every evaluation, episode by episode (``failures``: the
task's reason per failed episode; None for evaluations recorded before reasons were)."""


def select_seeds(plan: Plan, models: dict[Cell, StepResult]) -> list[Cell]:
    """The cells to evaluate: all, or per (task, policy, K) the ``plan.keep_seeds`` seeds
    with the best periodic evaluation during training (ties: the lower seed)."""
    if plan.keep_seeds is None:
        return list(plan.cells)
    groups: dict[tuple, list[Cell]] = {}
    for cell in plan.cells:
        groups.setdefault((cell.task, cell.name, cell.demos), []).append(cell)
    keep = set()
    for cells in groups.values():
        ranked = sorted(cells, key=lambda c: (-models[c].record["best"]["success_rate"],
                                              c.seed))
        keep.update(ranked[:plan.keep_seeds])
    return [c for c in plan.cells if c in keep]


def _train_in_worker(root: Path, cell: Cell, settings: TrainSettings, dataset: StepResult,
                     talk: bool, device: str = "cpu") -> StepResult:
    """One train step in a pool process, on one torch thread (two processes with two threads
    each on two cores run several times slower than one thread each)."""
    import torch

    torch.set_num_threads(1)
    say = (lambda text: print(text, flush=True)) if talk else None
    return train_step(StepCache(root, say=say), cell, settings, dataset, device)


def train_all(cache: StepCache, plan: Plan, datasets: dict[str, StepResult], workers: int,
              say: Callable[[str], None] | None = None, device: str = "cpu"
              ) -> dict[Cell, StepResult]:
    """Every model of ``plan``: in this process (``workers == 1``), or ``workers`` at a time
    in spawned processes. Training always runs on one torch thread, so that a model is the
    same bits whatever ``workers`` was (the thread count changes the order of floating-point
    sums) and its cache key, which does not name ``workers``, stays truthful. The cache
    records which steps ran and which were cached either way."""
    if workers == 1 or len(plan.cells) == 1:
        import torch

        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # as in the workers: same floating-point sums, same model
        try:
            return {cell: train_step(cache, cell, plan.train, datasets[cell.task], device)
                    for cell in plan.cells}
        finally:
            torch.set_num_threads(threads)
    from kinbi.workers import die_with_parent, stopped_on_exit_by_error

    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(min(workers, len(plan.cells)), mp_context=context,
                             initializer=die_with_parent) as pool, \
            stopped_on_exit_by_error(pool):
        futures = {cell: pool.submit(_train_in_worker, cache.root, cell, plan.train,
                                     datasets[cell.task], say is not None, device)
                   for cell in plan.cells}
        models = {cell: f.result() for cell, f in futures.items()}
    for m in models.values():
        (cache.executed if m.executed else cache.cached).append((m.kind, m.key))
    return models


def run_study(name: str, preset: str, out: str | Path, workers: int = 1,
              transforms: tuple[str, ...] = (),
              say: Callable[[str], None] | None = None, tasks: tuple[str, ...] = (),
              policies: tuple[str, ...] = (), device: str = "cpu") -> dict:
    """Run study ``name`` at ``preset`` under ``out`` (see the module docstring) and return
    what ``out/<study>.json`` holds. ``transforms``: ``"x y z yaw_deg"`` texts replacing the
    study's extra evaluation transforms (studies without transforms refuse them).
    ``tasks``, ``policies``: run only these cells of the study (empty: all); the rest of the
    study can follow later through the same cache. ``device``: where models train and
    run (steps off the CPU have their own cache keys)."""
    from kinbi.learn.devices import resolve_device

    resolve_device(device)  # an unavailable device fails before any step
    study = get_study(name)
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if transforms and not study.transforms:
        raise ConfigError(f"study {name!r} evaluates on its training tasks only; --transform "
                          "applies to: invariance")
    plan = study.plan(preset, tuple(EvalSetup.from_text(t) for t in transforms)) \
        .subset(tuple(tasks), tuple(policies))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cache = StepCache(out, say=say)
    start = time.perf_counter()
    if say:
        say(f"{name} ({preset}): {plan.description}")

    datasets = {task: collect_step(cache, task, n, plan.backend, workers)
                for task, n in plan.collect.items()}
    models = train_all(cache, plan, datasets, workers, say, device)
    chosen = select_seeds(plan, models)
    measured, evals, episodes = [], [], []
    for cell in chosen:
        for setup in plan.evals:
            r = eval_step(cache, models[cell], cell.task, setup,
                          setup.episodes or plan.eval_episodes,
                          plan.eval_seed, plan.backend, workers, device=device,
                          label=f"{cell.name} {cell.task} K={cell.demos} seed {cell.seed}",
                          pose_limits=plan.limits(cell))
            evals.append(r)
            episodes.append({"task": cell.task, "policy": cell.name, "demos": cell.demos,
                             "seed": cell.seed, "setup": setup.label, "key": r.key,
                             "outputs_sha256": r.record.get("outputs_sha256"),
                             **{k: r.record.get(k) for k in EPISODE_FIELDS}})
            measured.append(Measured(cell.task, cell.name, cell.demos, cell.seed,
                                     setup.label, int(sum(r.record["success"])),
                                     int(r.record["episodes"])))
    rows = summarize(plan.study, measured)

    steps = list(datasets.values()) + list(models.values()) + evals
    compute = {kind: sum(s.record["seconds"] for s in steps if s.kind == kind)
               for kind in ("collect", "train", "eval")}
    payload = {
        "study": name, "section": study.section, "preset": preset,
        "description": plan.description, "kinbi_version": kinbi.__version__,
        "results": rows,
        "models": [{"task": c.task, "policy": c.name, "demos": c.demos, "seed": c.seed,
                    "key": models[c].key, "epochs": models[c].record["epochs"],
                    "steps": models[c].record["steps"],
                    "batch_size": models[c].record["batch_size"],
                    "final_loss": models[c].record["final_loss"],
                    "weights": models[c].record["weights"],
                    "weights_sha256": models[c].record.get("outputs_sha256"),
                    "best_periodic": models[c].record["best"], "evaluated": c in chosen,
                    "loss_curve": loss_curve(models[c])}
                   for c in plan.cells],
        "episodes": episodes,
        "datasets": {t: {"key": d.key, "demos": d.record["kept"], "tried": d.record["tried"],
                         "arrays_sha256": d.record.get("outputs_sha256")}
                     for t, d in datasets.items()},
        "compute": {"seconds": compute, "total_seconds": sum(compute.values()),
                    "this_run_seconds": time.perf_counter() - start,
                    "steps_executed": len(cache.executed), "steps_cached": len(cache.cached),
                    "workers": workers, "machine": machine()},
        "plan": plan.to_json(),
        "figure": f"{name}.png",
    }
    title = (f"kinbi {name} ({preset} preset)"
             + (f" vs thesis section {study.section}" if study.section else "") + "\n"
             + textwrap.fill(plan.description, 100))
    study.figure(rows, out / f"{name}.png", title)
    atomic_json(out / f"{name}.json", payload)
    if say:
        say(f"{out / (name + '.json')}, {out / (name + '.png')}: {len(rows)} rates; "
            f"{len(cache.executed)} steps run, {len(cache.cached)} from the cache")
    return payload
