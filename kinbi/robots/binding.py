"""Index maps between a compiled MuJoCo model that holds a rig and its Pinocchio model.

Pinocchio orders the two-arm configuration as in :class:`~kinbi.robots.rig.RigKinematics`;
MuJoCo's ``qpos`` may hold more (task objects with free joints). :class:`RigBinding` finds,
by joint name, where each Pinocchio coordinate lives in ``qpos``/``qvel`` and which actuator
drives each arm joint, so that one fancy index moves a whole configuration across.
"""

from __future__ import annotations

import mujoco
import numpy as np

from kinbi.errors import KinbiError
from kinbi.robots.loader import GRIPPER_ACTUATOR
from kinbi.robots.rig import SIDES, RigKinematics
from kinbi.robots.spec import TCP_FRAME


class BindingError(KinbiError):
    """The MuJoCo model does not contain the rig's joints, actuators or sites."""


def _id(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, obj, name)
    if i < 0:
        kind = obj.name.removeprefix("mjOBJ_").lower()
        raise BindingError(f"MuJoCo model has no {kind} {name!r}")
    return i


def _as_slice(index: np.ndarray) -> slice | np.ndarray:
    """``index`` as a slice when it is a contiguous ascending range (a cheaper view)."""
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index


class RigBinding:
    """Where the rig's coordinates, actuators and TCP sites sit in a MuJoCo model.

    Attributes:
        qpos_idx: MuJoCo ``qpos`` address of each Pinocchio coordinate, shape (nq,).
        qvel_idx: MuJoCo ``qvel`` address of each Pinocchio velocity, shape (nv,).
        arm_ctrl: per side, actuator ids of the arm joints, shape (n_arm,).
        arm_ctrl_all: both sides' arm actuators, left then right, shape (n_left + n_right,).
        gripper_ctrl: per side, the gripper actuator id (-1 if the arm has none).
        tcp_site: per side, the TCP site id.
        qpos_sel, qvel_sel: ``qpos_idx``/``qvel_idx`` as a slice where contiguous; indexing
            with a slice gives a view into MuJoCo's memory (hot path only: it changes
            with the next ``mj_step``).
    """

    def __init__(self, model: mujoco.MjModel, kin: RigKinematics):
        pm = kin.model
        self.qpos_idx = np.zeros(pm.nq, dtype=np.int64)
        self.qvel_idx = np.zeros(pm.nv, dtype=np.int64)
        for j in range(1, pm.njoints):
            mj_joint = _id(model, mujoco.mjtObj.mjOBJ_JOINT, pm.names[j])
            joint = pm.joints[j]
            if joint.nq != 1 or joint.nv != 1:
                raise BindingError(f"joint {pm.names[j]!r} is not a 1-DoF joint")
            self.qpos_idx[joint.idx_q] = model.jnt_qposadr[mj_joint]
            self.qvel_idx[joint.idx_v] = model.jnt_dofadr[mj_joint]
        self.arm_ctrl: dict[str, np.ndarray] = {}
        self.gripper_ctrl: dict[str, int] = {}
        self.tcp_site: dict[str, int] = {}
        for side in SIDES:
            spec = kin.arms[side].spec
            self.arm_ctrl[side] = np.array(
                [_id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{side}/{n}") for n in spec.arm_joints],
                dtype=np.int64)
            self.gripper_ctrl[side] = (
                _id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{side}/{GRIPPER_ACTUATOR}")
                if spec.has_gripper else -1)
            self.tcp_site[side] = _id(model, mujoco.mjtObj.mjOBJ_SITE, f"{side}/{TCP_FRAME}")
        self.arm_ctrl_all = np.concatenate([self.arm_ctrl[s] for s in SIDES])
        self.qpos_sel = _as_slice(self.qpos_idx)
        self.qvel_sel = _as_slice(self.qvel_idx)

    def q(self, data: mujoco.MjData) -> np.ndarray:
        """Pinocchio configuration read from MuJoCo, shape (nq,)."""
        return data.qpos[self.qpos_idx]

    def v(self, data: mujoco.MjData) -> np.ndarray:
        """Pinocchio velocity read from MuJoCo, shape (nv,)."""
        return data.qvel[self.qvel_idx]

    def set_q(self, data: mujoco.MjData, q: np.ndarray, v: np.ndarray | None = None) -> None:
        """Write a Pinocchio configuration (and velocity, default zero) into MuJoCo."""
        data.qpos[self.qpos_idx] = q
        data.qvel[self.qvel_idx] = 0.0 if v is None else v
