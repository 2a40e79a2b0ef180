"""Grippers that mount on any arm's flange: :class:`GripperSpec`, :class:`GripperMount`.

A :class:`GripperSpec` names a subtree of some URDF (the first: the Panda hand and its two
fingers, taken from the Panda's own URDF in example-robot-data) plus what kinbi needs to
drive it: the actuated joint and its open/closed values, the TCP frame and the actuator
gains. A :class:`GripperMount` bolts it onto a flange link of an arm at a fixed pose.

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
from kinbi.robots.urdf import PreparedUrdf, prepare_urdf, robots_dir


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


@dataclass(frozen=True)
class GripperMount:
    """A gripper bolted to an arm: ``gripper.root_link`` at ``(pos, quat)`` in ``flange``.

    Attributes:
        gripper: the gripper.
        flange: the arm's URDF link the gripper is bolted to; every link the arm's URDF
            hangs below it is removed (the gripper replaces it).
        pos: root link position in the flange frame [m].
        quat: root link orientation in the flange frame (wxyz).
    """

    gripper: GripperSpec
    flange: str
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        q = np.asarray(self.quat, dtype=float)
        if q.shape != (4,) or abs(np.linalg.norm(q) - 1.0) > 1e-9:
            raise ConfigError(f"mount of {self.gripper.name!r}: quat must be a unit wxyz "
                              "quaternion")

    @property
    def T_flange_root(self) -> pin.SE3:
        w, x, y, z = self.quat
        return pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(),
                       np.asarray(self.pos, dtype=float))


PANDA_HAND = GripperSpec(
    name="panda_hand",
    urdf="panda_description/urdf/panda.urdf",
    root_link="panda_hand",
    tcp_link="panda_hand_tcp",
    joints=("panda_finger_joint1", "panda_finger_joint2"),
    open=0.04,
    closed=0.0,
    description="Franka hand, two parallel fingers, 8 cm stroke",
)

_GRIPPERS: dict[str, GripperSpec] = {}


def register_gripper(spec: GripperSpec, *, overwrite: bool = False) -> GripperSpec:
    if spec.name in _GRIPPERS and not overwrite:
        raise ConfigError(f"gripper {spec.name!r} is already registered")
    _GRIPPERS[spec.name] = spec
    return spec


def get_gripper(name: str | GripperSpec) -> GripperSpec:
    """The registered gripper ``name`` (a :class:`GripperSpec` passes through)."""
    if isinstance(name, GripperSpec):
        return name
    try:
        return _GRIPPERS[name]
    except KeyError:
        raise UnknownNameError("gripper", name, _GRIPPERS) from None


def list_grippers() -> list[str]:
    return sorted(_GRIPPERS)


register_gripper(PANDA_HAND)


def _subtree(root: ET.Element, top: str) -> tuple[list[ET.Element], list[ET.Element]]:
    """Links and joints of ``root``'s URDF at and below link ``top`` (joints: below only)."""
    joints = root.findall("joint")
    children: dict[str, list[ET.Element]] = {}
    for joint in joints:
        children.setdefault(joint.find("parent").get("link"), []).append(joint)
    names, sub_joints, stack = [top], [], [top]
    while stack:
        for joint in children.get(stack.pop(), []):
            sub_joints.append(joint)
            child = joint.find("child").get("link")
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
    arm_links = [link.get("name") for link in arm.findall("link")]
    if mount.flange not in arm_links:
        raise FrameNotFoundError(mount.flange, arm_links)
    if gripper.root_link not in [link.get("name") for link in hand.findall("link")]:
        raise FrameNotFoundError(gripper.root_link,
                                 [link.get("name") for link in hand.findall("link")])
    # what the arm hangs below its flange goes: the gripper replaces it
    below_links, below_joints = _subtree(arm, mount.flange)
    for element in below_links[1:]:
        arm.remove(element)
    for element in below_joints:
        arm.remove(element)
    links, joints = _subtree(hand, gripper.root_link)
    taken = {e.get("name") for e in (*arm.findall("link"), *arm.findall("joint"))}
    mount_joint = f"{gripper.name}_mount"
    clash = sorted(taken & ({e.get("name") for e in (*links, *joints)} | {mount_joint}))
    if clash:
        raise ConfigError(f"cannot mount gripper {gripper.name!r} on {arm_path.name}: the arm "
                          f"already has links or joints named {', '.join(clash)}")
    for joint_name in gripper.joints:
        if joint_name not in {j.get("name") for j in joints}:
            raise UnknownNameError(f"joint of gripper {gripper.name!r}", joint_name,
                                   [j.get("name") for j in joints])
    T = mount.T_flange_root
    rpy = pin.rpy.matrixToRpy(T.rotation)
    bolt = ET.Element("joint", name=mount_joint, type="fixed")
    ET.SubElement(bolt, "parent", link=mount.flange)
    ET.SubElement(bolt, "child", link=gripper.root_link)
    ET.SubElement(bolt, "origin", xyz=" ".join(repr(float(v)) for v in T.translation),
                  rpy=" ".join(repr(float(v)) for v in rpy))
    at = list(arm).index(arm.find("mujoco"))
    for element in (*links, bolt, *joints):
        arm.insert(at, element)
        at += 1
    arm.set("name", f"{arm.get('name', arm_path.stem)}_{gripper.name}")
    return PreparedUrdf(
        xml=ET.tostring(arm, encoding="unicode"),
        source=arm_path,
        link_names=tuple(link.get("name", "") for link in arm.findall("link")),
        joint_names=tuple(joint.get("name", "") for joint in arm.findall("joint")),
    )
