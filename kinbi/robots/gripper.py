"""Grippers that mount on any arm's flange: :class:`GripperSpec`, :class:`GripperMount`.

A :class:`GripperSpec` names a subtree of some URDF (the first,
:data:`kinbi.robots.catalog.grippers.PANDA_HAND`: the Panda hand and its two fingers, taken
from the Panda's own URDF in example-robot-data) plus what kinbi needs to drive it: the
actuated joint and its open/closed values, the TCP frame and the actuator gains. A
:class:`GripperMount` bolts it onto a flange link of an arm at a fixed pose. Grippers are
registered by name (:func:`register_gripper`; a user's package adds its own through the
``kinbi.grippers`` entry-point group).

Both engines get the composite from one description. :func:`compose_urdf` grafts the
gripper's links and joints (inertias, collision meshes, ``<mimic>`` coupling) onto the arm's
prepared URDF at the flange, through one fixed joint, after removing whatever the arm's URDF
hung below the flange (e.g. the Z1's own one-jaw gripper). Pinocchio reads that text with
``buildModelFromXML`` and MuJoCo with ``MjSpec.from_string``, exactly as for a stock arm,
so the loader adds the same TCP frame/site, the position actuator on the first finger joint
and the mimic equality to both, and ``kinbi robots check`` compares every link of the
composite (gripper bodies included) between the engines.

The TCP convention holds for every composite: +z is the approach direction, +y the closing
direction (the Panda hand's ``panda_hand_tcp`` frame already follows it).
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError, FrameNotFoundError, UnknownNameError
from kinbi.registry import Registry
from kinbi.robots.urdf import PreparedUrdf, UrdfError, prepare_urdf, robots_dir


@dataclass(frozen=True)
class GripperSpec:
    """One gripper, as a subtree of a URDF.

    Attributes:
        name: registry name.
        urdf: URDF path, relative to example-robot-data's robots folder or absolute.
        root_link: the link bolted to the arm's flange; it and every link below it form
            the gripper.
        tcp_link: link the TCP is rigidly attached to.
        tcp_pos: TCP position in ``tcp_link`` [m], shape (3,).
        tcp_quat: TCP orientation in ``tcp_link`` (wxyz), shape (4,).
        joints: the gripper's joints; the first is actuated, the others follow it through
            the URDF's ``<mimic>``.
        open: value of the actuated joint when fully open [m or rad].
        closed: value of the actuated joint when fully closed.
        kp, kv: position actuator gains.
        armature: armature of the actuated joint.
        description: one line for ``kinbi robots list``.
    """

    name: str
    urdf: str
    root_link: str
    tcp_link: str
    joints: tuple[str, ...]
    open: float
    closed: float
    tcp_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tcp_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    kp: float = 1000.0
    kv: float = 10.0
    armature: float = 0.0
    description: str = ""

    def __post_init__(self) -> None:
        if not self.joints:
            raise ConfigError(f"gripper {self.name!r}: needs at least one joint")
        if self.open == self.closed:
            raise ConfigError(f"gripper {self.name!r}: open equals closed")

    @property
    def urdf_path(self) -> Path:
        path = Path(self.urdf)
        return path if path.is_absolute() else robots_dir() / path


SPACER_DENSITY = 2700.0
"""Density of the spacer cylinder [kg/m³] (aluminium)."""


@dataclass(frozen=True)
class GripperMount:
    """A gripper bolted to an arm: ``gripper.root_link`` at ``(pos, quat)`` in ``flange``,
    optionally on a cylindrical spacer.

    Attributes:
        gripper: the gripper.
        flange: the arm's URDF link the gripper is bolted to; every link the arm's URDF
            hangs below it is removed (the gripper replaces it).
        pos: position of the mount (the spacer's base, or the root link) in the flange
            frame [m].
        quat: its orientation in the flange frame (wxyz).
        spacer: length of a solid aluminium cylinder between the mount and the root link,
            along the mount's +z [m]; 0 for none. It is a link of its own (a collision
            cylinder, mass and inertia of :data:`SPACER_DENSITY`), so both engines carry it.
        spacer_radius: the cylinder's radius [m] (default: an ISO 9409-1-50 flange's 31.5
            mm).
    """

    gripper: GripperSpec
    flange: str
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    spacer: float = 0.0
    spacer_radius: float = 0.0315

    def __post_init__(self) -> None:
        q = np.asarray(self.quat, dtype=float)
        if q.shape != (4,) or abs(np.linalg.norm(q) - 1.0) > 1e-9:
            raise ConfigError(f"mount of {self.gripper.name!r}: quat must be a unit wxyz "
                              "quaternion")
        if not (np.isfinite(self.spacer) and 0.0 <= self.spacer <= 0.5):
            raise ConfigError(f"mount of {self.gripper.name!r}: spacer must be 0-0.5 m, got "
                              f"{self.spacer}")
        if not (np.isfinite(self.spacer_radius) and 0.0 < self.spacer_radius <= 0.2):
            raise ConfigError(f"mount of {self.gripper.name!r}: spacer_radius must be in "
                              f"(0, 0.2] m, got {self.spacer_radius}")

    @property
    def T_flange_mount(self) -> pin.SE3:
        """Pose of the mount (spacer base or root link) in the flange frame."""
        w, x, y, z = self.quat
        return pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(),
                       np.asarray(self.pos, dtype=float))

    @property
    def T_flange_root(self) -> pin.SE3:
        """Pose of the gripper's root link in the flange frame: T_flange_mount · Tz(spacer)."""
        return self.T_flange_mount * pin.SE3(np.eye(3), np.array([0.0, 0.0, self.spacer]))


GRIPPERS: Registry[GripperSpec] = Registry("gripper", group="kinbi.grippers")
"""Every registered gripper by name (the built-in ones: :mod:`kinbi.robots.catalog.grippers`).
The ``kinbi.grippers`` entry points (a module that calls :func:`register_gripper`, or a
callable given this registry) load on the first lookup."""


def register_gripper(spec: GripperSpec, *, overwrite: bool = False) -> GripperSpec:
    """Add a gripper to the registry (under ``spec.name``) and return it."""
    if not isinstance(spec, GripperSpec):
        raise ConfigError(f"register_gripper takes a GripperSpec, got {type(spec).__name__}")
    return GRIPPERS.register(spec.name, spec, overwrite=overwrite)


def get_gripper(name: str | GripperSpec) -> GripperSpec:
    """The registered gripper ``name`` (a :class:`GripperSpec` passes through)."""
    if isinstance(name, GripperSpec):
        return name
    return GRIPPERS.get(name)


def list_grippers() -> list[str]:
    """Names of all registered grippers, sorted."""
    return GRIPPERS.names()


def _joint_link(joint: ET.Element, end: str) -> str:
    """The link that URDF ``joint`` names in its ``<parent>`` or ``<child>`` (``end``)."""
    element = joint.find(end)
    link = None if element is None else element.get("link")
    if link is None:
        raise UrdfError(f"URDF joint {joint.get('name')!r} has no <{end} link=...>")
    return link


def _subtree(root: ET.Element, top: str) -> tuple[list[ET.Element], list[ET.Element]]:
    """Links and joints of ``root``'s URDF at and below link ``top`` (joints: below only)."""
    joints = root.findall("joint")
    children: dict[str, list[ET.Element]] = {}
    for joint in joints:
        children.setdefault(_joint_link(joint, "parent"), []).append(joint)
    names, sub_joints, stack = [top], [], [top]
    while stack:
        for joint in children.get(stack.pop(), []):
            sub_joints.append(joint)
            child = _joint_link(joint, "child")
            names.append(child)
            stack.append(child)
    by_name = {link.get("name"): link for link in root.findall("link")}
    return [by_name[n] for n in names if n in by_name], sub_joints


def compose_urdf(arm_urdf: str | Path, mount: GripperMount) -> PreparedUrdf:
    """The arm's prepared URDF with ``mount.gripper`` grafted at ``mount.flange``.

    Raises :class:`FrameNotFoundError` if the flange or the gripper's root link is missing
    and :class:`ConfigError` if a gripper link or joint name is already used by the arm.
    """
    return _compose_cached(prepare_urdf(arm_urdf).source, mount)


@functools.cache
def _compose_cached(arm_path: Path, mount: GripperMount) -> PreparedUrdf:
    gripper = mount.gripper
    arm = ET.fromstring(prepare_urdf(arm_path).xml)
    hand = ET.fromstring(prepare_urdf(gripper.urdf_path).xml)
    arm_links = [link.get("name", "") for link in arm.findall("link")]
    if mount.flange not in arm_links:
        raise FrameNotFoundError(mount.flange, arm_links)
    if gripper.root_link not in [link.get("name", "") for link in hand.findall("link")]:
        raise FrameNotFoundError(gripper.root_link,
                                 [link.get("name", "") for link in hand.findall("link")])
    # what the arm hangs below its flange goes: the gripper replaces it
    below_links, below_joints = _subtree(arm, mount.flange)
    for element in below_links[1:]:
        arm.remove(element)
    for element in below_joints:
        arm.remove(element)
    links, joints = _subtree(hand, gripper.root_link)
    taken = {e.get("name", "") for e in (*arm.findall("link"), *arm.findall("joint"))}
    mount_joint = f"{gripper.name}_mount"
    clash = sorted(taken & ({e.get("name", "") for e in (*links, *joints)} | {mount_joint}))
    if clash:
        raise ConfigError(f"cannot mount gripper {gripper.name!r} on {arm_path.name}: the arm "
                          f"already has links or joints named {', '.join(clash)}")
    for joint_name in gripper.joints:
        if joint_name not in {j.get("name", "") for j in joints}:
            raise UnknownNameError(f"joint of gripper {gripper.name!r}", joint_name,
                                   [j.get("name", "") for j in joints])
    added: list[ET.Element] = []
    parent, T = mount.flange, mount.T_flange_root
    if mount.spacer > 0:
        spacer = f"{gripper.name}_spacer"
        if spacer in taken:
            raise ConfigError(f"cannot mount gripper {gripper.name!r} on {arm_path.name}: the "
                              f"arm already has a link named {spacer}")
        added += [_spacer_link(spacer, mount.spacer, mount.spacer_radius),
                  _fixed_joint(f"{spacer}_mount", parent, spacer, mount.T_flange_mount)]
        parent, T = spacer, pin.SE3(np.eye(3), np.array([0.0, 0.0, mount.spacer]))
    added.append(_fixed_joint(mount_joint, parent, gripper.root_link, T))
    extension = arm.find("mujoco")
    assert extension is not None  # prepare_urdf adds it
    at = list(arm).index(extension)
    for element in (*links, *added, *joints):
        arm.insert(at, element)
        at += 1
    arm.set("name", f"{arm.get('name', arm_path.stem)}_{gripper.name}")
    return PreparedUrdf(
        xml=ET.tostring(arm, encoding="unicode"),
        source=arm_path,
        link_names=tuple(link.get("name", "") for link in arm.findall("link")),
        joint_names=tuple(joint.get("name", "") for joint in arm.findall("joint")),
    )


def _fixed_joint(name: str, parent: str, child: str, T_parent_child: pin.SE3) -> ET.Element:
    joint = ET.Element("joint", name=name, type="fixed")
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)
    ET.SubElement(joint, "origin", xyz=_xyz(T_parent_child.translation),
                  rpy=_xyz(pin.rpy.matrixToRpy(T_parent_child.rotation)))
    return joint


def _spacer_link(name: str, length: float, radius: float) -> ET.Element:
    """A solid cylinder from z = 0 to z = ``length`` of its own frame.

    Mass m = ρ π r² L, inertia about its centre Ixx = Iyy = m (3r² + L²) / 12, Izz = m r² / 2.
    The collision cylinder stops 0.5 mm short of each end face, so that it does not touch
    the flange's link or the gripper's root (MuJoCo filters contacts of parent and child
    bodies only, and the flange link is the spacer's grandparent where the flange is a
    frame without geometry, e.g. the UR5's ``tool0``)."""
    mass = SPACER_DENSITY * np.pi * radius ** 2 * length
    ixx = mass * (3 * radius ** 2 + length ** 2) / 12
    izz = mass * radius ** 2 / 2
    link = ET.Element("link", name=name)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=_xyz((0.0, 0.0, length / 2)), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=repr(float(mass)))
    ET.SubElement(inertial, "inertia", ixx=repr(float(ixx)), ixy="0", ixz="0",
                  iyy=repr(float(ixx)), iyz="0", izz=repr(float(izz)))
    cut = min(0.0005, length / 4)
    collision = ET.SubElement(link, "collision")  # drawn too, as every prepared link's
    ET.SubElement(collision, "origin", xyz=_xyz((0.0, 0.0, length / 2)), rpy="0 0 0")
    geometry = ET.SubElement(collision, "geometry")
    ET.SubElement(geometry, "cylinder", radius=repr(float(radius)),
                  length=repr(float(length - 2 * cut)))
    return link


def _xyz(values) -> str:
    return " ".join(repr(float(v)) for v in values)
