"""Smooth moving SE(3) targets around a pose, for demos, benchmarks and tracking tests."""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def figure_eight(T_center: pin.SE3, t: float, radius: float = 0.05, period: float = 4.0,
                 tilt: float = np.deg2rad(15.0)) -> pin.SE3:
    """Pose at time ``t`` [s] on a figure eight of ``radius`` [m] in the world x-y plane.

    The position is p(t) = c + r (sin ωt, sin 2ωt / 2, (1 − cos ωt) / 2) with ω = 2π / period;
    the orientation tilts about the world x and y axes by ``tilt`` · (sin ωt, cos ωt − 1, 0), so
    that p(0) and R(0) equal the centre pose.
    """
    w = 2.0 * np.pi / period
    offset = radius * np.array([np.sin(w * t), 0.5 * np.sin(2 * w * t), 0.5 * (1 - np.cos(w * t))])
    rotvec = tilt * np.array([np.sin(w * t), np.cos(w * t) - 1.0, 0.0])
    return pin.SE3(pin.exp3(rotvec) @ T_center.rotation, T_center.translation + offset)
