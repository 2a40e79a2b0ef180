"""Arm descriptions (:class:`ArmSpec`), the catalogue's notes on them (:class:`ArmNotes`)
and the arm registry (:func:`register_arm`, :func:`get_arm`, :func:`list_arms`).

An :class:`ArmSpec` is pure data (building a model from it, or a spec from an arbitrary URDF
with :func:`kinbi.robots.loader.spec_from_urdf`, is the loader's work). It names everything
kinbi needs to know about an arm beyond its URDF: the end-effector (TCP) frame, which joints
form the arm and which the gripper, the home configuration, and the actuator and joint
properties used in MuJoCo. The built-in arms are declared in :mod:`kinbi.robots.catalog`
(one module per arm family), which importing :mod:`kinbi.robots` registers; a user's own
package adds arms through the ``kinbi.arms`` entry-point group (:data:`ARMS`), loaded on the
first lookup in every process, workers included (docs/adding-an-arm.md).

Every registered arm's TCP frame follows one convention so that pose actions transfer across
arm types: +z is the approach direction (out of the gripper) and +y the closing direction.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import cast

import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError
from kinbi.registry import Registry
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
        # tuple(): a list given at run time becomes a tuple (a GripperMount is a cache key)
        mount = GripperMount(grip, flange or self.ee_parent,
                             cast(tuple[float, float, float], tuple(pos)),
                             cast(tuple[float, float, float, float], tuple(quat)), spacer)
        return replace(
            self, name=name or f"{self.name}_{grip.name}", ee_parent=grip.tcp_link,
            tcp_pos=grip.tcp_pos, tcp_quat=grip.tcp_quat, gripper_joints=grip.joints,
            gripper_open=grip.open, gripper_closed=grip.closed, gripper_kp=grip.kp,
            gripper_kv=grip.kv, gripper_armature=grip.armature, gripper_mount=mount,
            home=self.home if home is None else tuple(home),
            base_offset=self.base_offset if base_offset is None
            else cast(tuple[float, float, float], tuple(base_offset)),
            description=description if description is not None else
            f"{self.description or self.name} + {grip.description or grip.name}")


@dataclass(frozen=True)
class ArmNotes:
    """What the catalogue records about a registered arm beyond its description.

    Not fields of :class:`ArmSpec`: an arm's fingerprint (every ``ArmSpec`` field, part of
    the cache key of an evaluation on that arm) covers what the arm is, not how the tests
    and studies use it.

    Attributes:
        cross_arm: one of the arm types every task is tested on
            (tests/tasks/test_other_arms.py) and that the transfer study rolls policies
            trained on the Panda out on (:func:`kinbi.robots.cross_arm.cross_arm_rigs`).
        mixed_rig_left: also in that set as the right arm of a mixed rig with this arm on
            the left (``"panda"``: the rig ``panda+ur5``); ``None`` for none.
        expert_seeds: task name -> a seed the waypoint expert solves on this arm where seed
            0's plan is beyond its reach (the plan check refuses it).
        unsolved: task name -> why the expert solves no seed of that task on this arm.
    """

    cross_arm: bool = False
    mixed_rig_left: str | None = None
    expert_seeds: Mapping[str, int] = field(default_factory=dict)
    unsolved: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if any(not isinstance(s, int) or s < 0 for s in self.expert_seeds.values()):
            raise ConfigError("ArmNotes.expert_seeds: seeds are ints >= 0")
        both = sorted(set(self.expert_seeds) & set(self.unsolved))
        if both:
            raise ConfigError(f"ArmNotes: task {both[0]!r} has an expert seed and is unsolved")
        if self.mixed_rig_left is not None and not self.cross_arm:
            raise ConfigError("ArmNotes.mixed_rig_left: only for an arm in the cross-arm set")


ARMS: Registry[ArmSpec] = Registry("robot", group="kinbi.arms")
"""Every registered arm by name. The ``kinbi.arms`` entry points (a module that calls
:func:`register_arm`, or a callable given this registry) load on the first lookup."""

_NOTES: dict[str, ArmNotes] = {}


def register_arm(spec: ArmSpec, *, overwrite: bool = False,
                 notes: ArmNotes | None = None) -> ArmSpec:
    """Add an arm to the registry (under ``spec.name``) with the catalogue's ``notes`` on it,
    and return it."""
    if not isinstance(spec, ArmSpec):
        raise ConfigError(f"register_arm takes an ArmSpec, got {type(spec).__name__}")
    ARMS.register(spec.name, spec, overwrite=overwrite)
    _NOTES[spec.name] = ArmNotes() if notes is None else notes
    return spec


def get_arm(name: str | ArmSpec) -> ArmSpec:
    """Return the registered arm ``name`` (an :class:`ArmSpec` passes through)."""
    if isinstance(name, ArmSpec):
        return name
    return ARMS.get(name)


def list_arms() -> list[str]:
    """Names of all registered arms, sorted."""
    return ARMS.names()


def arm_notes(name: str) -> ArmNotes:
    """The catalogue's notes on the registered arm ``name`` (empty ones for an arm registered
    without, e.g. through ``ARMS.register``)."""
    get_arm(name)
    return _NOTES.get(name, ArmNotes())
