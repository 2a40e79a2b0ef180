"""The training recipes the ``recipe`` study compares (:mod:`kinbi.experiments.recipe`)
and the ``budget`` preset trains with (:data:`kinbi.experiments.presets.BUDGET_RECIPES`):
each a change to :data:`BASE_TRAIN` or to the policy's config."""

from __future__ import annotations

from dataclasses import dataclass

from kinbi.errors import UnknownNameError
from kinbi.experiments.compute import budget_steps
from kinbi.experiments.plan import Cell, TrainSettings
from kinbi.learn.policies.config import SHARED_FIELDS
from kinbi.learn.policies.registry import policy_kind

BASE_TRAIN = TrainSettings(batch_size=128, lr=5e-4, warmup_epochs=5)
"""The ``cpu`` preset's optimisation with the EMA's warm-up: every variant's starting point."""


@dataclass(frozen=True)
class Variant:
    """One recipe: :class:`~kinbi.experiments.plan.TrainSettings` fields (``train``) and
    :class:`~kinbi.learn.policies.base.PolicyConfig` fields (``policy``) that differ from
    ``base``. It is made only for the policies that read every one of its ``policy``
    fields (:meth:`applies_to`)."""

    name: str
    train: tuple[tuple[str, int | float], ...] = ()
    policy: tuple[tuple[str, int | str], ...] = ()

    def applies_to(self, policy: str) -> bool:
        """Whether the kind ``policy`` reads all of this variant's PolicyConfig fields (the
        shared ones and its registry entry's ``options``: ``obs_frames`` only DP and FM)."""
        read = set(SHARED_FIELDS) | set(policy_kind(policy).options)
        return all(k in read for k, _ in self.policy)

    def batch(self, base: TrainSettings) -> int:
        return int(dict(self.train).get("batch_size", base.batch_size))

    def pred_horizon(self) -> int:
        return int(dict(self.policy).get("pred_horizon", 8))

    def cell(self, task: str, policy: str, demos: int, seed: int, seconds: float,
             base: TrainSettings) -> Cell:
        """``policy`` on ``task`` with this recipe on top of ``base``, for ``seconds`` of
        one core: its steps from the measured cost of one at this recipe's batch and T_p
        (compiled where ``base`` compiles)."""
        steps = budget_steps(policy, self.pred_horizon(), self.batch(base), seconds,
                             base.compile)
        return Cell(task, policy, demos, seed, step_budget=steps, variant=self.policy,
                    train=self.train)


VARIANTS = (
    Variant("base"),
    Variant("ema0", train=(("ema_power", 0.0),)),
    Variant("b32", train=(("batch_size", 32),)),
    Variant("b64", train=(("batch_size", 64),)),
    Variant("b32_lr2.5e-4", train=(("batch_size", 32), ("lr", 2.5e-4))),
    Variant("lr1e-3", train=(("lr", 1e-3),)),
    Variant("nowarmup", train=(("warmup_epochs", 0),)),
    Variant("ta4", policy=(("action_horizon", 4),)),
    Variant("ta8", policy=(("action_horizon", 8), ("pred_horizon", 16))),
    Variant("tcpobs", policy=(("obs_frames", "tcp"),)),
)

LONG_VARIANTS = tuple(v for v in VARIANTS if v.name in ("base", "b32", "lr1e-3", "ta4",
                                                         "tcpobs"))
"""The variants compared on the long task: the base, the two optimisation changes and the
execution horizon that the short tasks left open, and the TCP-frame observations."""


def variant(name: str) -> Variant:
    """The recipe of :data:`VARIANTS` named ``name`` (UnknownNameError listing them)."""
    for v in VARIANTS:
        if v.name == name:
            return v
    raise UnknownNameError("recipe", name, [v.name for v in VARIANTS])
