"""Two arms, ``left`` and ``right``, mounted in the world: :class:`BimanualRig`.

Each arm has a base pose ``T_rig_base`` in the rig frame, and the whole rig sits at
``T_world_rig`` in the world (the global transform of the invariance studies), so

    T_world_base = T_world_rig · T_rig_base.

The rig assembles the MuJoCo scene with :meth:`mujoco.MjSpec.attach` (names prefixed
``left/`` and ``right/``) and builds the matching Pinocchio models (:class:`RigKinematics`):
one model per arm with its base placement, and one model of both arms for batched control.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.robots.loader import build_arm_mjspec, build_arm_pinocchio
from kinbi.robots.spec import TCP_FRAME, ArmSpec, get_arm

SIDES: tuple[str, str] = ("left", "right")


ARM_PAIR = "+"
"""Joins a mixed rig's arm names, left first: ``panda+ur5`` is a Panda left, a UR5 right."""


def split_arms(name: str) -> tuple[str, str]:
    """``(left, right)`` arm names of ``name`` (``panda`` or ``panda+ur5``)."""
    parts = name.split(ARM_PAIR)
    if len(parts) == 1:
        return name, name
    if len(parts) != 2 or not all(parts):
        raise ConfigError(f"arm {name!r}: a mixed rig is two arm names joined by "
                          f"{ARM_PAIR!r}, left first (e.g. panda{ARM_PAIR}ur5)")
    get_arm(parts[0]), get_arm(parts[1])
    return parts[0], parts[1]


def check_side(side: str) -> str:
    if side not in SIDES:
        raise UnknownNameError("arm side", side, SIDES)
    return side


def yaw_pose(x: float, y: float, z: float, yaw: float) -> pin.SE3:
    """SE(3) pose at (x, y, z) [m] rotated by ``yaw`` [rad] about the world z axis."""
    return pin.SE3(pin.utils.rotate("z", yaw), np.array([x, y, z], dtype=float))


@dataclass(frozen=True)
class ArmMount:
    """An arm type and where its base sits in the rig frame."""

    arm: ArmSpec
    T_rig_base: pin.SE3 = field(default_factory=pin.SE3.Identity)


@dataclass(frozen=True)
class BimanualRig:
    """Two mounted arms and the global transform of the whole rig.

    Attributes:
        left, right: the two mounts.
        T_world_rig: pose of the rig frame in the world.
    """

    left: ArmMount
    right: ArmMount
    T_world_rig: pin.SE3 = field(default_factory=pin.SE3.Identity)

    @classmethod
    def make(cls, arm: str | ArmSpec = "panda", layout: str = "opposed",
             separation: float = 1.1, height: float = 0.0,
             right_arm: str | ArmSpec | None = None) -> BimanualRig:
        """A standard rig.

        ``arm`` may name both arms of a mixed rig, ``left+right`` (e.g. ``panda+ur5``).

        Layouts:
            ``opposed``: the bases face each other across the rig origin along y, left at
            +y facing -y, right at -y facing +y, ``separation`` apart.
            ``parallel``: both bases at x = -separation/2 facing +x, left at +y and right at
            -y, 0.5 m apart.

        These are the Panda's base poses; each arm's base then moves by its
        ``ArmSpec.base_offset`` in its own base frame (+x toward the workspace, +z up), so
        that arms of other sizes reach the same workspace (mixed rigs included).
        """
        if isinstance(arm, str) and ARM_PAIR in arm:
            if right_arm is not None:
                raise ConfigError(f"arm {arm!r} names both arms; drop right_arm")
            arm, right_arm = split_arms(arm)
        left_spec, right_spec = get_arm(arm), get_arm(right_arm if right_arm else arm)
        if separation <= 0:
            raise ConfigError(f"separation must be > 0, got {separation}")
        half = separation / 2
        if layout == "opposed":
            poses = (yaw_pose(0, half, height, -np.pi / 2), yaw_pose(0, -half, height, np.pi / 2))
        elif layout == "parallel":
            poses = (yaw_pose(-half, 0.25, height, 0.0), yaw_pose(-half, -0.25, height, 0.0))
        else:
            raise UnknownNameError("rig layout", layout, ("opposed", "parallel"))
        return cls(*(ArmMount(spec, T * pin.SE3(np.eye(3), np.asarray(spec.base_offset, float)))
                     for spec, T in zip((left_spec, right_spec), poses, strict=True)))

    def mount(self, side: str) -> ArmMount:
        return getattr(self, check_side(side))

    def base_pose(self, side: str) -> pin.SE3:
        """T_world_base of one arm."""
        return self.T_world_rig * self.mount(side).T_rig_base

    def transformed(self, T_delta: pin.SE3) -> BimanualRig:
        """The same rig moved by ``T_delta`` in the world: T_world_rig' = T_delta · T_world_rig."""
        return BimanualRig(self.left, self.right, T_delta * self.T_world_rig)

    def attach_to(self, scene: mujoco.MjSpec) -> None:
        """Attach both arms to ``scene``'s world body at their base poses (prefix ``side/``)."""
        for side in SIDES:
            T = self.base_pose(side)
            quat = pin.Quaternion(T.rotation)
            frame = scene.worldbody.add_frame(
                name=f"{side}_base", pos=T.translation.tolist(),
                quat=[quat.w, quat.x, quat.y, quat.z])
            scene.attach(build_arm_mjspec(self.mount(side).arm), prefix=f"{side}/", frame=frame)

    def build_kinematics(self) -> RigKinematics:
        return RigKinematics(self)


class ArmIndex(NamedTuple):
    """Where one arm lives inside the two-arm Pinocchio model.

    Attributes:
        side: ``left`` or ``right``.
        spec: the arm type.
        tcp_frame: frame id of the TCP in the two-arm model.
        arm_q: q indices of the arm joints, shape (n_arm,).
        arm_v: v indices of the arm joints, shape (n_arm,).
        gripper_q: q indices of the gripper joints, shape (n_grip,).
    """

    side: str
    spec: ArmSpec
    tcp_frame: int
    arm_q: np.ndarray
    arm_v: np.ndarray
    gripper_q: np.ndarray


def _prefixed(model: pin.Model, prefix: str) -> pin.Model:
    """Copy of ``model`` with every joint and frame name prefixed (except the universe)."""
    model = model.copy()
    for i in range(1, model.njoints):
        model.names[i] = prefix + model.names[i]
    for i in range(1, len(model.frames)):
        frame = model.frames[i]
        frame.name = prefix + frame.name
        model.frames[i] = frame
    return model


class RigKinematics:
    """The Pinocchio side of a rig.

    Attributes:
        rig: the rig it was built from.
        arm_models: per side, one arm with its base placement in the world (unprefixed
            names); ``arm_models[side].getFrameId("tcp")`` is its TCP.
        model: both arms in one model, names prefixed ``left/`` and ``right/``; its joint
            order is left arm, left gripper, right arm, right gripper as in the URDFs.
        arms: per side, an :class:`ArmIndex` into ``model``.
        data: scratch Pinocchio data of ``model`` (used by :meth:`tcp_poses`).
    """

    def __init__(self, rig: BimanualRig):
        self.rig = rig
        self.arm_models: dict[str, pin.Model] = {}
        model = pin.Model()
        self.arms: dict[str, ArmIndex] = {}
        for side in SIDES:
            spec = rig.mount(side).arm
            arm = build_arm_pinocchio(spec)
            base = rig.base_pose(side)
            self.arm_models[side] = _append(pin.Model(), arm, base)
            model = _append(model, _prefixed(arm, f"{side}/"), base)
        self.model = model
        self.data = model.createData()
        for side in SIDES:
            spec = rig.mount(side).arm

            def jid(name: str, side: str = side) -> pin.JointModel:
                return model.joints[model.getJointId(f"{side}/{name}")]

            self.arms[side] = ArmIndex(
                side=side, spec=spec,
                tcp_frame=model.getFrameId(f"{side}/{TCP_FRAME}"),
                arm_q=np.array([jid(n).idx_q for n in spec.arm_joints], dtype=np.int64),
                arm_v=np.array([jid(n).idx_v for n in spec.arm_joints], dtype=np.int64),
                gripper_q=np.array([jid(n).idx_q for n in spec.gripper_joints], dtype=np.int64),
            )

    def copy(self) -> RigKinematics:
        """An equal one with its own copies of the models and its own scratch data, made
        without building the models again (``pinocchio.Model`` copies)."""
        twin = object.__new__(RigKinematics)
        twin.rig, twin.arms = self.rig, dict(self.arms)
        twin.arm_models = {side: model.copy() for side, model in self.arm_models.items()}
        twin.model = self.model.copy()
        twin.data = twin.model.createData()
        return twin

    def home_q(self) -> np.ndarray:
        """Two-arm configuration with both arms at home and grippers open, shape (nq,)."""
        q = pin.neutral(self.model)
        for arm in self.arms.values():
            q[arm.arm_q] = arm.spec.home
            q[arm.gripper_q] = arm.spec.gripper_open
        return q

    def tcp_poses(self, q: np.ndarray) -> dict[str, pin.SE3]:
        """World TCP pose of each arm for the two-arm configuration ``q`` (nq,)."""
        pin.forwardKinematics(self.model, self.data, q)
        return {side: pin.updateFramePlacement(self.model, self.data, a.tcp_frame).copy()
                for side, a in self.arms.items()}


def _append(parent: pin.Model, child: pin.Model, T_parent_child: pin.SE3) -> pin.Model:
    """``pinocchio.appendModel`` at the universe, carrying the armature (which it drops)."""
    model = pin.appendModel(parent, child, 0, T_parent_child)
    model.armature[:] = np.concatenate([parent.armature, child.armature])
    return model
