"""What the thesis's protocol costs in optimiser steps, and how far a kinbi model is from it.

A thesis model trains ``epochs`` passes over its windows at batch 128 (appendix B): its
optimiser steps are epochs x ⌊windows / 128⌋, with the windows of K demonstrations taken
as K / 1 000 of table B.1's action steps of the 1 000-demonstration dataset (every action
step starts one window). ``lift``: 400 x ⌊78 467 / 128⌋ = 245 200 steps.
"""

from __future__ import annotations

import kinbi.experiments.thesis_results as thesis
from kinbi.errors import ConfigError

THESIS_BATCH = 128

STEP_SECONDS = {
    ("dp", 8, 32): 0.00908, ("dp", 8, 64): 0.01595, ("dp", 8, 128): 0.02932,
    ("dp", 16, 32): 0.01536, ("dp", 16, 64): 0.02808, ("dp", 16, 128): 0.05161,
    ("fm", 8, 32): 0.00889, ("fm", 8, 64): 0.01547, ("fm", 8, 128): 0.02988,
    ("fm", 16, 32): 0.01702, ("fm", 16, 64): 0.02975, ("fm", 16, 128): 0.05516,
    ("actionflow", 8, 32): 0.03359, ("actionflow", 8, 64): 0.06005,
    ("actionflow", 8, 128): 0.11593, ("actionflow", 16, 32): 0.05114,
    ("actionflow", 16, 64): 0.09841, ("actionflow", 16, 128): 0.19014,
    ("noipa", 8, 32): 0.02633, ("noipa", 8, 64): 0.04688, ("noipa", 8, 128): 0.09400,
    ("noipa", 16, 32): 0.03944,
}
"""CPU seconds of one optimiser step at one torch thread, (policy, T_p, batch) -> s, measured
with the lift task's shapes (AMD EPYC Zen 5 at 2.6 GHz, AVX-512, torch 2.13, fused AdamW;
``kinbi bench train`` measures them anew). Fixed here, so that a plan's step counts, and
its cache keys, do not depend on the machine's load when it is made."""


COMPILED_STEP_SECONDS = {
    ("dp", 8, 32): 0.0072, ("dp", 8, 128): 0.0244, ("fm", 8, 32): 0.0072,
    ("fm", 8, 128): 0.0259, ("actionflow", 8, 32): 0.0250, ("actionflow", 8, 128): 0.0885,
    ("noipa", 8, 32): 0.0247, ("noipa", 8, 128): 0.0911,
}
"""The same with the loss compiled (``--compile``; ``kinbi bench train --compile``, same
machine and day)."""


def budget_steps(policy: str, pred_horizon: int, batch: int, seconds: float,
                 compiled: bool = False) -> int:
    """Optimiser steps that ``seconds`` of one core buy (:data:`STEP_SECONDS`, or
    :data:`COMPILED_STEP_SECONDS` for a compiled loss)."""
    table = COMPILED_STEP_SECONDS if compiled else STEP_SECONDS
    try:
        cost = table[(policy, pred_horizon, batch)]
    except KeyError:
        raise ConfigError(f"no measured step cost for {policy} at T_p = {pred_horizon}, "
                          f"batch {batch}{' (compiled)' if compiled else ''}; measure it "
                          "with kinbi bench train") from None
    return max(1, int(seconds / cost))


def cell_core_seconds(cell, plan_settings, steps: int) -> float | None:
    """CPU seconds of one core that ``steps`` optimiser steps of ``cell`` (a
    :class:`~kinbi.experiments.plan.Cell` trained with ``plan_settings`` and its own
    changes) cost at the measured price of one step; None where none was measured."""
    settings = cell.settings(plan_settings)
    table = COMPILED_STEP_SECONDS if settings.compile else STEP_SECONDS
    t_p = int(dict(cell.variant).get("pred_horizon", 8))
    cost = table.get((cell.policy, t_p, settings.batch_size))
    return None if cost is None else steps * cost


def thesis_cell_steps(task: str, demos: int, epochs: int, batch: int = THESIS_BATCH) -> int:
    """Optimiser steps of one thesis model of ``task`` on ``demos`` demonstrations."""
    windows = thesis.DATASET_STEPS[task] * demos // thesis.DATASET_DEMOS[task]
    return epochs * max(1, windows // batch)


def thesis_model_steps(task: str, demos: int | None = None) -> int:
    """Steps of a thesis model of ``task``: section 9.1's (every demonstration; ``demos``
    None or the 9.1 count) or 9.2's (fewer demonstrations, its epochs)."""
    full = thesis.TRAIN_DEMOS_SANITY[task]
    if demos is None or demos >= full:
        return thesis_cell_steps(task, full, thesis.EPOCHS_SANITY[task])
    return thesis_cell_steps(task, demos, thesis.EPOCHS_SAMPLE_EFFICIENCY[task])


def thesis_steps() -> dict[str, int]:
    """Optimiser steps of the whole thesis preset per policy kind, and ``total``: 9.1's five
    seeds per (task, policy), 9.2's three per K below 1 000 (its 1 000-demo models and
    9.3's ``lift`` models are 9.1's)."""
    per_kind = 0
    for task in thesis.SANITY_TASKS:
        per_kind += 5 * thesis_model_steps(task)
    for task in thesis.SAMPLE_EFFICIENCY_TASKS:
        per_kind += sum(3 * thesis_model_steps(task, k)
                        for k in thesis.SAMPLE_EFFICIENCY_DEMOS if k < 1000)
    per = dict.fromkeys(thesis.POLICIES, per_kind)
    return per | {"total": sum(per.values())}


def step_ratio(task: str, steps: int, demos: int | None = None) -> float:
    """Thesis steps over a kinbi model's ``steps`` for the same cell (``demos``: its K)."""
    return thesis_model_steps(task, demos) / max(1, steps)
