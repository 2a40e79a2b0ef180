"""Top grasps of handles, shared by the waypoint experts of the handle tasks."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from kinbi.robots.rig import SIDES
from kinbi.tasks.expert import ArmWaypoint


def grasp_rotation(handle_dir: np.ndarray, R_current: np.ndarray) -> np.ndarray:
    """TCP rotation for a top grasp of a tab pointing along ``handle_dir`` (unit, horizontal).

    z (approach) points down, y (closing) is horizontal and perpendicular to the tab; of
    the two such rotations the one closer to ``R_current`` is returned.
    """
    z = np.array([0.0, 0.0, -1.0])
    y = np.cross(z, handle_dir)
    y /= np.linalg.norm(y)
    candidates = [np.column_stack([np.cross(s * y, z), s * y, z]) for s in (1.0, -1.0)]
    return min(candidates, key=lambda R: np.linalg.norm(pin.log3(R.T @ R_current)))


def handle_grasps(R_object: np.ndarray, handles: dict[str, np.ndarray],
                  tcp: dict[str, pin.SE3], outward: float = 0.0,
                  dz: float = 0.0) -> dict[str, pin.SE3]:
    """Per arm, a top grasp of its handle.

    The left arm's handle points along the object's +y axis, the right arm's along -y
    (the left arm stands at +y of the rig). The TCP goes ``outward`` [m] along the handle
    and ``dz`` [m] up from the handle point given.
    """
    grasps = {}
    for side, sign in zip(SIDES, (1.0, -1.0), strict=True):
        direction = R_object[:, 1] * sign
        direction[2] = 0.0
        direction /= np.linalg.norm(direction)
        p = handles[side] + outward * direction + np.array([0.0, 0.0, dz])
        grasps[side] = pin.SE3(grasp_rotation(direction, tcp[side].rotation), p)
    return grasps


def raised(grasps: dict[str, pin.SE3], dz: float, gripper: float) -> dict[str, ArmWaypoint]:
    """Both arms at their grasps raised by ``dz`` [m], gripper ``gripper`` (-1 or +1)."""
    return {s: ArmWaypoint(pin.SE3(T.rotation, T.translation + np.array([0.0, 0.0, dz])),
                           gripper) for s, T in grasps.items()}
