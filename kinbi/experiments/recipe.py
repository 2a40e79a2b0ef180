"""Training recipes at a fixed CPU budget: which settings buy the most success per core-hour.

Every model of a comparison gets the same CPU time, not the same step count: its optimiser
steps are ``budget / step cost`` with the step cost of its policy, batch and T_p measured
on one thread (:data:`~kinbi.experiments.compute.STEP_SECONDS`), so a recipe with 4x
cheaper steps trains 4x more of them. Variants (:data:`VARIANTS`), each against the
``base`` recipe (the ``cpu`` preset's batch 128 and lr 5e-4, with the EMA's warm-up):

* ``ema0``: the EMA's constant decay (the ``cpu`` preset's models): what the warm-up buys;
* ``b32`` / ``b64``: batch 32 / 64 at the same lr (4x / 2x more steps);
* ``b32_lr2.5e-4``: batch 32 at lr × √(32/128);
* ``lr1e-3``: batch 128 at twice the lr;
* ``nowarmup``: no learning-rate warm-up;
* ``ta4``: T_a = 4 of the T_p = 8 predicted actions executed per prediction (the thesis: 1);
* ``ta8``: T_a = 8 of T_p = 16 (Diffusion Policy's setting);
* ``tcpobs``: the vector policies' observations with every object pose and the other TCP's
  pose in each TCP's frame (``obs_frames="tcp"``, :mod:`kinbi.learn.obs_frames`): DP only
  here (a variant is made only for the policies that read its fields,
  :meth:`Variant.applies_to`), at DP's step cost (the wider observation changes only the
  encoder's first layer).

Each model is rolled out on validation seeds (200 000, ...), on which the recipe is chosen,
and on the evaluation seeds (100 000, ...), which are reported.

Presets:

* ``ci``: ``lift``, ``fm`` and ``actionflow``, 2 demos, one epoch of the tiny network, the
  ``base`` and ``b32`` variants (batch 16 and 8), 2 episodes on each seed range.
* ``cpu``: ``lift`` and ``handover_simple`` with every variant at 10 core-minutes per
  model, and the long task ``transport`` with the variants :data:`LONG_VARIANTS` at 30
  core-minutes (at 10 a long task's models all fail alike: nothing to choose by), ``dp`` and
  ``actionflow``, 100 demos, 30 validation and 50 evaluation episodes. Per short task 19 x
  10 min of training and ~1 h of rollouts (~2 h on 2 cores); ``transport`` 9 x 30 min.
* ``budget``: the ``cpu`` preset's comparison (its cells and keys).
* ``thesis``: the same variants at 2 core-hours per model on 1 000 demos (500 for
  ``transport``), 100 episodes on each seed range.
"""

from __future__ import annotations

from functools import partial

import kinbi.experiments.thesis_results as thesis
from kinbi.experiments.plan import Cell, EvalSetup, Plan, TrainSettings
from kinbi.experiments.presets import CI_DEMOS, CI_EPISODES, CI_TRAIN, check_preset
from kinbi.experiments.variants import (  # the recipes (below the presets, which use them)
    BASE_TRAIN,
    LONG_VARIANTS,
    VARIANTS,
)
from kinbi.learn.policies.config import kind_of

NAME = "recipe"
TASKS = ("lift", "handover_simple", "transport")
POLICIES = ("dp", "actionflow")
CPU_DEMOS = 100
CPU_BUDGET_SECONDS = 600.0
LONG_TASK = "transport"
LONG_BUDGET_SECONDS = 1800.0
"""CPU seconds per model of the ``cpu`` preset on the long task."""
THESIS_BUDGET_SECONDS = 7200.0
VALIDATION_SEED = 200_000
CPU_VALIDATION_EPISODES = 30
CPU_EPISODES = 50

def cells_for(tasks, policies, variants, demos: dict[str, int], seconds: float,
              base: TrainSettings, seed: int = 0) -> tuple[Cell, ...]:
    """One cell per (task, policy, variant the policy takes) at ``seconds`` of CPU per
    model."""
    return tuple(v.cell(task, policy, demos[task], seed, seconds, base)
                 for task in tasks for policy in policies
                 for v in variants if v.applies_to(policy))


def evals(validation: int, evaluation: int) -> tuple[EvalSetup, ...]:
    """Validation rollouts (seeds 200 000, ...; where recipes are chosen) and evaluation
    rollouts (the plan's seeds 100 000, ...; what is reported)."""
    return (EvalSetup("validation", episodes=validation, seed=VALIDATION_SEED),
            EvalSetup("train_task", episodes=evaluation))


def plan(preset: str, transforms: tuple[EvalSetup, ...] = ()) -> Plan:
    """The recipe comparison at ``preset`` (``transforms`` are not used by this study)."""
    check_preset(preset)
    if preset == "ci":
        policies = ("fm", "actionflow")
        cells = tuple(Cell("lift", p, CI_DEMOS, 0, epochs=1, train=t)
                      for p in policies for t in ((), (("batch_size", 8),)))
        return Plan(NAME, preset, "lift, fm and actionflow, batch 16 and 8, 2 demos, 1 epoch",
                    {"lift": CI_DEMOS}, cells, evals(CI_EPISODES, CI_EPISODES), CI_EPISODES,
                    train=CI_TRAIN)
    if preset in ("cpu", "budget"):
        demos = dict.fromkeys(TASKS, CPU_DEMOS)
        short = tuple(t for t in TASKS if t != LONG_TASK)
        cells = cells_for(short, POLICIES, VARIANTS, demos, CPU_BUDGET_SECONDS, BASE_TRAIN) \
            + cells_for((LONG_TASK,), POLICIES, LONG_VARIANTS, demos, LONG_BUDGET_SECONDS,
                        BASE_TRAIN)
        return Plan(NAME, preset, f"{len(VARIANTS)} recipes (those a policy takes) x "
                    f"{', '.join(POLICIES)} x {', '.join(short)} at "
                    f"{CPU_BUDGET_SECONDS / 60:.0f} core-minutes per model, "
                    f"{len(LONG_VARIANTS)} on {LONG_TASK} at "
                    f"{LONG_BUDGET_SECONDS / 60:.0f}, {CPU_DEMOS} demos, "
                    f"{CPU_VALIDATION_EPISODES} validation and {CPU_EPISODES} evaluation "
                    "episodes (about 2 h per short task on 2 cores, 2.5 h for the long one)",
                    demos, cells, evals(CPU_VALIDATION_EPISODES, CPU_EPISODES), CPU_EPISODES,
                    train=BASE_TRAIN)
    demos = {t: thesis.TRAIN_DEMOS_SANITY[t] for t in TASKS}
    cells = cells_for(TASKS, POLICIES, VARIANTS, demos, THESIS_BUDGET_SECONDS, BASE_TRAIN)
    return Plan(NAME, preset, f"{len(VARIANTS)} recipes at 2 core-hours per model on the "
                "thesis's demos, 100 validation and 100 evaluation episodes", demos, cells,
                evals(100, 100), 100, train=BASE_TRAIN)


def chosen_recipes(payload: dict) -> dict[str, str]:
    """Per policy kind the recipe this study chooses, on the validation seeds only (fixed
    before the comparisons it decides had landed). A task counts once every recipe trained
    on it has its validation rate; the candidates are the recipes compared on every task
    that counts (all ten on the short tasks; once the long task has landed, its five,
    :data:`LONG_VARIANTS`); the choice is the highest validation success rate averaged over
    those tasks, ties going to more optimiser steps (more learning per CPU-second), then to
    ``base``, then to the recipe first in the study's order (:data:`VARIANTS`, as the
    models are listed). Returns ``{kind: policy name}`` (e.g.
    ``{"dp": "dp[batch_size=32]"}``), kinds with no task that counts left out."""
    rate = {(r["task"], r["policy"]): r["mean"] for r in payload.get("results", [])
            if r["setup"] == "validation"}
    steps = {(m["task"], m["policy"]): m["steps"] for m in payload.get("models", [])}
    out = {}
    for kind in dict.fromkeys(kind_of(p) for _, p in steps):
        trained = [(t, p) for t, p in steps if kind_of(p) == kind]
        tasks = [t for t in dict.fromkeys(t for t, _ in trained)
                 if all((t, p) in rate for u, p in trained if u == t)]
        names = [p for p in dict.fromkeys(p for _, p in trained)
                 if tasks and all((t, p) in rate for t in tasks)]
        if names:
            out[kind] = max(names, key=partial(_score, rate, steps, tasks, kind))
    return out


def _score(rate: dict, steps: dict, tasks: list[str], kind: str, name: str
           ) -> tuple[float, int, bool]:
    """:func:`chosen_recipes`' order: mean validation rate over ``tasks``, then steps, then
    being the base recipe."""
    return (sum(rate[(t, name)] for t in tasks) / len(tasks),
            sum(steps[(t, name)] for t in tasks), name == kind)
