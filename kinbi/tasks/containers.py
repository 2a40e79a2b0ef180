"""Open boxes: the containers of the pick-place, transport and place-ball tasks.

A box is a mocap body (immovable, its pose part of the MuJoCo state, so episodes can place
it anywhere) made of a floor plate and four walls. Box frame: origin at the centre of the
floor's top face, +x along the inner length, z up.
"""

from __future__ import annotations

from dataclasses import dataclass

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
