"""The three sizes every study comes in, and the training settings they share.

* ``ci``: the smallest run that goes through every step (one task, two demonstrations, one
  epoch of a tiny network with batch 16, two evaluation episodes); for tests, seconds.
* ``cpu``: the largest version that finishes on the project's 2-core development machine in
  a few hours per study (each study's docstring gives its estimate). Its models train
  97-2 439x fewer optimiser steps than the thesis's (6-255x in section 9.2;
  :mod:`kinbi.experiments.compute`), so the learning rate is 5e-4 instead of 1e-4 (the best
  setting measured for 100 ``lift`` demonstrations and 300 epochs, on training seeds), and
  the EMA keeps the constant decay its results were measured with (:data:`CPU_TRAIN`).
* ``budget``: what one laptop can do in about a day and a half of two cores: the thesis's
  demonstrations, a fixed CPU time per model instead of a step count (its steps from the
  measured step cost, :func:`~kinbi.experiments.compute.budget_steps`), the training recipe
  chosen by the ``recipe`` study on validation seeds (:data:`BUDGET_TRAIN`, changed per
  policy kind by :data:`BUDGET_RECIPES`), 50 evaluation
  episodes. Each study's docstring gives its cells and cost.
* ``thesis``: the thesis's protocol (chapter 9, appendix B): 1 000 demonstrations (500 for
  ``transport``), 5 seeds of which the best 3 by periodic evaluation (10 rollouts, every
  tenth of the run) are evaluated with 100 rollouts (sections 9.1, 9.3), or 3 seeds
  (section 9.2), the epochs of table B.1, lr 1e-4, batch 128. Days on a GPU cluster.
"""

from __future__ import annotations

from dataclasses import replace

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.experiments.plan import Cell, EvalSetup, TrainSettings
from kinbi.experiments.variants import BASE_TRAIN, variant

PRESETS = ("ci", "cpu", "budget", "thesis")

CI_POLICY = (("d_emb", 16), ("heads", 2), ("layers", 1), ("inference_steps", 2),
             ("action_horizon", 8))
"""A network small enough for tests: width 16, one block, 2 sampling steps, 8 actions
executed per prediction (T_a = T_p) so that a rollout predicts 20 times, not 150."""

CI_TRAIN = TrainSettings(batch_size=16, lr=1e-3, warmup_epochs=0, policy=CI_POLICY)
CPU_TRAIN = TrainSettings(batch_size=128, lr=5e-4, warmup_epochs=5, ema_power=0.0)
"""The ``cpu`` preset as its results in docs/results.md were measured: with the EMA's
constant decay 0.999 from the first step (no warm-up), which leaves 8-22 % of the random
initialisation in the evaluated weights of its 1 500-2 500-step runs."""
BUDGET_TRAIN = replace(BASE_TRAIN, compile=True)
"""The ``budget`` preset's base recipe: the ``recipe`` study's base
(:data:`~kinbi.experiments.variants.BASE_TRAIN`: batch 128, lr 5e-4, 5 warm-up epochs, the
EMA's warm-up) with the loss compiled (1.2-1.9x faster steps, not in the cache key); each
policy kind then trains with the study's chosen change to it (:data:`BUDGET_RECIPES`)."""
BUDGET_CHOICES = {"dp": "lr1e-3", "actionflow": "b32"}
"""The ``recipe`` study's variant (:data:`~kinbi.experiments.variants.VARIANTS`) for each
kind it compares: what :func:`~kinbi.experiments.recipe.chosen_recipes` chose on the
validation seeds of ``lift`` and ``handover_simple`` (docs/policies.md). DP: lr 1e-3 (30/30
on both; the TCP-frame observations tied at 30/30 with as many steps and come later in the
study's order, the last tie-break); ActionFlow: batch 32 (30/30 on both, the most optimiser
steps of the five recipes that tied)."""
BUDGET_KINDS_OF = {"dp": "dp", "fm": "dp", "actionflow": "actionflow", "noipa": "actionflow"}
"""The compared kind whose choice each kind follows: the study compares DP and ActionFlow
only; FM takes DP's (the same vector network and data), noIPA ActionFlow's (the same token
network less IPA)."""
BUDGET_RECIPES = {kind: BUDGET_CHOICES[of] for kind, of in BUDGET_KINDS_OF.items()}
"""Per policy kind the variant the budget preset trains it with."""
BUDGET_SHORT_SECONDS = 1800.0
"""CPU seconds per model on ``lift``, ``handover_simple`` and ``place_ball`` (30 core-minutes)."""
BUDGET_LONG_SECONDS = 7200.0
"""CPU seconds per model on the four long tasks (2 core-hours)."""
BUDGET_EPISODES = 50


def budget_cell(task: str, policy: str, demos: int, seed: int, seconds: float,
                settings: TrainSettings = BUDGET_TRAIN, recipe: str | None = None) -> Cell:
    """A cell trained for ``seconds`` of one core: ``settings`` changed by the ``recipe``
    study's variant ``recipe`` (default: the kind's :data:`BUDGET_RECIPES`; ``"base"``:
    none), its steps from the measured cost of one at the variant's batch and T_p."""
    v = variant(BUDGET_RECIPES[policy] if recipe is None else recipe)
    if not v.applies_to(policy):
        raise ConfigError(f"recipe {v.name} sets {dict(v.policy)}, which {policy} does not read")
    return v.cell(task, policy, demos, seed, seconds, settings)


THESIS_TRAIN = TrainSettings(batch_size=128, lr=1e-4, warmup_epochs=5,
                             periodic_eval_episodes=10, periodic_evals=10)

CI_DEMOS = 2
CI_EPISODES = 2

SAME_TASK = EvalSetup("train_task")
"""Evaluate on the task the model was trained on."""


def check_preset(name: str) -> str:
    if name not in PRESETS:
        raise UnknownNameError("preset", name, PRESETS)
    return name
