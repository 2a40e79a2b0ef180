"""Build the Pinocchio model and the MuJoCo ``MjSpec`` of one arm from the same URDF.

Both builders start from :func:`arm_urdf` (:func:`kinbi.robots.urdf.prepare_urdf`'s text,
with a mounted gripper grafted on by :func:`kinbi.robots.gripper.compose_urdf`). On top of
the URDF they add the same things to both engines:

* a TCP frame (Pinocchio ``OP_FRAME`` / MuJoCo site) named :data:`TCP_FRAME` at
  ``ArmSpec.T_parent_tcp`` in the ``ee_parent`` link;
* the arm joints' armature (Pinocchio ``model.armature``, MuJoCo ``joint.armature``), so the
  two joint-space mass matrices agree;

and to MuJoCo only: joint damping and friction, one torque actuator per arm joint
(``ctrlrange`` = the URDF effort limit) and one position actuator on the first gripper joint,
and contact exclusions between the gripper's own moving bodies.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError, FrameNotFoundError, UnknownNameError
from kinbi.robots.gripper import compose_urdf
from kinbi.robots.spec import TCP_FRAME, ArmSpec
from kinbi.robots.urdf import PreparedUrdf, UrdfError, prepare_urdf

GRIPPER_ACTUATOR = "gripper"


def arm_urdf(spec: ArmSpec) -> PreparedUrdf:
    """The one URDF text both engines read for ``spec``: its URDF, prepared, with its
    gripper (if it has a :class:`~kinbi.robots.gripper.GripperMount`) grafted on."""
    if spec.gripper_mount is None:
        return prepare_urdf(spec.urdf_path)
    return compose_urdf(spec.urdf_path, spec.gripper_mount)


def _check_joints(spec: ArmSpec, model: pin.Model) -> None:
    movable = [n for n in model.names[1:]]
    for joint in (*spec.arm_joints, *spec.gripper_joints):
        if joint not in movable:
            raise UnknownNameError(f"joint of arm {spec.name!r}", joint, movable)


def frame_id(model: pin.Model, name: str) -> int:
    """Id of frame ``name``, preferring the BODY frame where a joint frame shares the name."""
    if model.existFrame(name, pin.FrameType.BODY):
        return model.getFrameId(name, pin.FrameType.BODY)
    if not model.existFrame(name):
        raise FrameNotFoundError(name, [f.name for f in model.frames][1:])
    return next(i for i, f in enumerate(model.frames) if f.name == name)


def build_arm_pinocchio(spec: ArmSpec) -> pin.Model:
    """Pinocchio model of one arm, base at the URDF root, with the TCP frame added.

    A copy of one model built per arm description and process (like :func:`arm_urdf`'s
    URDF text), so that an evaluation's many environments parse each URDF once."""
    return _arm_pinocchio(spec).copy()


@functools.cache
def _arm_pinocchio(spec: ArmSpec) -> pin.Model:
    prepared = arm_urdf(spec)
    model = pin.buildModelFromXML(prepared.xml)
    if not model.existFrame(spec.ee_parent):
        raise FrameNotFoundError(spec.ee_parent, [f.name for f in model.frames][1:])
    _check_joints(spec, model)
    parent_id = frame_id(model, spec.ee_parent)
    parent = model.frames[parent_id]
    model.addFrame(pin.Frame(TCP_FRAME, parent.parentJoint, parent_id,
                             parent.placement * spec.T_parent_tcp, pin.FrameType.OP_FRAME))
    for name in spec.arm_joints:
        model.armature[model.joints[model.getJointId(name)].idx_v] = spec.armature
    if spec.has_gripper:
        model.armature[model.joints[model.getJointId(spec.gripper_joints[0])].idx_v] = (
            spec.gripper_armature)
    return model


def build_arm_mjspec(spec: ArmSpec) -> mujoco.MjSpec:
    """MuJoCo spec of one arm with TCP site, joint properties and actuators.

    A copy (``MjSpec.copy``) of one spec built per arm description and process."""
    return _arm_mjspec(spec).copy()


@functools.cache
def _arm_mjspec(spec: ArmSpec) -> mujoco.MjSpec:
    prepared = arm_urdf(spec)
    mj = mujoco.MjSpec.from_string(prepared.xml)
    mj.modelname = spec.name
    body = mj.body(spec.ee_parent)
    if body is None:
        raise FrameNotFoundError(spec.ee_parent, [b.name for b in mj.bodies])
    body.add_site(name=TCP_FRAME, pos=list(spec.tcp_pos), quat=list(spec.tcp_quat),
                  size=[0.005, 0.005, 0.005], rgba=[1.0, 0.2, 0.2, 0.8], group=4)
    _exclude_gripper_self_contacts(mj, spec)
    for eq in mj.equalities:  # URDF <mimic>: keep coupled fingers together under a squeeze
        eq.solref = [0.004, 1.0]
        eq.solimp = [0.95, 0.99, 0.001, 0.5, 2.0]
    effort = _effort_limits(spec)
    for name in spec.arm_joints:
        joint = mj.joint(name)
        joint.armature = spec.armature
        joint.damping = [spec.damping, 0.0, 0.0]
        if spec.frictionloss is not None:
            joint.frictionloss = spec.frictionloss
        limit = effort[name]
        mj.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                        ctrllimited=1, ctrlrange=[-limit, limit])
    if spec.has_gripper:
        actuated = mj.joint(spec.gripper_joints[0])
        actuated.armature = spec.gripper_armature
        lo, hi = sorted((spec.gripper_open, spec.gripper_closed))
        if hi <= lo:
            raise ConfigError(f"arm {spec.name!r}: gripper_open equals gripper_closed")
        act = mj.add_actuator(name=GRIPPER_ACTUATOR, target=spec.gripper_joints[0],
                              trntype=mujoco.mjtTrn.mjTRN_JOINT, ctrllimited=1,
                              ctrlrange=[lo, hi])
        act.set_to_position(kp=spec.gripper_kp, kv=spec.gripper_kv)
    return mj


def _exclude_gripper_self_contacts(mj: mujoco.MjSpec, spec: ArmSpec) -> None:
    """Exclude contacts among the bodies the gripper joints move (e.g. two closed fingers)."""
    gripper_bodies = [mj.joint(name).parent.name for name in spec.gripper_joints]
    for i, a in enumerate(gripper_bodies):
        for b in gripper_bodies[i + 1:]:
            mj.add_exclude(bodyname1=a, bodyname2=b)


def _effort_limits(spec: ArmSpec) -> dict[str, float]:
    """URDF effort limit of each arm joint [N m] (infinite becomes 1e3)."""
    model = _arm_pinocchio(spec)
    out = {}
    for name in spec.arm_joints:
        limit = float(model.effortLimit[model.joints[model.getJointId(name)].idx_v])
        out[name] = limit if np.isfinite(limit) and limit > 0 else 1e3
    return out


@contextlib.contextmanager
def _stderr_captured() -> Iterator[Callable[[], list[str]]]:
    """Within: what C++ code writes on file descriptor 2 goes to a temporary file; yields a
    function that returns its lines (after the block)."""
    import tempfile

    lines: list[str] = []
    with tempfile.TemporaryFile(mode="w+") as tmp:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(tmp.fileno(), 2)
        try:
            yield lambda: lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            lines.extend(tmp.read().splitlines())


def spec_from_urdf(urdf: str | Path, ee: str, name: str | None = None) -> ArmSpec:
    """Describe an arbitrary URDF: arm joints are the movable joints from the root to ``ee``.

    The home pose is the middle of each joint's range (zero for unbounded joints).
    Raises :class:`FrameNotFoundError` naming the URDF's frames if ``ee`` is absent.
    """
    prepared = prepare_urdf(urdf)
    with _stderr_captured() as said:  # urdfdom prints its complaints on fd 2
        try:
            model = pin.buildModelFromXML(prepared.xml)
        except (ValueError, RuntimeError):  # a joint's missing link, a cycle, ...
            model = None
    if model is None:
        reason = next((line.strip() for line in said() if line.strip()), "no reason given")
        raise UrdfError(f"{urdf}: not a URDF Pinocchio can build a tree from ({reason}); "
                        "every joint needs an existing parent and child link, and the links "
                        "must form a tree") from None
    if not model.existFrame(ee):
        raise FrameNotFoundError(ee, [f.name for f in model.frames if f.name != "universe"])
    joint_id = model.frames[frame_id(model, ee)].parentJoint
    chain = [j for j in model.supports[joint_id] if j != 0]
    if not chain:
        raise UrdfError(f"{urdf}: no movable joint between the root and {ee!r}; an arm needs "
                        "at least one")
    names = tuple(model.names[j] for j in chain)
    home = []
    for j in chain:
        iq = model.joints[j].idx_q
        lo, hi = model.lowerPositionLimit[iq], model.upperPositionLimit[iq]
        home.append(float((lo + hi) / 2) if np.isfinite(lo) and np.isfinite(hi) else 0.0)
    return ArmSpec(name=name or Path(urdf).stem, urdf=str(Path(urdf).resolve()), ee_parent=ee,
                   arm_joints=names, home=tuple(home))
