"""Action modes: how an environment's action becomes PoseTargets for the tracker.

An :class:`ActionMode` owns everything about one way of acting: the layout of an action,
its bounds (the gymnasium space), its checks (typed :class:`~kinbi.errors.InvalidTargetError`
on a wrong shape, NaN or inf), its clipping and its limits. ``targets(action, tcp)`` is the
whole way to the actuator: it returns the PoseTargets the tracker follows and how many
entries of the action lay out of range.

* :class:`DeltaAction` (``delta``, thesis eq. 4.1/4.2, :func:`~kinbi.ik.targets.delta_to_targets`):
  per arm ``(Δp̃ (3), Δr̃ (3), g̃ (1))``, left then right, in [-1, 1]. The full layout has
  14 values; a task whose tools replace the grippers leaves ``g̃`` out (12 values) and its
  fingers stay closed (``g = +1``). Values outside [-1, 1] are clipped, and counted.
* :class:`PoseAction` (``pose``): :class:`~kinbi.ik.targets.PoseTargets` as a (2, 8) array
  (per arm position [m], wxyz quaternion, gripper) or as the object; with ``limits="thesis"``
  a target beyond one delta step's range is moved onto it (:func:`~kinbi.ik.targets.limit_targets`)
  and its out-of-range entries counted.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pinocchio as pin

from kinbi.errors import InvalidTargetError, UnknownNameError
from kinbi.ik.targets import (
    ACTION_DIM,
    ARM_ACTION_DIM,
    POSE_LIMITS,
    PoseTargets,
    delta_to_targets,
    limit_targets,
)
from kinbi.robots.rig import SIDES

GRIPPER_ENTRIES = tuple(i * ARM_ACTION_DIM + ARM_ACTION_DIM - 1 for i in range(len(SIDES)))
"""Indices of the gripper values ``g̃`` in a full (14-value) delta action: (6, 13)."""
POSE_ENTRIES = np.array([i for i in range(ACTION_DIM) if i not in GRIPPER_ENTRIES])
"""Indices of the position and rotation values (Δp̃, Δr̃) of both arms in a full delta
action: 0-5 and 7-12."""
CLOSED = 1.0
"""The gripper command of a task without grippers: the fingers stay closed."""
POSE_ARRAY_SHAPE = (2, 8)
"""A pose action as an array: per arm (left, right) position (3), wxyz quaternion (4),
gripper (1)."""
POSE_ARRAY_BOUND = np.r_[np.full(3, 2.0), np.full(4, 1.0), 1.0]
"""Bounds of one arm's row of a pose action's space: position within ±2 m of the world
origin, the quaternion's entries and the gripper within ±1."""


def as_floats(value, what: str) -> np.ndarray:
    """``value`` as a float64 array, else InvalidTargetError naming ``what`` (a string, None,
    a ragged list: numpy's own ValueError / TypeError would not say what was wrong)."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidTargetError(f"{what} must be an array of numbers, got "
                                 f"{type(value).__name__} ({exc})") from None


class ActionMode(abc.ABC):
    """One way of acting (see the module docstring)."""

    name: ClassVar[str]

    @property
    @abc.abstractmethod
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of an action, arrays of the action's shape (its gymnasium Box)."""

    @abc.abstractmethod
    def targets(self, action, tcp: dict[str, pin.SE3]) -> tuple[PoseTargets, int]:
        """The PoseTargets of ``action`` given the current TCP poses, and the number of its
        entries that were out of range (clipped or limited)."""


@dataclass(frozen=True)
class DeltaAction(ActionMode):
    """The thesis's delta action, with or without the gripper entries (module docstring).

    Attributes:
        grippers: the layout holds the two gripper values (14 values) or not (12).
    """

    grippers: bool = True
    name: ClassVar[str] = "delta"

    @classmethod
    def of_width(cls, width: int) -> DeltaAction:
        """The layout of ``width`` values: 14 with grippers, 12 without."""
        if width not in (ACTION_DIM, ACTION_DIM - len(GRIPPER_ENTRIES)):
            raise InvalidTargetError(f"a delta action has {ACTION_DIM} values (or "
                                     f"{ACTION_DIM - len(GRIPPER_ENTRIES)} without grippers), "
                                     f"got {width}")
        return cls(grippers=width == ACTION_DIM)

    @property
    def dim(self) -> int:
        """Length of an action: 14, or 12 without grippers."""
        return ACTION_DIM if self.grippers else ACTION_DIM - len(GRIPPER_ENTRIES)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.full(self.dim, -1.0), np.full(self.dim, 1.0)

    def check(self, action) -> np.ndarray:
        """``action`` as a float array of shape (dim,) with finite values."""
        a = as_floats(action, "delta action")
        if a.shape != (self.dim,):
            raise InvalidTargetError(f"delta action must have shape ({self.dim},), "
                                     f"got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise InvalidTargetError("delta action contains NaN or inf")
        return a

    def full(self, action: np.ndarray) -> np.ndarray:
        """The full 14-value action of one in this layout (closed fingers inserted)."""
        if self.grippers:
            return action
        at = [g - i for i, g in enumerate(GRIPPER_ENTRIES)]  # insert before these: 6, 12
        return np.insert(action, at, CLOSED)

    def reduce(self, full: np.ndarray) -> np.ndarray:
        """This layout's action of a full 14-value one (the gripper entries dropped if the
        layout has none)."""
        return full if self.grippers else np.delete(full, GRIPPER_ENTRIES)

    @staticmethod
    def clip(action: np.ndarray) -> tuple[np.ndarray, int]:
        """``action`` clipped to [-1, 1], and the number of entries that lay outside."""
        return np.clip(action, -1.0, 1.0), int(np.count_nonzero(np.abs(action) > 1.0))

    def targets(self, action, tcp):
        a, clipped = self.clip(self.full(self.check(action)))
        return delta_to_targets(a, tcp), clipped

    def chained(self, actions: np.ndarray, tcp: dict[str, pin.SE3]) -> list[PoseTargets]:
        """PoseTargets of a chunk of actions (T, dim) in [-1, 1], each applied to the
        previous one's targets from the TCP poses ``tcp`` on (perfect tracking assumed)."""
        out = []
        for a in actions:
            targets = delta_to_targets(self.full(a), tcp)
            out.append(targets)
            tcp = {s: targets[s].T_world_tcp for s in SIDES}
        return out


@dataclass(frozen=True)
class PoseAction(ActionMode):
    """Absolute TCP targets, optionally limited to one delta step's range (module docstring).

    Attributes:
        limits: ``none`` (a target anywhere) or ``thesis`` (moved into the delta action's
            ±5 cm / ±0.5 rad range around the TCP along the geodesic).
    """

    limits: str = "none"
    name: ClassVar[str] = "pose"

    def __post_init__(self) -> None:
        if self.limits not in POSE_LIMITS:
            raise UnknownNameError("pose limits", self.limits, POSE_LIMITS)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        low = np.tile(-POSE_ARRAY_BOUND, (POSE_ARRAY_SHAPE[0], 1))
        return low, -low

    @staticmethod
    def check(action) -> PoseTargets:
        """``action`` as PoseTargets (a (2, 8) array is checked and its quaternions
        normalised)."""
        if isinstance(action, PoseTargets):
            return action
        return PoseTargets.from_array(as_floats(action, "pose action"))

    def targets(self, action, tcp):
        targets = self.check(action)
        if self.limits == "thesis":
            return limit_targets(targets, tcp)
        return targets, 0


ACTION_MODES = (DeltaAction.name, PoseAction.name)
"""The names of the action modes (``TaskConfig.action_mode``)."""


def make_action_mode(name: str, *, grippers: bool = True,
                     pose_limits: str = "none") -> ActionMode:
    """The action mode ``name`` of a task with or without ``grippers``; ``pose_limits``
    applies to the ``pose`` mode."""
    if name == DeltaAction.name:
        return DeltaAction(grippers)
    if name == PoseAction.name:
        return PoseAction(pose_limits)
    raise UnknownNameError("action mode", name, ACTION_MODES)
