"""What the thesis's protocol costs in optimiser steps, and how far a kinbi model is from it.

A thesis model trains ``epochs`` passes over its windows at batch 128 (appendix B): its
optimiser steps are epochs x ⌊windows / 128⌋, with the windows of K demonstrations taken
as K / 1 000 of table B.1's action steps of the 1 000-demonstration dataset (every action
step starts one window). ``lift``: 400 x ⌊78 467 / 128⌋ = 245 200 steps.
"""

from __future__ import annotations

import kinbi.experiments.thesis_results as thesis

THESIS_BATCH = 128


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
    """Optimiser steps of the whole thesis preset (sections 9.1-9.3: every seed of every
    model, each trained once: 9.2's 1 000-demo models and 9.3's are 9.1's) per policy kind,
    and ``total``."""
    from kinbi.experiments.studies import get_study

    cells = set()
    for study in ("sanity", "sample_efficiency", "invariance"):
        cells.update(get_study(study).plan("thesis", ()).cells)
    per: dict[str, int] = {}
    for c in cells:
        per[c.policy] = per.get(c.policy, 0) + thesis_cell_steps(c.task, c.demos, c.epochs)
    return per | {"total": sum(per.values())}


def step_ratio(task: str, steps: int, demos: int | None = None) -> float:
    """Thesis steps over a kinbi model's ``steps`` for the same cell (``demos``: its K)."""
    return thesis_model_steps(task, demos) / max(1, steps)
