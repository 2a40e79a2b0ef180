"""PoseTargets, the one action interface, and the thesis's delta action.

PoseTargets give per arm a world-frame TCP target pose and a gripper command in [-1, 1]
(-1 open, +1 closed). The delta action (thesis eq. 4.1/4.2) gives per arm 7 values in
[-1, 1]:

    a = (Δp̃, Δr̃, g̃),   Δp = 0.05 m · Δp̃,   Δr = 0.5 rad · Δr̃,   g = g̃,

relative to the current TCP pose T = (p, R):

    p_target = p + Δp,   R_target = Exp(Δr) · R,

so that Δr = Log(R_target Rᵀ) as in the waypoint expert (eq. 6.1). The layout of a bimanual
delta action is ``[left (7), right (7)]``. The action modes an environment acts in (their
layouts, checks, clipping and limits) are :mod:`kinbi.ik.actions`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from kinbi.errors import InvalidTargetError
from kinbi.robots.rig import SIDES, check_side
from kinbi.sim.lie import check_pose, pose, pose_to_vec, rotation_error, so3_exp

DELTA_POS_SCALE = 0.05
"""Δp [m] per unit of delta action."""
DELTA_ROT_SCALE = 0.5
"""Δr [rad] per unit of delta action."""
ARM_ACTION_DIM = 7
ACTION_DIM = 2 * ARM_ACTION_DIM


@dataclass(frozen=True)
class ArmTarget:
    """One arm's target: TCP pose in the world and gripper command in [-1, 1]."""

    T_world_tcp: pin.SE3
    gripper: float = -1.0

    def __post_init__(self) -> None:
        check_pose(self.T_world_tcp, "target pose")
        g = float(self.gripper)
        if not np.isfinite(g) or not -1.0 <= g <= 1.0:
            raise InvalidTargetError(f"gripper command must be finite and in [-1, 1], got {g}")
        object.__setattr__(self, "gripper", g)


@dataclass(frozen=True)
class PoseTargets:
    """Targets for both arms (validated on construction)."""

    left: ArmTarget
    right: ArmTarget

    def __getitem__(self, side: str) -> ArmTarget:
        return getattr(self, check_side(side))

    def to_array(self) -> np.ndarray:
        """(2, 8): per arm (left, right) position (3), wxyz quaternion (4), gripper (1)."""
        return np.stack([np.append(pose_to_vec(self[s].T_world_tcp), self[s].gripper)
                         for s in SIDES])

    @classmethod
    def from_array(cls, array: np.ndarray) -> PoseTargets:
        """Inverse of :meth:`to_array`; the quaternions are normalised."""
        a = np.asarray(array, dtype=float)
        if a.shape != (2, 8):
            raise InvalidTargetError(f"pose-target array must have shape (2, 8), got {a.shape}")
        return cls(*(ArmTarget(pose(row[:3], row[3:7]), row[7]) for row in a))

    @classmethod
    def hold(cls, tcp: dict[str, pin.SE3], gripper: dict[str, float] | None = None) -> PoseTargets:
        """Targets equal to the given TCP poses (hold still)."""
        g = gripper or {}
        return cls(*(ArmTarget(pin.SE3(tcp[s]), g.get(s, -1.0)) for s in SIDES))


def check_delta_action(action: np.ndarray) -> np.ndarray:
    """Validate a bimanual delta action: shape (14,), finite. Returns it as float array."""
    a = np.asarray(action, dtype=float)
    if a.shape != (ACTION_DIM,):
        raise InvalidTargetError(f"delta action must have shape ({ACTION_DIM},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InvalidTargetError("delta action contains NaN or inf")
    return a


def delta_to_targets(action: np.ndarray, tcp: dict[str, pin.SE3]) -> PoseTargets:
    """Map a delta action (14,) in [-1, 1] to PoseTargets around the current TCP poses.

    Values outside [-1, 1] are rejected; clip first (the task layer clips and counts).
    """
    a = check_delta_action(action)
    if np.abs(a).max() > 1.0:
        raise InvalidTargetError("delta action values must lie in [-1, 1]; clip before mapping")
    out = []
    for i, side in enumerate(SIDES):
        ai = a[i * ARM_ACTION_DIM:(i + 1) * ARM_ACTION_DIM]
        out.append(ArmTarget(_stepped(tcp[side], ai), ai[6]))
    return PoseTargets(*out)


def _stepped(T: pin.SE3, a: np.ndarray) -> pin.SE3:
    """The pose one arm's delta ``a`` (its first 6 values Δp̃, Δr̃) leads to from ``T``:
    (p + 0.05 m · Δp̃, Exp(0.5 rad · Δr̃) · R)."""
    return pin.SE3(so3_exp(DELTA_ROT_SCALE * a[3:6]) @ T.rotation,
                   T.translation + DELTA_POS_SCALE * a[:3])


def targets_to_delta(targets: PoseTargets, tcp: dict[str, pin.SE3]) -> np.ndarray:
    """Delta action (14,) that :func:`delta_to_targets` maps back to ``targets``.

    Not clipped: a target farther than one step gives values outside [-1, 1].
    """
    out = np.empty(ACTION_DIM)
    for i, side in enumerate(SIDES):
        T, target = tcp[side], targets[side]
        s = slice(i * ARM_ACTION_DIM, (i + 1) * ARM_ACTION_DIM)
        out[s] = np.concatenate([
            (target.T_world_tcp.translation - T.translation) / DELTA_POS_SCALE,
            rotation_error(target.T_world_tcp.rotation, T.rotation) / DELTA_ROT_SCALE,
            [target.gripper],
        ])
    return out


POSE_LIMITS = ("none", "thesis")
"""What a pose action may ask of one control step: anything, or the thesis's delta-action
range (±5 cm per axis, ±0.5 rad per rotation-vector component; section 8.4.1 maps poses
to delta actions, eq. 4.1/4.2)."""


def limit_targets(targets: PoseTargets, tcp: dict[str, pin.SE3]) -> tuple[PoseTargets, int]:
    """``targets`` brought into the thesis's delta-action range around the TCP poses.

    Per arm, the step Δp = p_target − p and Δr = Log(R_target Rᵀ) is, where some entry
    exceeds its bound (|Δp_i| > 0.05 m, |Δr_i| > 0.5 rad), scaled down until its largest
    entry lies on the bound: the target moves along the straight line (position) and the
    geodesic (rotation) from the current pose onto the boundary of the range. Arms within
    the range keep their target unchanged, bit for bit. Returns the targets and the
    number of entries (of the 12 position and rotation values) that were out of range, as
    the delta action's clip count.
    """
    delta = targets_to_delta(targets, tcp)
    clipped = 0
    arms = []
    for i, side in enumerate(SIDES):
        a = delta[i * ARM_ACTION_DIM:(i + 1) * ARM_ACTION_DIM].copy()
        out = np.abs(a[:6]) > 1.0
        if not out.any():
            arms.append(targets[side])
            continue
        clipped += int(np.count_nonzero(out))
        for part in (slice(0, 3), slice(3, 6)):
            largest = np.abs(a[part]).max()
            if largest > 1.0:
                a[part] /= largest
        arms.append(ArmTarget(_stepped(tcp[side], a), targets[side].gripper))
    return PoseTargets(*arms), clipped
