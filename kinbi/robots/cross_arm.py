"""The cross-arm set, read from the catalogue's notes (:class:`~kinbi.robots.spec.ArmNotes`).

The arm types (and mixed rigs) that every task is tested on (tests/tasks/test_other_arms.py)
and that the transfer study rolls policies trained on the Panda out on
(:mod:`kinbi.experiments.transfer`): every registered arm noted ``cross_arm``, by name, then
the mixed rigs of those noted ``mixed_rig_left``. The built-in catalogue gives ``ur5``,
``xarm7``, ``z1`` and ``panda+ur5``; an arm of a user's package joins by its own notes.
"""

from __future__ import annotations

from kinbi.robots.rig import ARM_PAIR, split_arms
from kinbi.robots.spec import ArmNotes, arm_notes, list_arms


def cross_arm_rigs() -> tuple[str, ...]:
    """Rig names of the cross-arm set: single arms first (sorted), then mixed rigs
    (``left+right``, sorted by their right arm)."""
    arms = [a for a in list_arms() if arm_notes(a).cross_arm]
    mixed = [f"{arm_notes(a).mixed_rig_left}{ARM_PAIR}{a}" for a in arms
             if arm_notes(a).mixed_rig_left is not None]
    return (*arms, *mixed)


def rig_notes(rig: str) -> ArmNotes:
    """The notes of rig ``rig``: its arm's for a single-arm rig (``z1``); none for a mixed
    rig (``panda+ur5``), whose experts were not tuned per task."""
    left, _ = split_arms(rig)  # a known arm, or two
    return ArmNotes() if ARM_PAIR in rig else arm_notes(left)
