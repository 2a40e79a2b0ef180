"""Arm descriptions (:class:`ArmSpec`) and the arm registry.

An :class:`ArmSpec` is pure data (building a model from it, or a spec from an arbitrary URDF
with :func:`kinbi.robots.loader.spec_from_urdf`, is the loader's work). It names everything
kinbi needs to know about an arm beyond its URDF: the end-effector (TCP) frame, which joints
form the arm and which the gripper, the home configuration, and the actuator and joint
properties used in MuJoCo.

Every registered arm's TCP frame follows one convention so that pose actions transfer across
arm types: +z is the approach direction (out of the gripper) and +y the closing direction.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.robots.gripper import GripperMount, GripperSpec, get_gripper
from kinbi.robots.urdf import robots_dir

TCP_FRAME = "tcp"
"""Name of the TCP frame kinbi adds to every arm (a Pinocchio frame and a MuJoCo site)."""


@dataclass(frozen=True)
class ArmSpec:
    """One arm type.

    Attributes:
        name: registry name.
        urdf: URDF path, relative to example-robot-data's robots folder or absolute.
        ee_parent: URDF link (or frame) the TCP is rigidly attached to.
        tcp_pos: TCP position in ``ee_parent`` [m], shape (3,).
        tcp_quat: TCP orientation in ``ee_parent`` as a wxyz quaternion, shape (4,).
        arm_joints: the torque-controlled joints, base to tip.
        gripper_joints: gripper joints; the first is actuated, the others follow it through
            the URDF's ``<mimic>`` (a MuJoCo equality). Empty for an arm without gripper.
        gripper_open: value of the actuated gripper joint when fully open [m or rad].
        gripper_closed: value of the actuated gripper joint when fully closed.
        home: arm joint configuration used as start and null-space posture [rad].
        armature: reflected rotor inertia added to each arm joint [kg m^2], in both engines.
        damping: viscous joint damping of the arm joints in MuJoCo [N m s/rad].
        frictionloss: dry joint friction of the arm joints in MuJoCo [N m]; ``None`` keeps
            the URDF's ``<dynamics friction>``.
        gripper_kp: position gain of the gripper actuator [N/m or N m/rad].
        gripper_kv: velocity gain of the gripper actuator.
        gripper_armature: armature of the actuated gripper joint (keeps kp stiff but stable
            at a 2 ms step).
        gripper_mount: a gripper grafted onto the URDF at a flange (see
            :mod:`kinbi.robots.gripper`; made by :meth:`with_gripper`), ``None`` for the
            URDF as it is.
        base_offset: where this arm's base stands relative to the Panda's in a standard
            rig (:meth:`BimanualRig.make <kinbi.robots.rig.BimanualRig.make>`), in the base
            frame [m]: +x toward the workspace, +z up; e.g. a longer arm stands further back.
    """

    name: str
    urdf: str
    ee_parent: str
    arm_joints: tuple[str, ...]
    home: tuple[float, ...]
    tcp_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tcp_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    gripper_joints: tuple[str, ...] = ()
    gripper_open: float = 0.0
    gripper_closed: float = 0.0
    armature: float = 0.1
    damping: float = 0.5
    frictionloss: float | None = None
    gripper_kp: float = 1000.0
    gripper_kv: float = 10.0
    gripper_armature: float = 0.0
    gripper_mount: GripperMount | None = None
    base_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    description: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        if len(self.home) != len(self.arm_joints):
            raise ConfigError(
                f"arm {self.name!r}: home has {len(self.home)} values for "
                f"{len(self.arm_joints)} arm joints"
            )
        if self.armature < 0 or self.damping < 0 or self.gripper_kp < 0:
            raise ConfigError(f"arm {self.name!r}: armature, damping and gripper_kp must be >= 0")
        quat = np.asarray(self.tcp_quat, dtype=float)
        if quat.shape != (4,) or abs(np.linalg.norm(quat) - 1.0) > 1e-9:
            raise ConfigError(f"arm {self.name!r}: tcp_quat must be a unit wxyz quaternion")

    @property
    def urdf_path(self) -> Path:
        """Absolute path of the URDF."""
        path = Path(self.urdf)
        return path if path.is_absolute() else robots_dir() / path

    @property
    def has_gripper(self) -> bool:
        return bool(self.gripper_joints)

    @property
    def T_parent_tcp(self) -> pin.SE3:
        """TCP pose in the ``ee_parent`` frame."""
        w, x, y, z = self.tcp_quat
        return pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(), np.asarray(self.tcp_pos))

    def with_gripper(self, gripper: str | GripperSpec, flange: str | None = None,
                     pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
                     quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
                     spacer: float = 0.0, name: str | None = None,
                     home: tuple[float, ...] | None = None,
                     base_offset: tuple[float, float, float] | None = None,
                     description: str | None = None) -> ArmSpec:
        """This arm with ``gripper`` bolted to ``flange`` (default: this arm's ``ee_parent``)
        at ``(pos, quat)``, on a ``spacer`` [m] long cylinder if > 0 (:class:`GripperMount`);
        the TCP becomes the gripper's and the gripper joints, limits and
        gains come from the :class:`GripperSpec`. Whatever the URDF hangs below the flange
        (and any gripper this spec had) is replaced."""
        grip = get_gripper(gripper)
        mount = GripperMount(grip, flange or self.ee_parent, tuple(pos), tuple(quat), spacer)
        return replace(
            self, name=name or f"{self.name}_{grip.name}", ee_parent=grip.tcp_link,
            tcp_pos=grip.tcp_pos, tcp_quat=grip.tcp_quat, gripper_joints=grip.joints,
            gripper_open=grip.open, gripper_closed=grip.closed, gripper_kp=grip.kp,
            gripper_kv=grip.kv, gripper_armature=grip.armature, gripper_mount=mount,
            home=self.home if home is None else tuple(home),
            base_offset=self.base_offset if base_offset is None else tuple(base_offset),
            description=description if description is not None else
            f"{self.description or self.name} + {grip.description or grip.name}")


PANDA = ArmSpec(
    name="panda",
    urdf="panda_description/urdf/panda.urdf",
    ee_parent="panda_hand_tcp",
    arm_joints=tuple(f"panda_joint{i}" for i in range(1, 8)),
    home=(0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398),
    gripper_joints=("panda_finger_joint1", "panda_finger_joint2"),
    gripper_open=0.04,
    gripper_closed=0.0,
    armature=0.1,
    damping=0.5,
    description="Franka Emika Panda, 7 DoF, parallel two-finger gripper",
)

Z1 = ArmSpec(
    name="z1",
    urdf="z1_description/urdf/z1.urdf",
    ee_parent="gripperStator",
    # between the jaws, 11 cm ahead of the stator; z (approach) along the stator's x axis
    tcp_pos=(0.11, 0.0, 0.0),
    tcp_quat=(0.7071067811865476, 0.0, 0.7071067811865476, 0.0),
    arm_joints=tuple(f"joint{i}" for i in range(1, 7)),
    home=(0.0, 1.34, -1.42, 0.99, 0.0, 0.0),
    gripper_joints=("jointGripper",),
    gripper_open=-1.5707,
    gripper_closed=0.0,
    armature=0.05,
    damping=0.3,
    # The URDF's 1-2 N m of dry friction stalls a compliant OSC several mm short of its
    # target; kinbi models a back-drivable Z1 with 0.05 N m.
    frictionloss=0.05,
    gripper_armature=0.01,
    gripper_kv=5.0,
    description="Unitree Z1, 6 DoF, one moving jaw",
)

Z1_TOOL = replace(Z1, name="z1_tool", description="Unitree Z1, 6 DoF, its own one-jaw gripper "
                  "(a tool flange for the tool tasks)")

# Arms that end in a flange, with the Panda hand bolted on (kinbi.robots.gripper). The homes
# put the TCP at the Panda's home TCP pose in the world (kinbi.robots.home.matched_home,
# checked by tests/robots/test_grippers.py); base_offset says where the base stands relative to
# the Panda's in a standard rig.
UR5_FLANGE = ArmSpec(
    name="ur5_flange",
    urdf="ur_description/urdf/ur5_robot.urdf",
    ee_parent="tool0",
    arm_joints=("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
                "wrist_2_joint", "wrist_3_joint"),
    home=(-0.3636, -1.9384, 1.442, -1.0744, -1.5708, -1.9344),
    armature=0.1,
    damping=0.5,
    description="Universal Robots UR5, 6 DoF",
)

XARM7_FLANGE = ArmSpec(
    name="xarm7_flange",
    urdf="xarm_description/urdf/xarm7.urdf",
    ee_parent="link_eef",
    arm_joints=tuple(f"joint{i}" for i in range(1, 8)),
    home=(0.0, -0.585, 0.0, 1.1953, 0.0, 1.7802, 0.0),
    armature=0.1,
    damping=0.5,
    # 3 cm nearer the workspace than the Panda: peg_in_hole's wide rig (1.5 m) is beyond the
    # shorter xArm7 from the Panda's base pose (0/20 plans feasible); 6 cm put the low
    # targets near the base (quad_insert's handles, place_ball's ball) too close for the
    # plan check (about 1 seed in 20 refused); from 3 cm the plan check passes seeds 0-99 of
    # every task but one (hinged_bin seed 18)
    base_offset=(0.03, 0.0, 0.0),
    # the URDF's 1 N m of dry friction per joint stalls a compliant OSC ~15 mm short of its
    # target (as the Z1's); kinbi models a back-drivable xArm7 with 0.05 N m
    frictionloss=0.05,
    description="UFactory xArm7, 7 DoF",
)

Z1_FLANGE = replace(
    Z1, name="z1_flange", ee_parent="link06", tcp_pos=(0.0, 0.0, 0.0),
    tcp_quat=(1.0, 0.0, 0.0, 0.0), gripper_joints=(), gripper_open=0.0, gripper_closed=0.0,
    gripper_armature=0.0, gripper_kv=10.0, description="Unitree Z1, 6 DoF")

UR5 = UR5_FLANGE.with_gripper(
    "panda_hand", name="ur5",
    # From the Panda's base pose the hand-over's presenting pose (a horizontal approach across
    # the UR5's reach plane) puts wrist_2 at -3.0, 0.14 rad from its singularity, and the
    # OSC's path crosses it (docs/benchmarks.md). Standing 40 cm to the side (its own +y)
    # and 10 cm nearer the workspace turns the reach plane off that approach; a 3 cm spacer
    # keeps the hand clear of the forearm there.
    spacer=0.03, base_offset=(0.10, 0.40, 0.0),
    home=(-1.3383, -1.575, 1.0739, -1.0697, -1.5708, -2.9091))
XARM7 = XARM7_FLANGE.with_gripper("panda_hand", name="xarm7")
Z1_HAND = Z1_FLANGE.with_gripper(
    "panda_hand", flange="link06", pos=(0.051, 0.0, 0.0),
    # the hand's z (approach) along link06's x, as the Z1's own jaw, turned 180 deg about it
    # so that a TCP pointing down with +x forward is within joint6's +-160 deg
    quat=(0.0, 0.7071067811865476, 0.0, 0.7071067811865476), name="z1",
    # the Z1 carrying a 20 cm hand reaches a band ~0.5 m high: it stands 15 cm nearer the
    # workspace than the Panda, on a 30 cm pedestal
    home=(0.0, 1.3752, -1.1801, 1.3757, 0.0, 0.0), base_offset=(0.15, 0.0, 0.3))

_ARMS: dict[str, ArmSpec] = {}


def register_arm(spec: ArmSpec, *, overwrite: bool = False) -> ArmSpec:
    """Add an arm to the registry and return it."""
    if spec.name in _ARMS and not overwrite:
        raise ConfigError(f"arm {spec.name!r} is already registered")
    _ARMS[spec.name] = spec
    return spec


def get_arm(name: str | ArmSpec) -> ArmSpec:
    """Return the registered arm ``name`` (an :class:`ArmSpec` passes through)."""
    if isinstance(name, ArmSpec):
        return name
    try:
        return _ARMS[name]
    except KeyError:
        raise UnknownNameError("robot", name, _ARMS) from None


def list_arms() -> list[str]:
    """Names of all registered arms."""
    return sorted(_ARMS)


register_arm(PANDA)
register_arm(Z1_HAND)
register_arm(Z1_TOOL)
register_arm(UR5)
register_arm(XARM7)
