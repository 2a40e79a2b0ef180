"""Sample efficiency (thesis section 9.2, table C.2, figure 9.2): success over the number of
training demonstrations K on pick_place, hinged_bin and quad_insert.

Every K trains on the first K demonstrations (in seed order) of one dataset per task.

Presets:

* ``ci``: ``lift`` (a rollout of one of the study's tasks costs 2-3x more; the code path is
  the same), ``fm``, K in {1, 2}, one epoch of the tiny test network, 2 episodes.
* ``cpu``: the three tasks and four policies, K in {4, 16, 64}, one seed, about 1 500
  optimiser steps per model (a fixed budget: the thesis's fixed epochs would give K = 64 64x
  the steps of K = 1), lr 5e-4, 20 evaluation episodes. Estimate on the idle 2-core
  machine: ~2.5 h of training (9 x 1 500 steps x (0.07 + 0.07 + 0.32 + 0.21) s), ~2 h of
  rollouts (36 models x 20 episodes of up to 300 steps) with ``--workers 2``, ~3 min of
  collection: about 4-5 h. K = 256 and 1 000 are left to the thesis preset.
* ``budget``: ``pick_place``, ActionFlow and noIPA, K in {16, 64, 100}, one seed, one
  core-hour per model, the ``budget`` recipe, 50 episodes: 6 core-hours of training.
* ``thesis``: K in {1, 4, 16, 64, 256, 1000}, seeds 0-2, 100 rollouts each; table B.1's
  epochs of section 9.2 for K < 1 000 and of section 9.1 for K = 1 000 (the thesis's
  1 000-demonstration column is its sanity-check models; with the same ``--out`` the cache
  shares those trainings with ``kinbi experiment sanity --preset thesis``).
"""

from __future__ import annotations

import kinbi.experiments.thesis_results as thesis
from kinbi.experiments.plan import Cell, EvalSetup, Plan
from kinbi.experiments.presets import (
    BUDGET_EPISODES,
    BUDGET_TRAIN,
    CI_DEMOS,
    CI_EPISODES,
    CI_TRAIN,
    CPU_TRAIN,
    SAME_TASK,
    THESIS_TRAIN,
    budget_cell,
    check_preset,
)
from kinbi.learn.policies.base import KINDS

NAME = "sample_efficiency"
TASKS = thesis.SAMPLE_EFFICIENCY_TASKS
DEMOS = thesis.SAMPLE_EFFICIENCY_DEMOS
POLICIES = KINDS
CPU_DEMOS = (4, 16, 64)
CPU_STEP_BUDGET = 1500
CPU_EPISODES = 20
BUDGET_TASKS = ("pick_place",)
BUDGET_POLICIES = ("noipa", "actionflow")
BUDGET_DEMOS = (16, 64, 100)
BUDGET_SECONDS = 3600.0


def thesis_epochs(task: str, demos: int) -> int:
    """Table B.1: section 9.2's epochs, except K = 1 000 (section 9.1's models)."""
    if demos >= 1000:
        return thesis.EPOCHS_SANITY[task]
    return thesis.EPOCHS_SAMPLE_EFFICIENCY[task]


def plan(preset: str, transforms: tuple[EvalSetup, ...] = ()) -> Plan:
    """The sample-efficiency study at ``preset`` (``transforms`` are not used)."""
    check_preset(preset)
    evals = (SAME_TASK,)
    if preset == "ci":
        cells = tuple(Cell("lift", "fm", k, 0, epochs=1) for k in (1, CI_DEMOS))
        return Plan(NAME, preset, "lift, fm, K = 1 and 2, 1 epoch, 2 episodes",
                    {"lift": CI_DEMOS}, cells, evals, CI_EPISODES, train=CI_TRAIN)
    if preset == "cpu":
        cells = tuple(Cell(t, p, k, 0, step_budget=CPU_STEP_BUDGET)
                      for t in TASKS for p in POLICIES for k in CPU_DEMOS)
        return Plan(NAME, preset, f"3 tasks x 4 policies x K in {CPU_DEMOS}, 1 seed, "
                    f"~{CPU_STEP_BUDGET} steps per model, lr 5e-4, {CPU_EPISODES} episodes "
                    "(about 4-5 h on 2 cores)", dict.fromkeys(TASKS, max(CPU_DEMOS)), cells,
                    evals, CPU_EPISODES, train=CPU_TRAIN)
    if preset == "budget":
        cells = tuple(budget_cell(t, p, k, 0, BUDGET_SECONDS) for t in BUDGET_TASKS
                      for p in BUDGET_POLICIES for k in BUDGET_DEMOS)
        return Plan(NAME, preset, f"pick_place, AF and noIPA, K in {BUDGET_DEMOS}, 1 seed, "
                    f"1 core-hour per model, the budget recipe, {BUDGET_EPISODES} episodes "
                    "(about 4 h on 2 cores)", dict.fromkeys(BUDGET_TASKS, max(BUDGET_DEMOS)),
                    cells, evals, BUDGET_EPISODES, train=BUDGET_TRAIN)
    cells = tuple(Cell(t, p, k, s, epochs=thesis_epochs(t, k))
                  for t in TASKS for p in POLICIES for k in DEMOS for s in range(3))
    return Plan(NAME, preset, "the thesis's protocol: K in 1..1000, 3 seeds, 100 rollouts "
                "each, table B.1 epochs", dict.fromkeys(TASKS, max(DEMOS)), cells, evals, 100,
                train=THESIS_TRAIN)
