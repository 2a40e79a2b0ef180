"""Home configurations that put an arm's TCP where the Panda's is (:func:`matched_home`).

Episodes start from the home configuration; when every arm type's home puts its TCP at the
same world pose as the Panda's home (in the standard rig, after the arm's ``base_offset``),
an episode on any arm starts from the same TCP poses, and pose policies see the same start.
The solver is a damped least-squares IK on the arm's Pinocchio model within its joint
limits, run from a few starting configurations; the solution nearest the first start that
converges is returned (pass an elbow-up guess first to get an elbow-up home).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from kinbi.errors import KinbiError
from kinbi.robots.loader import build_arm_pinocchio
from kinbi.robots.spec import TCP_FRAME, ArmSpec, get_arm


class HomeNotFoundError(KinbiError):
    """No configuration within the joint limits reaches the requested TCP pose."""


def home_tcp(spec: ArmSpec | str, q: Sequence[float] | None = None) -> pin.SE3:
    """TCP pose in the arm's base frame at ``q`` (default: the spec's home; grippers open)."""
    spec = get_arm(spec)
    model = build_arm_pinocchio(spec)
    data = model.createData()
    full = _full_q(model, spec, spec.home if q is None else q)
    pin.framesForwardKinematics(model, data, full)
    return data.oMf[model.getFrameId(TCP_FRAME)].copy()


def _full_q(model: pin.Model, spec: ArmSpec, q_arm: Sequence[float]) -> np.ndarray:
    full = pin.neutral(model)
    for name, value in zip(spec.arm_joints, q_arm, strict=True):
        full[model.joints[model.getJointId(name)].idx_q] = value
    for name in spec.gripper_joints:
        full[model.joints[model.getJointId(name)].idx_q] = spec.gripper_open
    return full


def reference_tcp(spec: ArmSpec | str, reference: ArmSpec | str = "panda") -> pin.SE3:
    """The reference arm's home TCP pose expressed in ``spec``'s base frame, both standing
    at their standard rig positions (they differ by the two ``base_offset`` values)."""
    spec, reference = get_arm(spec), get_arm(reference)
    offset = np.asarray(reference.base_offset, float) - np.asarray(spec.base_offset, float)
    return pin.SE3(np.eye(3), offset) * home_tcp(reference)


def matched_home(spec: ArmSpec | str, target: pin.SE3 | None = None,
                 guesses: Sequence[Sequence[float]] = (), tries: int = 32, seed: int = 0,
                 tol: float = 1e-10) -> tuple[float, ...]:
    """Arm joint configuration whose TCP (base frame) is ``target`` (default:
    :func:`reference_tcp`), within the joint limits; raises :class:`HomeNotFoundError`."""
    spec = get_arm(spec)
    target = reference_tcp(spec) if target is None else target
    model = build_arm_pinocchio(spec)
    data = model.createData()
    frame = model.getFrameId(TCP_FRAME)
    idx = np.array([model.joints[model.getJointId(n)].idx_q for n in spec.arm_joints])
    lo = np.maximum(model.lowerPositionLimit[idx], -np.pi)
    hi = np.minimum(model.upperPositionLimit[idx], np.pi)
    rng = np.random.default_rng(seed)
    starts = [np.asarray(g, float) for g in guesses] or [np.asarray(spec.home, float)]
    starts += [rng.uniform(lo, hi) for _ in range(tries)]
    found = []
    for start in starts:
        q = np.clip(start, lo, hi)
        for _ in range(500):
            full = _full_q(model, spec, q)
            pin.framesForwardKinematics(model, data, full)
            err = pin.log6(data.oMf[frame].actInv(target)).vector  # local frame error
            if np.abs(err).max() < tol:
                break
            J = pin.computeFrameJacobian(model, data, full, frame, pin.LOCAL)[:, idx]
            dq = J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(6), err)
            q = np.clip(q + np.clip(dq, -0.2, 0.2), lo, hi)
        if np.abs(err).max() < 1e-8:
            found.append(q)
            if len(found) >= 1 and guesses:
                break
    if not found:
        raise HomeNotFoundError(f"arm {spec.name!r}: no configuration within the joint limits "
                                f"reaches the TCP pose {target.translation.round(3).tolist()}")
    anchor = starts[0]
    best = min(found, key=lambda q: float(np.linalg.norm(q - anchor)))
    return tuple(float(v) for v in best)
