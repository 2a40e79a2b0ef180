"""The thesis's measured numbers (appendix B table B.1, appendix C tables C.1-C.3).

Every success rate is a triple :class:`Rate` (mean, min, max) over the thesis's three
evaluated models per cell, each rolled out 100 times (300 rollouts per mean). Names are
kinbi's: tasks ``lift``, ``handover_simple`` (the thesis's "Handover" column, its
*simple-handover* task), ``place_ball``, ``pick_place``, ``hinged_bin``, ``quad_insert``,
``transport``; policies ``dp``, ``fm``, ``noipa``, ``actionflow`` (the thesis's AF).

Table C.1 (sanity check): 5 seeds per model, the 3 best checkpoints evaluated. Table C.2
(sample efficiency): 3 seeds per model; its 1 000-demonstration column repeats C.1. Table
C.3 (invariance): the ``lift`` models of C.1 evaluated on ``lift`` and ``lift_rotated``.
"""

from __future__ import annotations

from typing import NamedTuple


class Rate(NamedTuple):
    """A success rate over seeds: mean, smallest and largest single-model rate in [0, 1]."""

    mean: float
    min: float
    max: float


def _r(mean: float, top: float, bottom: float) -> Rate:
    """The thesis writes mean with max above min; keep that order when reading it off."""
    return Rate(mean, bottom, top)


POLICIES = ("dp", "fm", "noipa", "actionflow")
"""The thesis's row order."""

SANITY_TASKS = ("lift", "handover_simple", "place_ball", "pick_place", "hinged_bin",
                "quad_insert", "transport")
"""Section 9.1's tasks in the thesis's column order (peg_in_hole is left out: no grippers)."""

SAMPLE_EFFICIENCY_TASKS = ("pick_place", "hinged_bin", "quad_insert")
SAMPLE_EFFICIENCY_DEMOS = (1, 4, 16, 64, 256, 1000)

DATASET_DEMOS = dict.fromkeys(SANITY_TASKS, 1000)
"""Table B.1 top: demonstrations per collected dataset."""

DATASET_STEPS = {"lift": 78_467, "handover_simple": 102_787, "place_ball": 182_060,
                 "pick_place": 221_570, "hinged_bin": 317_030, "quad_insert": 227_868,
                 "transport": 226_645}
"""Table B.1 top: action steps in each 1 000-demonstration dataset."""

TRAIN_DEMOS_SANITY = dict(DATASET_DEMOS, transport=500)
"""Section 9.1 trains on every demonstration, except ``transport`` (long horizon): 500."""

EPOCHS_SANITY = {"lift": 400, "handover_simple": 600, "place_ball": 600, "pick_place": 1000,
                 "hinged_bin": 2500, "quad_insert": 2000, "transport": 3000}
"""Table B.1 bottom: training epochs of section 9.1 (and of 9.3, which reuses the lift models)."""

EPOCHS_SAMPLE_EFFICIENCY = {"pick_place": 1500, "hinged_bin": 2500, "quad_insert": 2500}
"""Table B.1 bottom: training epochs of section 9.2 (fewer than 1 000 demonstrations)."""

SANITY: dict[str, dict[str, Rate]] = {
    "lift": {"dp": _r(0.99, 1.00, 0.98), "fm": _r(1.00, 1.00, 1.00),
             "noipa": _r(1.00, 1.00, 0.99), "actionflow": _r(0.98, 1.00, 0.94)},
    "handover_simple": {"dp": _r(0.97, 0.99, 0.95), "fm": _r(0.92, 0.98, 0.84),
                        "noipa": _r(0.97, 1.00, 0.90), "actionflow": _r(1.00, 1.00, 1.00)},
    "place_ball": {"dp": _r(0.99, 1.00, 0.98), "fm": _r(0.96, 0.97, 0.95),
                   "noipa": _r(0.98, 0.99, 0.98), "actionflow": _r(0.99, 1.00, 0.98)},
    "pick_place": {"dp": _r(0.90, 0.93, 0.86), "fm": _r(0.92, 0.94, 0.89),
                   "noipa": _r(0.98, 0.99, 0.98), "actionflow": _r(0.99, 1.00, 0.97)},
    "hinged_bin": {"dp": _r(0.78, 0.87, 0.73), "fm": _r(0.65, 0.81, 0.56),
                   "noipa": _r(0.86, 0.91, 0.81), "actionflow": _r(0.81, 0.86, 0.76)},
    "quad_insert": {"dp": _r(0.33, 0.46, 0.24), "fm": _r(0.39, 0.48, 0.27),
                    "noipa": _r(0.72, 0.76, 0.68), "actionflow": _r(0.68, 0.71, 0.61)},
    "transport": {"dp": _r(0.27, 0.29, 0.24), "fm": _r(0.21, 0.24, 0.19),
                  "noipa": _r(0.95, 0.97, 0.93), "actionflow": _r(0.88, 0.96, 0.79)},
}
"""Table C.1: success rate per task and policy, trained on 1 000 demos (transport: 500)."""

SAMPLE_EFFICIENCY: dict[str, dict[str, dict[int, Rate]]] = {
    "pick_place": {
        "dp": {1: _r(0.00, 0.00, 0.00), 4: _r(0.00, 0.01, 0.00), 16: _r(0.00, 0.00, 0.00),
               64: _r(0.05, 0.06, 0.04), 256: _r(0.31, 0.38, 0.25),
               1000: _r(0.90, 0.93, 0.86)},
        "fm": {1: _r(0.00, 0.00, 0.00), 4: _r(0.00, 0.01, 0.00), 16: _r(0.01, 0.01, 0.00),
               64: _r(0.14, 0.18, 0.11), 256: _r(0.61, 0.65, 0.57),
               1000: _r(0.92, 0.94, 0.89)},
        "noipa": {1: _r(0.00, 0.00, 0.00), 4: _r(0.01, 0.02, 0.00), 16: _r(0.13, 0.17, 0.06),
                  64: _r(0.66, 0.86, 0.51), 256: _r(0.98, 0.99, 0.96),
                  1000: _r(0.98, 0.99, 0.98)},
        "actionflow": {1: _r(0.00, 0.00, 0.00), 4: _r(0.00, 0.00, 0.00),
                       16: _r(0.09, 0.17, 0.03), 64: _r(0.49, 0.63, 0.41),
                       256: _r(0.92, 0.97, 0.87), 1000: _r(0.99, 1.00, 0.97)},
    },
    "hinged_bin": {
        "dp": {1: _r(0.00, 0.00, 0.00), 4: _r(0.00, 0.00, 0.00), 16: _r(0.09, 0.15, 0.02),
               64: _r(0.48, 0.57, 0.33), 256: _r(0.63, 0.70, 0.54),
               1000: _r(0.78, 0.87, 0.73)},
        "fm": {1: _r(0.00, 0.00, 0.00), 4: _r(0.01, 0.01, 0.00), 16: _r(0.19, 0.23, 0.13),
               64: _r(0.51, 0.54, 0.45), 256: _r(0.57, 0.60, 0.53),
               1000: _r(0.65, 0.81, 0.56)},
        "noipa": {1: _r(0.00, 0.00, 0.00), 4: _r(0.03, 0.06, 0.01), 16: _r(0.37, 0.44, 0.27),
                  64: _r(0.68, 0.73, 0.64), 256: _r(0.74, 0.77, 0.67),
                  1000: _r(0.86, 0.91, 0.81)},
        "actionflow": {1: _r(0.00, 0.01, 0.00), 4: _r(0.00, 0.01, 0.00),
                       16: _r(0.20, 0.25, 0.12), 64: _r(0.64, 0.71, 0.56),
                       256: _r(0.68, 0.79, 0.62), 1000: _r(0.81, 0.86, 0.76)},
    },
    "quad_insert": {
        "dp": {1: _r(0.00, 0.00, 0.00), 4: _r(0.00, 0.00, 0.00), 16: _r(0.00, 0.00, 0.00),
               64: _r(0.04, 0.07, 0.00), 256: _r(0.13, 0.19, 0.10),
               1000: _r(0.33, 0.46, 0.24)},
        "fm": {1: _r(0.00, 0.00, 0.00), 4: _r(0.00, 0.00, 0.00), 16: _r(0.00, 0.01, 0.00),
               64: _r(0.03, 0.05, 0.02), 256: _r(0.17, 0.19, 0.15),
               1000: _r(0.39, 0.48, 0.27)},
        "noipa": {1: _r(0.00, 0.00, 0.00), 4: _r(0.00, 0.00, 0.00), 16: _r(0.16, 0.19, 0.14),
                  64: _r(0.68, 0.84, 0.52), 256: _r(0.73, 0.75, 0.72),
                  1000: _r(0.72, 0.76, 0.68)},
        "actionflow": {1: _r(0.00, 0.00, 0.00), 4: _r(0.01, 0.03, 0.00),
                       16: _r(0.32, 0.38, 0.25), 64: _r(0.60, 0.73, 0.51),
                       256: _r(0.61, 0.74, 0.47), 1000: _r(0.68, 0.71, 0.61)},
    },
}
"""Table C.2: success rate per task, policy and number of training demonstrations K."""

INVARIANCE: dict[str, dict[str, Rate]] = {
    "lift": {"dp": _r(0.99, 1.00, 0.98), "fm": _r(1.00, 1.00, 1.00),
             "noipa": _r(1.00, 1.00, 0.99), "actionflow": _r(0.98, 1.00, 0.94)},
    "lift_rotated": {"dp": _r(0.01, 0.01, 0.00), "fm": _r(0.00, 0.00, 0.00),
                     "noipa": _r(0.22, 0.32, 0.05), "actionflow": _r(0.99, 1.00, 0.98)},
}
"""Table C.3: lift models evaluated on the training setup and on the rotated one."""


def thesis_rate(study: str, task: str, policy: str, demos: int | None = None,
                setup: str | None = None) -> Rate | None:
    """The thesis's figure for one cell of a study, or ``None`` where it measured none.

    ``sanity``: by task and policy (``demos`` ignored: the thesis trained on its full
    datasets). ``sample_efficiency``: by task, policy and ``demos``. ``invariance``: by
    policy and evaluation ``setup`` (``lift`` or ``lift_rotated``; other transforms: none).
    """
    if study == "sanity":
        return SANITY.get(task, {}).get(policy)
    if study == "sample_efficiency":
        return SAMPLE_EFFICIENCY.get(task, {}).get(policy, {}).get(demos) \
            if demos is not None else None
    if study == "invariance":
        return INVARIANCE.get(setup or "", {}).get(policy) if task == "lift" else None
    return None
