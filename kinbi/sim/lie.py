"""SO(3) / SE(3) helpers on top of Pinocchio's exp and log maps.

Quaternions are **wxyz** everywhere in kinbi; Pinocchio's ``Quaternion.coeffs()`` is xyzw,
so conversions happen only here. Rotation vectors are axis-angle: ``w = θ·axis`` [rad].
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from kinbi.errors import InvalidTargetError

ROTATION_TOL = 1e-6
"""Largest |RᵀR − I| and |det R − 1| accepted for a rotation matrix."""


def quat_to_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit wxyz quaternion (4,); the quaternion is normalised."""
    q = np.asarray(quat_wxyz, dtype=float)
    if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
        raise InvalidTargetError(
            f"expected a finite non-zero wxyz quaternion of shape (4,), got {q}")
    q = q / np.linalg.norm(q)
    return pin.Quaternion(q[0], q[1], q[2], q[3]).toRotationMatrix()


def matrix_to_quat(rotation: np.ndarray) -> np.ndarray:
    """wxyz quaternion (4,) of a rotation matrix (3, 3), with w >= 0."""
    x, y, z, w = pin.Quaternion(np.asarray(rotation, dtype=float)).coeffs()
    q = np.array([w, x, y, z])
    return -q if w < 0 else q


def pose(pos: np.ndarray, quat_wxyz: np.ndarray) -> pin.SE3:
    """SE(3) from a position (3,) [m] and a wxyz quaternion (4,)."""
    p = np.asarray(pos, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise InvalidTargetError(f"expected a finite position of shape (3,), got {p}")
    return pin.SE3(quat_to_matrix(quat_wxyz), p)


def pose_to_vec(T: pin.SE3) -> np.ndarray:
    """(7,) = position (3,) and wxyz quaternion (4,) of an SE(3)."""
    return np.concatenate([T.translation, matrix_to_quat(T.rotation)])


def so3_exp(rotvec: np.ndarray) -> np.ndarray:
    """Exp: rotation vector (3,) -> rotation matrix (3, 3)."""
    return pin.exp3(np.asarray(rotvec, dtype=float))


def so3_log(rotation: np.ndarray) -> np.ndarray:
    """Log: rotation matrix (3, 3) -> rotation vector (3,) with angle in [0, π]."""
    return pin.log3(np.asarray(rotation, dtype=float))


def rotation_error(R_target: np.ndarray, R_current: np.ndarray) -> np.ndarray:
    """World-frame rotation vector Δr = Log(R_target · R_currentᵀ) (3,) (thesis eq. 6.1)."""
    return pin.log3(R_target @ R_current.T)


def angle_between(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle between two rotations [rad]."""
    return float(np.linalg.norm(pin.log3(R_a.T @ R_b)))


def pose_error(T_target: pin.SE3, T_current: pin.SE3) -> tuple[float, float]:
    """How far ``T_current`` is from ``T_target``: the distance between their origins [m]
    and the geodesic angle between their rotations [rad]."""
    return (float(np.linalg.norm(T_target.translation - T_current.translation)),
            angle_between(T_target.rotation, T_current.rotation))


def check_rotation(rotation: np.ndarray, what: str = "rotation") -> np.ndarray:
    """Return ``rotation`` as a (3, 3) float array or raise :class:`InvalidTargetError`."""
    R = np.asarray(rotation, dtype=float)
    if R.shape != (3, 3):
        raise InvalidTargetError(f"{what} must have shape (3, 3), got {R.shape}")
    if not np.all(np.isfinite(R)):
        raise InvalidTargetError(f"{what} contains NaN or inf")
    if np.abs(R.T @ R - np.eye(3)).max() > ROTATION_TOL or abs(np.linalg.det(R) - 1) > ROTATION_TOL:
        raise InvalidTargetError(f"{what} is not a rotation matrix (RᵀR ≠ I or det R ≠ 1)")
    return R


def check_pose(T: pin.SE3, what: str = "pose") -> pin.SE3:
    """Validate an SE(3) (finite translation, proper rotation); return it."""
    if not isinstance(T, pin.SE3):
        raise InvalidTargetError(f"{what} must be a pinocchio.SE3, got {type(T).__name__}")
    if not np.all(np.isfinite(T.translation)):
        raise InvalidTargetError(f"{what} translation contains NaN or inf")
    check_rotation(T.rotation, f"{what} rotation")
    return T


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniformly distributed rotation matrix (3, 3) drawn from ``rng``."""
    q = rng.normal(size=4)
    return quat_to_matrix(q)


def random_pose(rng: np.random.Generator, radius: float = 1.0) -> pin.SE3:
    """SE(3) with uniform rotation and translation uniform in [-radius, radius]^3 [m]."""
    return pin.SE3(random_rotation(rng), rng.uniform(-radius, radius, size=3))
