"""Invariance (thesis section 9.3, table C.3, figure 9.3): models trained on ``lift``,
evaluated on ``lift``, on ``lift_rotated`` (rig and cup turned 90 degrees and moved to the
table's left edge, world frame unchanged) and on further global transforms.

Extra transforms default to :data:`EXTRA_TRANSFORMS` (``ci``: the first); ``kinbi experiment
invariance --transform "x y z yaw_deg"`` (repeatable) replaces them. The expert solves
``lift`` under each default transform (3 of 3 seeded episodes each).

Presets:

* ``ci``: ``actionflow``, 2 demonstrations, one epoch of the tiny test network, 2 episodes
  on ``lift``, ``lift_rotated`` and one extra transform.
* ``cpu``: 100 ``lift`` demonstrations, ``dp``, ``fm``, ``actionflow``, ``noipa`` and two
  ActionFlow variants (:data:`CPU_VARIANTS`: the thesis's noise prior; the point IPA
  without pose limits), one seed each, trained within the 30 CPU minutes of one model each
  (lr 5e-4, the best setting measured on this CPU): 300 epochs (13 500 steps) of ``dp``
  and ``fm``, 70 (3 150) of ``actionflow``, 100 (4 500) of ``noipa``; 100 episodes on
  ``lift`` and ``lift_rotated``, 50 on each extra transform; T_a = 1. With ``--workers 2``
  on the idle 2-core machine (two models trained at a time, one torch thread each): ~3 min
  collection, ~50 min training (the four policies), ~1 h of rollouts (most of them the
  150-step timeouts of the models that fail): about 2 h.
* ``thesis``: 1 000 demonstrations, seeds 0-4, the best 3 by periodic evaluation, 400 epochs
  (table B.1: the thesis reuses its sanity-check ``lift`` models, and so does the cache with
  the same ``--out``), 100 rollouts per setup.
"""

from __future__ import annotations

import kinbi.experiments.thesis_results as thesis
from kinbi.experiments.plan import Cell, EvalSetup, Plan
from kinbi.experiments.presets import (
    CI_DEMOS,
    CI_EPISODES,
    CI_TRAIN,
    CPU_TRAIN,
    THESIS_TRAIN,
    check_preset,
)
from kinbi.learn.policies.base import KINDS

NAME = "invariance"
TASK = "lift"
POLICIES = KINDS
EXTRA_TRANSFORMS = ("0 -0.35 0 -90", "0.1 0.1 0 45")
"""The rig on the table's right edge (lift_rotated mirrored), and turned 45 degrees."""
CPU_DEMOS = 100
CPU_EPOCHS = {"dp": 300, "fm": 300, "actionflow": 70, "noipa": 100}
"""About 22-26 min of one core each (train steps of 97, 105, 354 and 268 ms, docs/policies.md)."""
CPU_EPISODES = 100
CPU_EXTRA_EPISODES = 50
CPU_VARIANTS = (
    Cell(TASK, "actionflow", CPU_DEMOS, 0, epochs=CPU_EPOCHS["actionflow"],
         variant=(("noise", "thesis"),)),
    Cell(TASK, "actionflow", CPU_DEMOS, 0, epochs=CPU_EPOCHS["actionflow"],
         variant=(("ipa", "points"),), pose_limits="none"),
)
"""Beside the defaults (ActionFlow with the thesis's IPA, TCP noise, thesis pose limits):
the thesis's noise prior, and kinbi's ActionFlow before the thesis's IPA and limits (point
IPA, unlimited pose targets; the model of the earlier results)."""

LIFT = EvalSetup("lift")
LIFT_ROTATED = EvalSetup("lift_rotated", task="lift_rotated")


def plan(preset: str, transforms: tuple[EvalSetup, ...] = ()) -> Plan:
    """The invariance study at ``preset``; ``transforms`` replace the default extra ones."""
    check_preset(preset)
    if not transforms:
        defaults = EXTRA_TRANSFORMS[:1] if preset == "ci" else EXTRA_TRANSFORMS
        transforms = tuple(EvalSetup.from_text(t) for t in defaults)
    if preset == "cpu":
        transforms = tuple(t.with_episodes(t.episodes or CPU_EXTRA_EPISODES)
                           for t in transforms)
    evals = (LIFT, LIFT_ROTATED, *transforms)
    if preset == "ci":
        cells: tuple[Cell, ...] = (Cell(TASK, "actionflow", CI_DEMOS, 0, epochs=1),)
        return Plan(NAME, preset, "actionflow, 2 lift demos, 1 epoch, 2 episodes per setup",
                    {TASK: CI_DEMOS}, cells, evals, CI_EPISODES, train=CI_TRAIN)
    if preset == "cpu":
        cells = tuple(Cell(TASK, p, CPU_DEMOS, 0, epochs=CPU_EPOCHS[p])
                      for p in POLICIES) + CPU_VARIANTS
        epochs = ", ".join(f"{p} {e}" for p, e in CPU_EPOCHS.items())
        return Plan(NAME, preset, f"4 policies (and 2 ActionFlow variants), {CPU_DEMOS} lift "
                    f"demos, 1 seed, epochs "
                    f"{epochs} (<= 30 CPU min each) at lr 5e-4, {CPU_EPISODES} episodes on "
                    f"lift and lift_rotated, {CPU_EXTRA_EPISODES} per extra transform (about "
                    "2 h on 2 cores with --workers 2)", {TASK: CPU_DEMOS}, cells, evals,
                    CPU_EPISODES, train=CPU_TRAIN)
    if preset == "budget":  # the budget sanity study's lift models, on every setup
        from kinbi.experiments.sanity import plan as sanity_plan

        sanity = sanity_plan("budget")
        cells = tuple(c for c in sanity.cells if c.task == TASK)
        evals = (LIFT, LIFT_ROTATED, *(t.with_episodes(t.episodes or sanity.eval_episodes)
                                       for t in transforms))
        return Plan(NAME, preset, f"the budget sanity study's lift models (4 policies x 3 "
                    f"seeds, 30 core-min each), {sanity.eval_episodes} episodes per setup",
                    {TASK: sanity.collect[TASK]}, cells, evals, sanity.eval_episodes,
                    train=sanity.train)
    cells = tuple(Cell(TASK, p, 1000, s, epochs=thesis.EPOCHS_SANITY[TASK])
                  for p in POLICIES for s in range(5))
    return Plan(NAME, preset, "the thesis's protocol: 1000 lift demos, best 3 of 5 seeds, "
                "400 epochs, 100 rollouts per setup", {TASK: 1000}, cells, evals, 100,
                keep_seeds=3, train=THESIS_TRAIN)
