"""Sanity check (thesis section 9.1, table C.1, figure 9.1): every policy on every gripper task.

Presets:

* ``ci``: ``lift``, ``fm`` and ``actionflow`` (one policy of each form: vector and pose),
  2 demonstrations, one epoch of the tiny test network, 2 episodes.
* ``cpu``: all seven tasks and four policies, 100 demonstrations per task, one seed, about
  2 500 optimiser steps per model (epochs chosen per task from its dataset: ~55 on ``lift``,
  ~9 on ``transport``), lr 5e-4, 20 evaluation episodes. Estimate on the idle 2-core machine
  (train-step times of docs/policies.md at one torch thread, two models at a time with
  ``--workers 2``): ~2.5 h of training (2 500 steps x (0.10 + 0.10 + 0.35 + 0.27) s per
  task, halved), ~1-2 h of rollouts, ~2 min of collection: about 4-5 h. ``--tasks`` runs
  part of it (one task: ~20 min of training, ~10 min of rollouts). A small fraction of the thesis's
  budget (400-3 000 epochs on 1 000 demos), so rates below the thesis's are expected on the
  longer tasks.
* ``budget``: the thesis's demonstrations (1 000; ``transport`` 500) and the ``budget``
  recipe; ``lift``, ``handover_simple`` and ``place_ball`` with all four policies, seeds 0-2,
  30 core-minutes per model; the four long tasks with ActionFlow and noIPA, one seed,
  2 core-hours per model; 50 evaluation episodes per model. 36 x 0.5 + 8 x 2 = 34 core-hours
  of training and ~6 of rollouts: about 20 h on 2 cores with ``--workers 2`` (``--tasks``
  runs it in parts).
* ``thesis``: 1 000 demonstrations (``transport``: 500), seeds 0-4, the best 3 by periodic
  evaluation evaluated with 100 rollouts, table B.1's epochs.
"""

from __future__ import annotations

import kinbi.experiments.thesis_results as thesis
from kinbi.experiments.plan import Cell, EvalSetup, Plan
from kinbi.experiments.presets import (
    BUDGET_EPISODES,
    BUDGET_LONG_SECONDS,
    BUDGET_SHORT_SECONDS,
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

NAME = "sanity"
TASKS = thesis.SANITY_TASKS
POLICIES = KINDS
CPU_DEMOS = 100
CPU_STEP_BUDGET = 2500
CPU_EPISODES = 20
BUDGET_SHORT_TASKS = ("lift", "handover_simple", "place_ball")
BUDGET_LONG_TASKS = ("pick_place", "hinged_bin", "quad_insert", "transport")
BUDGET_LONG_POLICIES = ("noipa", "actionflow")
BUDGET_SEEDS = 3


def budget_cells() -> tuple[Cell, ...]:
    """The ``budget`` preset's models (module docstring), seed by seed (the runner trains
    them in this order: seed 0 of every task and policy lands first, a whole table early)."""
    demos = thesis.TRAIN_DEMOS_SANITY
    short = tuple(budget_cell(t, p, demos[t], s, BUDGET_SHORT_SECONDS)
                  for s in range(BUDGET_SEEDS) for t in BUDGET_SHORT_TASKS for p in POLICIES)
    long = tuple(budget_cell(t, p, demos[t], 0, BUDGET_LONG_SECONDS)
                 for t in BUDGET_LONG_TASKS for p in BUDGET_LONG_POLICIES)
    return short + long


def plan(preset: str, transforms: tuple[EvalSetup, ...] = ()) -> Plan:
    """The sanity study at ``preset`` (``transforms`` are not used by this study)."""
    check_preset(preset)
    evals = (SAME_TASK,)
    if preset == "ci":
        tasks, policies = ("lift",), ("fm", "actionflow")
        cells = tuple(Cell(t, p, CI_DEMOS, 0, epochs=1) for t in tasks for p in policies)
        return Plan(NAME, preset, "lift, fm and actionflow, 2 demos, 1 epoch, 2 episodes",
                    dict.fromkeys(tasks, CI_DEMOS), cells, evals, CI_EPISODES, train=CI_TRAIN)
    if preset == "cpu":
        cells = tuple(Cell(t, p, CPU_DEMOS, 0, step_budget=CPU_STEP_BUDGET)
                      for t in TASKS for p in POLICIES)
        return Plan(NAME, preset, f"7 tasks x 4 policies, {CPU_DEMOS} demos, 1 seed, "
                    f"~{CPU_STEP_BUDGET} steps per model, lr 5e-4, {CPU_EPISODES} episodes "
                    "(about 5 h on 2 cores)", dict.fromkeys(TASKS, CPU_DEMOS), cells, evals,
                    CPU_EPISODES, train=CPU_TRAIN)
    if preset == "budget":
        cells = budget_cells()
        return Plan(NAME, preset, "the thesis's demos; lift, handover_simple, place_ball x 4 "
                    "policies x 3 seeds at 30 core-min per model; the 4 long tasks x AF, noIPA "
                    "x 1 seed at 2 core-h per model; the budget recipe, "
                    f"{BUDGET_EPISODES} episodes (about 20 h on 2 cores)",
                    {t: thesis.TRAIN_DEMOS_SANITY[t] for t in TASKS}, cells, evals,
                    BUDGET_EPISODES, train=BUDGET_TRAIN)
    cells = tuple(Cell(t, p, thesis.TRAIN_DEMOS_SANITY[t], s, epochs=thesis.EPOCHS_SANITY[t])
                  for t in TASKS for p in POLICIES for s in range(5))
    return Plan(NAME, preset, "the thesis's protocol: 1000 demos (transport 500), best 3 of "
                "5 seeds, 100 rollouts each, table B.1 epochs", dict(thesis.TRAIN_DEMOS_SANITY),
                cells, evals, 100, keep_seeds=3, train=THESIS_TRAIN)
