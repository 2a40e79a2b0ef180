"""The study registry: ``sanity``, ``sample_efficiency``, ``invariance``, ``transfer``,
``transfer_ik``, ``recipe``.

A :class:`Study` pairs a plan builder (preset -> :class:`~kinbi.experiments.plan.Plan`) with
its figure. Adding a study is one module with a ``plan`` function and one entry here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import kinbi.experiments.figures as figures
import kinbi.experiments.invariance as invariance
import kinbi.experiments.recipe as recipe
import kinbi.experiments.sample_efficiency as sample_efficiency
import kinbi.experiments.sanity as sanity
import kinbi.experiments.transfer as transfer
from kinbi.errors import UnknownNameError
from kinbi.experiments.plan import EvalSetup, Plan


@dataclass(frozen=True)
class Study:
    """A named study: ``plan(preset, transforms)`` and ``figure(rows, path, title)``;
    ``transforms``: whether extra evaluation transforms apply (``--transform``)."""

    name: str
    section: str
    plan: Callable[[str, tuple[EvalSetup, ...]], Plan]
    figure: Callable[[list[dict], Path, str], Path]
    transforms: bool = False


STUDIES: dict[str, Study] = {
    "sanity": Study("sanity", "9.1", sanity.plan, figures.sanity_figure),
    "sample_efficiency": Study("sample_efficiency", "9.2", sample_efficiency.plan,
                               figures.sample_efficiency_figure),
    "invariance": Study("invariance", "9.3", invariance.plan, figures.invariance_figure,
                        transforms=True),
    "transfer": Study("transfer", "", transfer.plan, figures.transfer_figure),
    "transfer_ik": Study("transfer_ik", "", transfer.plan_ik, figures.transfer_figure),
    "recipe": Study("recipe", "", recipe.plan, figures.recipe_figure),
}


def get_study(name: str) -> Study:
    if name not in STUDIES:
        raise UnknownNameError("study", name, STUDIES)
    return STUDIES[name]
