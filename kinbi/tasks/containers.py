"""Containers: the open boxes of the pick-place, transport and place-ball tasks and the
hinged bin of ``hinged_bin``.

A box is a mocap body (immovable, its pose part of the MuJoCo state, so episodes can place
it anywhere) made of a floor plate and four walls. Box frame: origin at the centre of the
floor's top face, +x along the inner length, z up. The hinged bin is an open box whose
back wall carries a lid on a hinge (:class:`BinSpec`, :class:`LidSpec`,
:func:`build_hinged_bin`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypedDict

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError
from kinbi.sim.lie import matrix_to_quat
from kinbi.tasks.objects import ContactSpec, add_box


@dataclass(frozen=True)
class OpenBoxSpec:
    """An open box [m].

    Attributes:
        inner: inner length (x) and width (y).
        height: wall height above the floor's top face.
        wall: wall and floor thickness.
        contact: contact settings of every box geom.
        rgba: colour.
    """

    inner: tuple[float, float] = (0.36, 0.15)
    height: float = 0.05
    wall: float = 0.01
    contact: ContactSpec = ContactSpec(friction=(1.0, 0.005, 0.0001))
    rgba: tuple[float, float, float, float] = (0.3, 0.55, 0.35, 1.0)

    def __post_init__(self) -> None:
        if min(self.inner) <= 0 or self.height <= 0 or self.wall <= 0:
            raise ConfigError(f"box sizes must be > 0, got {self}")


def build_open_box(spec: mujoco.MjSpec, name: str, box: OpenBoxSpec) -> mujoco.MjsBody:
    """A mocap box ``name`` with geoms ``{name}_floor`` and ``{name}_wall_{px,nx,py,ny}``."""
    body = spec.worldbody.add_body(name=name, mocap=True)
    (lx, ly), h, w = (box.inner[0] / 2, box.inner[1] / 2), box.height, box.wall
    add_box(body, f"{name}_floor", (lx + w, ly + w, w / 2), (0, 0, -w / 2), box.contact,
            box.rgba)
    add_box(body, f"{name}_wall_px", (w / 2, ly + w, h / 2), (lx + w / 2, 0, h / 2),
            box.contact, box.rgba)
    add_box(body, f"{name}_wall_nx", (w / 2, ly + w, h / 2), (-lx - w / 2, 0, h / 2),
            box.contact, box.rgba)
    add_box(body, f"{name}_wall_py", (lx, w / 2, h / 2), (0, ly + w / 2, h / 2),
            box.contact, box.rgba)
    add_box(body, f"{name}_wall_ny", (lx, w / 2, h / 2), (0, -ly - w / 2, h / 2),
            box.contact, box.rgba)
    return body


def box_floor_z(box: OpenBoxSpec) -> float:
    """Height of the box frame (the floor's top face) above what the box stands on [m]."""
    return box.wall


def set_mocap_pose(model: mujoco.MjModel, data: mujoco.MjData, name: str, T: pin.SE3) -> None:
    """Move the mocap body ``name`` to ``T`` (world)."""
    i = model.body_mocapid[model.body(name).id]
    if i < 0:
        raise ConfigError(f"body {name!r} is not a mocap body")
    data.mocap_pos[i] = T.translation
    data.mocap_quat[i] = matrix_to_quat(T.rotation)


def mocap_pose(model: mujoco.MjModel, data: mujoco.MjData, name: str) -> pin.SE3:
    i = model.body_mocapid[model.body(name).id]
    w, x, y, z = data.mocap_quat[i]
    return pin.SE3(pin.Quaternion(w, x, y, z).normalized().toRotationMatrix(),
                   data.mocap_pos[i].copy())


def inside(T_world_box: pin.SE3, box: OpenBoxSpec, points: np.ndarray,
           margin: float = 0.0) -> bool:
    """Whether every point (n, 3) lies within the box's inner volume (up to the wall top),
    shrunk by ``margin`` [m] horizontally."""
    local = (np.atleast_2d(points) - T_world_box.translation) @ T_world_box.rotation
    lx, ly = box.inner[0] / 2 - margin, box.inner[1] / 2 - margin
    return bool(np.all((np.abs(local[:, 0]) <= lx) & (np.abs(local[:, 1]) <= ly)
                       & (local[:, 2] >= -1e-3) & (local[:, 2] <= box.height)))


def footprints_apart(a: tuple[pin.SE3, np.ndarray, np.ndarray],
                     b: tuple[pin.SE3, np.ndarray, np.ndarray], margin: float) -> bool:
    """Whether two footprints on the table are more than ``margin`` [m] apart.

    Each footprint is (pose, lower corner (2,), upper corner (2,)): a rectangle in the
    pose's xy plane. Separating-axis test on the four edge normals, in the world xy plane.
    """
    def corners(fp):
        T, lo, hi = fp
        local = np.array([[lo[0], lo[1], 0], [hi[0], lo[1], 0], [hi[0], hi[1], 0],
                          [lo[0], hi[1], 0]], dtype=float)
        return (local @ T.rotation.T + T.translation)[:, :2]

    ca, cb = corners(a), corners(b)
    for T in (a[0], b[0]):
        for axis in (T.rotation[:2, 0], T.rotation[:2, 1]):
            n = axis / np.linalg.norm(axis)
            pa, pb = ca @ n, cb @ n
            if pa.min() > pb.max() + margin or pb.min() > pa.max() + margin:
                return True
    return False


class SolverSettings(TypedDict):
    """A :class:`~kinbi.tasks.objects.ContactSpec`'s MuJoCo solver fields, as keywords."""

    solref: tuple[float, float]
    solimp: tuple[float, float, float, float, float]


STIFF = SolverSettings(solref=(0.004, 1.0), solimp=(0.95, 0.99, 0.001, 0.5, 2.0))
"""Stiff contact (4 ms time constant, dmax 0.99): a gripper's squeeze barely sinks in."""


@dataclass(frozen=True)
class BinSpec:
    """The bin [m]: an open box (mocap) whose back wall carries the lid's hinge.

    Attributes:
        inner: inner length (bin x, front to back) and width (bin y). The hammer, at most
            19 cm long and 9 cm across its head, fits with 6 cm to spare along the bin and
            2 cm on either side of the head.
        height: wall height above the floor's top face: 1 cm more than the thickest
            hammer, so a closed lid rests clear of the hammer.
        wall: wall and floor thickness.
        region: centre of the 10 × 10 cm square (rig frame x, y) of the floor centre.
        half_range: half side of that square.
        yaw: nominal yaw [rad] of the bin x axis (90°: the hinge toward the left arm).
        yaw_range: the yaw is drawn in ``yaw ± yaw_range``.
        contact: every bin geom: friction 1.0 with condim 4 so that a dropped hammer stops
            where it lands, stiff like the hammer's handle.
    """

    inner: tuple[float, float] = (0.25, 0.13)
    height: float = 0.05
    wall: float = 0.01
    region: tuple[float, float] = (0.19, 0.02)
    half_range: float = 0.05
    yaw: float = np.pi / 2
    yaw_range: float = np.pi / 8
    contact: ContactSpec = ContactSpec(friction=(1.0, 0.005, 0.0001), condim=4, **STIFF)
    rgba: tuple[float, float, float, float] = (0.3, 0.55, 0.35, 1.0)

    @property
    def box(self) -> OpenBoxSpec:
        return OpenBoxSpec(inner=self.inner, height=self.height, wall=self.wall,
                           contact=self.contact, rgba=self.rgba)

    @property
    def outer_half(self) -> tuple[float, float]:
        return self.inner[0] / 2 + self.wall, self.inner[1] / 2 + self.wall


@dataclass(frozen=True)
class LidSpec:
    """The hinged lid [m, rad] and its handle.

    Attributes:
        thickness: plate thickness; the plate covers the bin's outer top.
        max_angle: upper end of the hinge range (0 = closed). Below 90° gravity always
            turns the lid shut, so the lid does not stay open on its own.
        damping: hinge damping [N m s/rad]. The lid (0.20 kg; 0.30 N m gravity torque when
            closed; 6.1e-3 kg m² about the hinge) let go of at 65° swings shut in 0.7 s and
            meets its limit at 2.4 rad/s (0.65 m/s at the free edge) instead of 4.8 rad/s
            with 0.05 N m s/rad; the arm opening it feels < 0.6 N of it at the handle.
        armature: hinge armature [kg m²] (a sixth of the lid's inertia): keeps the joint
            well conditioned while a gripper holds the handle.
        limit_solref: solref of the hinge limit (time constant [s], damping ratio): stiffer
            than MuJoCo's 20 ms default, so the closed lid sags < 0.1° into its limit. Lid and
            bin are parent and child bodies, which MuJoCo never collides; the closed lid
            rests on its hinge limit, level with the wall tops.
        closed_angle: the lid counts as closed below this angle.
        handle_half: half-extents of the handle's stem, a block standing on the plate (lid
            x: along the plate toward the hinge, 5 cm, so that the finger pads (1.8 cm)
            may slide a little along it; lid y: the pinch dimension along the hinge axis;
            lid z: height).
        knob_half: half-extents of the knob on top of the stem, wider than the stem along
            the pinch dimension (7 mm each side) and narrower than the gap between the
            closed fingers above their pads: a hand pulling away from the lid catches its
            finger pads under the knob instead of sliding off the stem.
        handle_inset: distance from the free edge to the handle centre.
        contact: plate contacts (hammer and fingers), density 500 kg/m³.
        handle_contact: stem and knob: stiff (a 14 N squeeze sinks < 0.5 mm in) with
            friction 1.2 and condim 4, like the hammer handle.
    """

    thickness: float = 0.008
    max_angle: float = np.deg2rad(70.0)
    damping: float = 0.12
    armature: float = 0.001
    limit_solref: tuple[float, float] = (0.005, 1.0)
    closed_angle: float = np.deg2rad(3.0)
    handle_half: tuple[float, float, float] = (0.025, 0.015, 0.02)
    knob_half: tuple[float, float, float] = (0.025, 0.022, 0.003)
    handle_inset: float = 0.03
    contact: ContactSpec = ContactSpec(friction=(1.0, 0.005, 0.0001), condim=4, **STIFF,
                                       density=500.0)
    handle_contact: ContactSpec = ContactSpec(friction=(1.2, 0.01, 0.0001), condim=4,
                                              **STIFF, density=500.0)
    rgba: tuple[float, float, float, float] = (0.35, 0.45, 0.7, 1.0)


def build_hinged_bin(spec: mujoco.MjSpec, name: str, bin_spec: BinSpec,
                     lid: LidSpec) -> None:
    """Mocap bin ``name`` (geoms as :func:`~kinbi.tasks.containers.build_open_box`) with
    the lid body ``{name}_lid`` on hinge ``{name}_hinge``: plate ``{name}_lid``, handle stem
    ``{name}_handle`` (site ``{name}_handle`` at its centre) and knob ``{name}_knob``."""
    body = build_open_box(spec, name, bin_spec.box)
    ox, oy = bin_spec.outer_half
    lid_body = body.add_body(name=f"{name}_lid", pos=[ox, 0.0, bin_spec.height])
    # the joint range is read in the compiler's angle unit (MjSpec's default: degrees)
    unit = np.rad2deg(1.0) if spec.compiler.degree else 1.0
    lid_body.add_joint(name=f"{name}_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0],
                       range=[0.0, lid.max_angle * unit], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                       damping=lid.damping, armature=lid.armature,
                       solref_limit=list(lid.limit_solref))
    t = lid.thickness
    add_box(lid_body, f"{name}_lid", (ox, oy, t / 2), (-ox, 0.0, t / 2), lid.contact, lid.rgba)
    hx, hy, hz = lid.handle_half
    centre = (-2 * ox + lid.handle_inset, 0.0, t + hz)
    add_box(lid_body, f"{name}_handle", (hx, hy, hz), centre, lid.handle_contact,
            (0.85, 0.75, 0.2, 1.0))
    kx, ky, kz = lid.knob_half
    add_box(lid_body, f"{name}_knob", (kx, ky, kz), (centre[0], 0.0, t + 2 * hz + kz),
            lid.handle_contact, (0.85, 0.75, 0.2, 1.0))
    lid_body.add_site(name=f"{name}_handle", pos=list(centre), size=[0.005] * 3, group=4)
