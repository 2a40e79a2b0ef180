"""PoseTracker: PoseTargets in, actuator commands out, at every 500 Hz physics substep.

A tracker owns one backend (``osc`` or ``ik``) and one gripper controller per arm. Once per
control step (20 Hz) :meth:`PoseTracker.set_targets` validates and stores the targets and
advances the rate-limited gripper commands; at every substep :meth:`PoseTracker.apply`
writes the arm torques into ``data.ctrl``. :meth:`PoseTracker.step` does one whole control
step: targets, then ``n_substeps`` × (apply, ``mj_step``).
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

from kinbi.errors import UnknownNameError
from kinbi.ik.backend import IKResidual, TrackerBackend
from kinbi.ik.gripper import GripperController
from kinbi.ik.targets import PoseTargets
from kinbi.robots.binding import RigBinding
from kinbi.robots.rig import SIDES, RigKinematics
from kinbi.sim.lie import pose_error
from kinbi.sim.timing import SUBSTEPS


class TrackResult(NamedTuple):
    """Outcome of one control step.

    Attributes:
        position_error: per arm |p_des − p| at the end of the step [m], shape (2,).
        rotation_error: per arm geodesic angle to the target at the end [rad], shape (2,).
        gripper_command: per arm rate-limited gripper command in [-1, 1], shape (2,).
        ik: the IK residual for the ``ik`` backend, ``None`` for ``osc``.
    """

    position_error: np.ndarray
    rotation_error: np.ndarray
    gripper_command: np.ndarray
    ik: IKResidual | None


def make_backend(name: str, kin: RigKinematics) -> TrackerBackend:
    """Build a backend with its default settings by name: ``osc`` or ``ik``.

    For other settings construct ``OperationalSpaceController(kin, OSCConfig(...))`` or
    ``DiffIKBackend(kin, DiffIKConfig(...))`` and pass the instance to the tracker.
    """
    if name == "osc":
        from kinbi.ik.osc import OperationalSpaceController

        return OperationalSpaceController(kin)
    if name == "ik":
        from kinbi.ik.diffik import DiffIKBackend

        return DiffIKBackend(kin)
    raise UnknownNameError("tracker backend", name, BACKENDS)


BACKENDS = ("osc", "ik")


class PoseTracker:
    """Tracks PoseTargets with one backend on a compiled MuJoCo model that holds the rig.

    Attributes:
        kin: the rig's Pinocchio side.
        binding: index maps between MuJoCo and Pinocchio.
        backend: the ``osc`` or ``ik`` backend.
        grippers: per side, the gripper controller (``None`` for an arm without gripper).
    """

    def __init__(self, model: mujoco.MjModel, kin: RigKinematics,
                 backend: str | TrackerBackend = "osc"):
        self.model = model
        self.kin = kin
        self.binding = RigBinding(model, kin)
        self.backend = (backend if isinstance(backend, TrackerBackend)
                        else make_backend(backend, kin))
        self.grippers = {s: GripperController(kin.arms[s].spec) if kin.arms[s].spec.has_gripper
                         else None for s in SIDES}
        self.targets: PoseTargets | None = None
        self._p = np.zeros((2, 3))
        self._R = np.tile(np.eye(3), (2, 1, 1))
        self._last_ik: IKResidual | None = None

    def reset(self, data: mujoco.MjData, gripper: float | dict[str, float] = -1.0) -> None:
        """Reset the backend and grippers to the state in ``data``; hold the current poses.

        ``gripper``: the initial gripper command, for both arms or per side.
        """
        commands = gripper if isinstance(gripper, dict) else {s: gripper for s in SIDES}
        q = self.binding.q(data)
        self.backend.reset(q)
        for side, g in self.grippers.items():
            if g is not None:
                g.reset(commands[side])
                data.ctrl[self.binding.gripper_ctrl[side]] = g.joint_target()
        self.set_targets(PoseTargets.hold(self.kin.tcp_poses(q), commands), data)

    def get_state(self) -> np.ndarray:
        """Gripper commands (2,) then the backend's state: what a stored episode needs."""
        grip = [g.command if g is not None else 0.0 for g in self.grippers.values()]
        return np.concatenate([grip, self.backend.get_state()])

    def set_state(self, state: np.ndarray) -> None:
        for i, g in enumerate(self.grippers.values()):
            if g is not None:
                g.command = float(state[i])
        self.backend.set_state(np.asarray(state[2:], dtype=float))

    def set_targets(self, targets: PoseTargets, data: mujoco.MjData) -> IKResidual | None:
        """Set the targets for the next control step and advance the gripper commands."""
        if not isinstance(targets, PoseTargets):
            raise TypeError(f"targets must be PoseTargets, got {type(targets).__name__}")
        self.targets = targets
        for i, (side, target) in enumerate(((SIDES[0], targets.left), (SIDES[1], targets.right))):
            self._p[i] = target.T_world_tcp.translation
            self._R[i] = target.T_world_tcp.rotation
            g = self.grippers[side]
            if g is not None:
                data.ctrl[self.binding.gripper_ctrl[side]] = g.update(target.gripper)
        b = self.binding
        self._last_ik = self.backend.set_targets(self._p, self._R, b.q(data), b.v(data))
        return self._last_ik

    def apply(self, data: mujoco.MjData) -> None:
        """Write arm torques for the current state into ``data.ctrl`` (one substep)."""
        b = self.binding
        data.ctrl[b.arm_ctrl_all] = self.backend.torques(data.qpos[b.qpos_sel],
                                                         data.qvel[b.qvel_sel])

    def step(self, data: mujoco.MjData, targets: PoseTargets,
             n_substeps: int = SUBSTEPS) -> TrackResult:
        """One control step: set ``targets``, then ``n_substeps`` × (apply, mj_step)."""
        ik = self.set_targets(targets, data)
        model, apply = self.model, self.apply
        for _ in range(n_substeps):
            apply(data)
            mujoco.mj_step(model, data)
        return self.result(data, ik)

    def result(self, data: mujoco.MjData, ik: IKResidual | None = None) -> TrackResult:
        """Tracking errors of the current state against the current targets."""
        assert self.targets is not None
        tcp = self.kin.tcp_poses(self.binding.q(data))
        errors = [pose_error(self.targets[s].T_world_tcp, tcp[s]) for s in SIDES]
        pos, rot = np.array([e[0] for e in errors]), np.array([e[1] for e in errors])
        grip = np.array([g.command if g is not None else 0.0 for g in self.grippers.values()])
        return TrackResult(pos, rot, grip, ik if ik is not None else self._last_ik)
