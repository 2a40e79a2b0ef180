"""MuJoCo geoms as viser primitives: what each geom of a compiled model looks like.

Each visible geom (groups 0–2, the ones MuJoCo's own viewer shows, with alpha > 0) becomes
one :class:`GeomVisual`: a primitive for boxes, spheres, ellipsoids and cylinders, a
triangle mesh for meshes (the model's own ``mesh_vert``/``mesh_face``), capsules and
planes. Poses are relative to the geom's body (``geom_pos``, ``geom_quat``, wxyz), so a
viewer moves bodies only. Height fields and SDF geoms are reported as unsupported.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

VISIBLE_GROUPS = 3
"""Geoms of groups 0, 1, 2 are shown (MuJoCo's default ``geomgroup`` visibility)."""
PLANE_EXTENT = 2.0
"""Half extent [m] drawn for an infinite plane (size 0)."""

_T = mujoco.mjtGeom


@dataclass(frozen=True)
class GeomVisual:
    """One geom as the viewer draws it.

    Attributes:
        geom: the geom id.
        name: node name (the geom's name, or ``geom<id>``).
        body: id of the body it is attached to.
        kind: ``box``, ``sphere``, ``ellipsoid``, ``cylinder`` or ``mesh``.
        size: box: full extents (3,) [m]; sphere: (radius,); ellipsoid: semi-axes (3,);
            cylinder: (radius, full height); mesh: unused (empty).
        vertices: mesh only, (V, 3) float32 in the geom frame [m].
        faces: mesh only, (F, 3) uint32 vertex indices.
        rgb: colour, 0–255 each.
        opacity: alpha in (0, 1].
        position: (3,) geom position in its body frame [m].
        wxyz: (4,) geom orientation in its body frame.
    """

    geom: int
    name: str
    body: int
    kind: str
    size: tuple[float, ...]
    vertices: np.ndarray | None
    faces: np.ndarray | None
    rgb: tuple[int, int, int]
    opacity: float
    position: np.ndarray
    wxyz: np.ndarray


def geom_rgba(model: mujoco.MjModel, g: int) -> np.ndarray:
    """(4,) RGBA in [0, 1]: the material's colour if the geom has one, else its own."""
    mat = int(model.geom_matid[g])
    return np.array(model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g], dtype=float)


def rgb255(rgba: np.ndarray) -> tuple[int, int, int]:
    """The colour of an RGBA (4,) in [0, 1] as 0–255 integers (clipped, rounded)."""
    r, g, b = (int(round(255 * c)) for c in np.clip(rgba[:3], 0.0, 1.0))
    return r, g, b


def capsule_mesh(radius: float, half_length: float, segments: int = 24,
                 rings: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """A closed capsule along z: a cylinder of half-length ``half_length`` [m] with
    hemispherical caps of ``radius`` [m]. Returns vertices (V, 3) and outward triangles
    (F, 3)."""
    # latitude rings from below the north pole to above the south pole; the top hemisphere
    # is shifted up by half_length, the bottom one down (the two equators bound the side)
    step = (np.pi / 2) / rings
    lat = np.concatenate([step * np.arange(1, rings + 1), np.pi / 2 + step * np.arange(rings)])
    shift = np.r_[np.full(rings, half_length), np.full(rings, -half_length)]
    lon = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    n = len(lat)
    ring = np.stack([radius * np.sin(lat)[:, None] * np.cos(lon),
                     radius * np.sin(lat)[:, None] * np.sin(lon),
                     np.broadcast_to((radius * np.cos(lat) + shift)[:, None], (n, segments))],
                    axis=-1).reshape(-1, 3)
    top, bottom = n * segments, n * segments + 1
    verts = np.vstack([ring, [[0, 0, half_length + radius], [0, 0, -half_length - radius]]])
    faces = []
    for j in range(segments):
        k = (j + 1) % segments
        faces.append((top, j, k))
        for i in range(n - 1):
            a, b = i * segments + j, i * segments + k
            faces += [(a, a + segments, b), (b, a + segments, b + segments)]
        last = (n - 1) * segments
        faces.append((last + j, bottom, last + k))
    return verts.astype(np.float32), np.array(faces, dtype=np.uint32)


def plane_mesh(half_x: float, half_y: float) -> tuple[np.ndarray, np.ndarray]:
    """A rectangle in the xy-plane facing +z: vertices (4, 3), triangles (2, 3)."""
    v = np.array([[-half_x, -half_y, 0], [half_x, -half_y, 0], [half_x, half_y, 0],
                  [-half_x, half_y, 0]], dtype=np.float32)
    return v, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)


def geom_visuals(model: mujoco.MjModel) -> tuple[list[GeomVisual], list[str]]:
    """Every visible geom of ``model`` as a :class:`GeomVisual`, and the names of visible
    geoms of unsupported types (height fields, SDFs)."""
    out: list[GeomVisual] = []
    unsupported: list[str] = []
    for g in range(model.ngeom):
        rgba = geom_rgba(model, g)
        if model.geom_group[g] >= VISIBLE_GROUPS or rgba[3] <= 0.0:
            continue
        name = model.geom(g).name or f"geom{g}"
        size = model.geom_size[g]
        kind: str | None = None
        dims: tuple[float, ...] = ()
        verts: np.ndarray | None = None
        faces: np.ndarray | None = None
        t = model.geom_type[g]
        if t == _T.mjGEOM_BOX:
            kind, dims = "box", tuple(2.0 * size)
        elif t == _T.mjGEOM_SPHERE:
            kind, dims = "sphere", (float(size[0]),)
        elif t == _T.mjGEOM_ELLIPSOID:
            kind, dims = "ellipsoid", tuple(size)
        elif t == _T.mjGEOM_CYLINDER:
            kind, dims = "cylinder", (float(size[0]), 2.0 * float(size[1]))
        elif t == _T.mjGEOM_CAPSULE:
            kind = "mesh"
            verts, faces = capsule_mesh(float(size[0]), float(size[1]))
        elif t == _T.mjGEOM_PLANE:
            kind = "mesh"
            verts, faces = plane_mesh(size[0] or PLANE_EXTENT, size[1] or PLANE_EXTENT)
        elif t == _T.mjGEOM_MESH:
            m = int(model.geom_dataid[g])
            v0, nv = model.mesh_vertadr[m], model.mesh_vertnum[m]
            f0, nf = model.mesh_faceadr[m], model.mesh_facenum[m]
            kind = "mesh"
            verts = np.array(model.mesh_vert[v0:v0 + nv], dtype=np.float32)
            faces = np.array(model.mesh_face[f0:f0 + nf], dtype=np.uint32)
        if kind is None:
            unsupported.append(name)
            continue
        out.append(GeomVisual(
            geom=g, name=name, body=int(model.geom_bodyid[g]), kind=kind,
            size=tuple(float(x) for x in dims), vertices=verts, faces=faces,
            rgb=rgb255(rgba),
            opacity=float(rgba[3]), position=np.array(model.geom_pos[g]),
            wxyz=np.array(model.geom_quat[g])))
    return out, unsupported
