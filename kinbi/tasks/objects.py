"""Task objects built parametrically with ``MjSpec``: free bodies made of boxes and cylinders.

Every object is one body with a free joint (or a fixed body for stands) whose geoms share a
:class:`ContactSpec`, so a task that needs particular contact settings (friction, solref,
condim, margin) states them per object instead of changing global options.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError
from kinbi.robots.spec import TCP_FRAME


@dataclass(frozen=True)
class ContactSpec:
    """Contact parameters applied to every geom of an object.

    Attributes:
        friction: sliding, torsional, rolling friction coefficients.
        condim: contact dimensionality (3: sliding friction only; 4: + torsional; 6: + rolling).
        solref: MuJoCo (timeconst [s], dampratio); smaller timeconst = stiffer contact
            (keep timeconst >= 2 physics steps, 0.004 s).
        solimp: MuJoCo impedance (dmin, dmax, width [m], midpoint, power); dmax near 1
            limits penetration under a gripper's squeeze.
        margin: distance [m] at which contacts become active.
        density: material density [kg/m³] for the geoms' masses.
    """

    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001)
    condim: int = 4
    solref: tuple[float, float] = (0.01, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.9, 0.95, 0.001, 0.5, 2.0)
    margin: float = 0.0
    density: float = 500.0

    def __post_init__(self) -> None:
        if self.condim not in (1, 3, 4, 6):
            raise ConfigError(f"condim must be 1, 3, 4 or 6, got {self.condim}")
        if min(self.friction) < 0 or self.density <= 0 or self.solref[0] < 0.004:
            raise ConfigError(f"invalid contact settings: {self}")

    def apply(self, geom: mujoco.MjsGeom) -> None:
        geom.friction = list(self.friction)
        geom.condim = self.condim
        geom.solref = list(self.solref)
        geom.solimp = list(self.solimp)
        geom.margin = self.margin
        geom.density = self.density


def add_box(body: mujoco.MjsBody, name: str, half: tuple[float, float, float],
            pos: tuple[float, float, float], contact: ContactSpec,
            rgba: tuple[float, float, float, float]) -> mujoco.MjsGeom:
    """A box geom of half-extents ``half`` [m] at ``pos`` in the body frame."""
    if min(half) <= 0:
        raise ConfigError(f"box {name!r} needs positive half-extents, got {half}")
    geom = body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half),
                         pos=list(pos), rgba=list(rgba))
    contact.apply(geom)
    return geom


def add_free_body(spec: mujoco.MjSpec, name: str) -> mujoco.MjsBody:
    """A body with a free joint named ``name`` (pose set at reset)."""
    body = spec.worldbody.add_body(name=name)
    body.add_freejoint(name=name)
    return body


def free_joint_qpos(model: mujoco.MjModel, name: str) -> slice:
    """qpos slice (7: position, wxyz quaternion) of the free joint ``name``."""
    adr = model.jnt_qposadr[model.joint(name).id]
    return slice(adr, adr + 7)


def free_joint_qvel(model: mujoco.MjModel, name: str) -> slice:
    adr = model.jnt_dofadr[model.joint(name).id]
    return slice(adr, adr + 6)


def set_free_pose(model: mujoco.MjModel, data: mujoco.MjData, name: str, pos: np.ndarray,
                  quat_wxyz: np.ndarray) -> None:
    """Place a free body at rest at ``pos`` [m], ``quat_wxyz``."""
    data.qpos[free_joint_qpos(model, name)] = np.concatenate([pos, quat_wxyz])
    data.qvel[free_joint_qvel(model, name)] = 0.0


def tcp_body(spec: mujoco.MjSpec, side: str) -> tuple[mujoco.MjsBody, pin.SE3]:
    """The body carrying ``side``'s TCP site and the site's pose in it."""
    site = spec.site(f"{side}/{TCP_FRAME}")
    if site is None:
        raise ConfigError(f"scene has no TCP site for the {side} arm")
    w, x, y, z = site.quat
    return site.parent, pin.SE3(pin.Quaternion(w, x, y, z).normalized().toRotationMatrix(),
                                np.array(site.pos, dtype=float))


def add_tool_geom(spec: mujoco.MjSpec, side: str, name: str, geom_type: mujoco.mjtGeom,
                  size: tuple[float, ...], T_tcp_geom: pin.SE3, contact: ContactSpec,
                  rgba: tuple[float, float, float, float]) -> mujoco.MjsGeom:
    """A geom rigidly attached to an arm's TCP (a tool replacing the gripper).

    Tools are attached to the arm, not simulated as free objects; give them a small
    ``contact.density`` so that the arm's dynamics (known to Pinocchio) stay unchanged.
    """
    body, T_body_tcp = tcp_body(spec, side)
    T = T_body_tcp * T_tcp_geom
    quat = pin.Quaternion(T.rotation)
    geom = body.add_geom(name=name, type=geom_type, size=list(size),
                         pos=T.translation.tolist(), quat=[quat.w, quat.x, quat.y, quat.z],
                         rgba=list(rgba))
    contact.apply(geom)
    return geom


def add_tool_site(spec: mujoco.MjSpec, side: str, name: str, T_tcp_site: pin.SE3) -> None:
    """A site rigidly attached to an arm's TCP at ``T_tcp_site``."""
    body, T_body_tcp = tcp_body(spec, side)
    T = T_body_tcp * T_tcp_site
    quat = pin.Quaternion(T.rotation)
    body.add_site(name=name, pos=T.translation.tolist(), quat=[quat.w, quat.x, quat.y, quat.z],
                  size=[0.005, 0.005, 0.005], group=4)


def site_pose(model: mujoco.MjModel, data: mujoco.MjData, name: str) -> pin.SE3:
    """World pose of site ``name`` (after kinematics)."""
    i = model.site(name).id
    return pin.SE3(data.site_xmat[i].reshape(3, 3).copy(), data.site_xpos[i].copy())


def body_pose(model: mujoco.MjModel, data: mujoco.MjData, name: str) -> pin.SE3:
    """World pose of body ``name`` (after kinematics)."""
    i = model.body(name).id
    return pin.SE3(data.xmat[i].reshape(3, 3).copy(), data.xpos[i].copy())
