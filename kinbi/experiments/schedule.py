"""A study's steps as shards of one executor, each started as soon as its inputs exist.

:func:`run_plan` runs every step of a :class:`~kinbi.experiments.plan.Plan` through an
executor (:mod:`kinbi.exec`): a dataset's collect step first, each of its models' train
steps the moment it is written, each model's evaluations the moment the model is trained
(with ``plan.keep_seeds``: the moment every seed of its (task, policy, K) is trained and
the best are chosen). At most ``workers`` steps run at once; a train step (and an
evaluation) on ``cuda`` asks for a GPU, every step for one CPU. A step runs in a worker
(this process when ``--workers 1`` runs locally; a process of a local pool; a Ray task on
any node) and writes its artefact into the step cache at ``root``, which must be a path
every worker reads and writes (a shared file system on a cluster); its record comes back
to the driver. What a step computes, and its cache key, do not depend on where it ran.

A collect step collects its episodes ``max(1, workers // datasets)`` at a time on the same
executor (its workers would be idle otherwise: every other step waits for a dataset),
writing the file from the step's own process; train and evaluate steps run in their one
process (an evaluation batches its rollouts there): the parallelism is across steps.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

from kinbi.exec import Executor
from kinbi.experiments.cache import StepCache, StepResult, is_pending
from kinbi.experiments.plan import Cell, Plan
from kinbi.experiments.steps import collect_step, eval_step, train_step


def select_seeds(plan: Plan, models: dict[Cell, StepResult]) -> list[Cell]:
    """The cells to evaluate: all, or per (task, policy, K) the ``plan.keep_seeds`` seeds
    with the best periodic evaluation during training (ties: the lower seed)."""
    if plan.keep_seeds is None:
        return list(plan.cells)
    keep = set()
    for cells in plan.seed_groups().values():
        keep.update(_best(plan, cells, models))
    return [c for c in plan.cells if c in keep]


def _best(plan: Plan, cells: list[Cell], models: dict[Cell, StepResult]) -> list[Cell]:
    ranked = sorted(cells, key=lambda c: (-models[c].record["best"]["success_rate"], c.seed))
    return ranked[:plan.keep_seeds]


def run_step(kind: str, root: str, say: Callable[[str], None] | bool, args: dict,
             dry: bool = False) -> StepResult:
    """(A shard.) Step ``kind`` (``collect``, ``train``, ``eval``) with ``args`` (the step
    function's arguments after the cache) through the step cache at ``root``. ``say``:
    progress lines (a callable in the driver's own process, ``True`` to print them);
    ``dry``: run nothing (:attr:`~kinbi.experiments.cache.StepCache.dry`).
    Train and evaluate steps run on one torch thread, so that a model is the same bits
    wherever it trained (the thread count changes the order of floating-point sums)."""
    if say is True:
        say = lambda text: print(text, flush=True)  # noqa: E731
    cache = StepCache(Path(root), say=say or None, dry=dry)
    if kind == "collect":
        return collect_step(cache, **args)
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        step = train_step if kind == "train" else eval_step
        return step(cache, **args)
    finally:
        torch.set_num_threads(threads)


def run_plan(plan: Plan, cache: StepCache, executor: Executor | None = None,
             device: str = "cpu", say: Callable[[str], None] | None = None
             ) -> tuple[dict[str, StepResult], dict[Cell, StepResult], list[Cell],
                        dict[tuple[Cell, str], StepResult]]:
    """Every step of ``plan`` (module doc) on ``executor`` (not yet started; None: this
    process): the datasets per task, the models per cell, the cells evaluated and the
    evaluations per (cell, setup label). ``cache.executed`` and ``cache.cached`` list the
    steps in the order they finished. A dry ``cache``
    (:attr:`~kinbi.experiments.cache.StepCache.dry`) runs nothing: every step whose inputs
    are finished is reported, an unfinished one is listed in ``cache.pending`` and the
    steps that need it are not reached (their keys depend on its output)."""
    from kinbi.exec import CPU, make_executor

    dry = cache.dry  # a dry run runs nothing: no processes, no cluster
    ex = make_executor("local", 1) if executor is None or dry else executor
    root = str(cache.root)
    talk = say if ex.inline else say is not None
    on_device = ex.shard_resources(device)  # a train or eval step's request
    inner = max(1, ex.workers // max(1, len(plan.collect)))
    datasets: dict[str, StepResult] = {}
    models: dict[Cell, StepResult] = {}
    evals: dict[tuple[Cell, str], StepResult] = {}
    groups = plan.seed_groups()

    rank = {cell: i for i, cell in enumerate(plan.cells)}

    def submit(kind: str, tag, args: dict, resources=CPU) -> None:
        # evaluations go ahead of queued trainings: a model's results land when it is done;
        # trainings go in the plan's order of cells, whichever task's data came first
        ex.submit(run_step, (kind, root, talk, args, dry), tag=(kind, tag),
                  resources=resources, first=kind == "eval",
                  rank=rank.get(tag, 0) if kind == "train" else 0)

    def evaluate(cell: Cell) -> None:
        for setup in plan.evals:
            seed = plan.eval_seed if setup.seed is None else setup.seed
            submit("eval", (cell, setup.label), {
                "model": models[cell], "train_task": cell.task, "setup": setup,
                "episodes": setup.episodes or plan.eval_episodes, "seed": seed,
                "backend": plan.backend, "workers": 1, "device": device,
                "label": f"{cell.name} {cell.task} K={cell.demos} seed {cell.seed}",
                "pose_limits": plan.limits(cell), "policy": cell.policy}, on_device)

    with ex:
        for task, n in plan.collect.items():
            # a step on Ray shards its episodes on the Ray that runs it, whatever its address
            submit("collect", task, {"task": task, "episodes": n, "backend": plan.backend,
                                     "workers": inner, "executor": ex.name})
        for key, result in ex.as_completed():
            kind, tag = cast("tuple[str, Any]", key)  # submit's tags: (kind, its tag)
            if is_pending(result):  # a dry run: nothing that needs it can be keyed yet
                cache.pending.append((kind, result.key))
                continue
            (cache.executed if result.executed else cache.cached).append((kind, result.key))
            if kind == "collect":
                datasets[tag] = result
                for cell in plan.cells:
                    if cell.task == tag:
                        submit("train", cell, {"cell": cell, "settings": plan.train,
                                               "dataset": result, "device": device}, on_device)
            elif kind == "train":
                models[tag] = result
                if plan.keep_seeds is None:
                    evaluate(tag)
                    continue
                group = groups[(tag.task, tag.name, tag.demos)]
                if all(c in models for c in group):
                    for cell in _best(plan, group, models):
                        evaluate(cell)
            else:
                evals[tag] = result
    chosen = select_seeds(plan, models) if not cache.pending else []
    return datasets, models, chosen, evals
