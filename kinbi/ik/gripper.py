"""Gripper control (thesis section 4.1.2 / 4.2.2).

The command g ∈ [-1, 1] (-1 open, +1 closed) moves at most ±0.2 per control step; the
rate-limited command c maps linearly onto the actuated finger joint,

    q_des = q_open + (c + 1) / 2 · (q_closed − q_open),

which MuJoCo's position actuator tracks with τ = kp (q_des − q) − kv q̇ (kp = 1000).
"""

from __future__ import annotations

import math

import numpy as np

from kinbi.errors import InvalidTargetError
from kinbi.robots.spec import ArmSpec

GRIPPER_RATE = 0.2
"""Largest change of the gripper command per control step."""


class GripperController:
    """Rate-limited gripper command of one arm.

    Attributes:
        command: the current rate-limited command c in [-1, 1].
    """

    def __init__(self, spec: ArmSpec, command: float = -1.0, rate: float = GRIPPER_RATE):
        self.open = spec.gripper_open
        self.closed = spec.gripper_closed
        self.rate = rate
        self.command = float(np.clip(command, -1.0, 1.0))

    def reset(self, command: float = -1.0) -> None:
        self.command = float(np.clip(command, -1.0, 1.0))

    def update(self, target: float) -> float:
        """Move the command toward ``target`` by at most ``rate``; return the joint target."""
        target = float(target)
        if not math.isfinite(target):
            raise InvalidTargetError("gripper command is NaN or inf")
        step = min(max(target - self.command, -self.rate), self.rate)
        self.command = min(max(self.command + step, -1.0), 1.0)
        return self.joint_target()

    def joint_target(self) -> float:
        """q_des of the actuated finger joint for the current command [m or rad]."""
        return self.open + (self.command + 1.0) / 2.0 * (self.closed - self.open)

    def state(self, q_finger: float) -> float:
        """Normalised opening of a finger position: -1 fully open ... +1 fully closed."""
        return 2.0 * (q_finger - self.open) / (self.closed - self.open) - 1.0
