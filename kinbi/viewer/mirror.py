"""SceneMirror: every visible MuJoCo geom as a viser node, moved body by body.

Each body with visible geoms becomes a frame node ``/scene/<body name>`` (MuJoCo names such
as ``left/panda_link3`` nest under ``/scene/left``) holding its geoms at their fixed
body-frame poses, so a simulation step costs one position and one orientation message per
body that moved, never a geometry upload. :meth:`SceneMirror.show` sends all of them as one
atomic batch; bodies that did not move (the table, the arm bases) send nothing.
"""

from __future__ import annotations

from typing import TypedDict

import mujoco
import numpy as np
import viser
from viser import _messages

from kinbi.viewer.geoms import GeomVisual, geom_visuals

ROOT = "/scene"
MOVE_TOL = 1e-6
"""A body whose position [m] or quaternion entries change less than this is not resent."""


class BodyPoses:
    """World poses of the mirrored bodies: positions (N, 3) [m], wxyz quaternions (N, 4)."""

    __slots__ = ("position", "wxyz")

    def __init__(self, position: np.ndarray, wxyz: np.ndarray) -> None:
        self.position = position
        self.wxyz = wxyz

    def interpolate(self, other: BodyPoses, alpha: float) -> BodyPoses:
        """The poses a fraction ``alpha`` in [0, 1] of the way to ``other`` (linear in
        position, normalised linear in the quaternion along the shorter arc)."""
        if alpha >= 1.0:
            return other
        if alpha <= 0.0:
            return self
        q1 = other.wxyz * np.sign(np.sum(self.wxyz * other.wxyz, axis=1, keepdims=True) + 1e-300)
        q = (1 - alpha) * self.wxyz + alpha * q1
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        return BodyPoses((1 - alpha) * self.position + alpha * other.position, q)


def send_pose(handle: viser.SceneNodeHandle, position: np.ndarray, wxyz: np.ndarray) -> None:
    """Set a node's pose: position (3,) [m], unit quaternion wxyz (4,).

    viser's public setters compare every value with ``numpy.allclose`` first (about 0.15 ms
    each); the mirror already sends only what moved, so it queues the two messages itself
    when this viser version has the internals for it, and uses the setters otherwise.
    """
    impl = getattr(handle, "_impl", None)
    queue = getattr(getattr(impl, "api", None), "_queue_scene_message", None)
    if (queue is None or impl is None or not hasattr(impl, "position")
            or not hasattr(impl, "wxyz")):
        handle.position = position
        handle.wxyz = wxyz
        return
    p = (float(position[0]), float(position[1]), float(position[2]))
    q = (float(wxyz[0]), float(wxyz[1]), float(wxyz[2]), float(wxyz[3]))
    impl.position[:] = p
    impl.wxyz[:] = q
    queue(_messages.SetPositionMessage(impl.name, p))
    queue(_messages.SetOrientationMessage(impl.name, q))


class _Placement(TypedDict):
    """The keyword arguments every geom node shares (colour, opacity, pose in its body)."""

    color: tuple[int, int, int]
    opacity: float | None
    position: np.ndarray
    wxyz: np.ndarray


def _xyz(size: tuple[float, ...]) -> tuple[float, float, float]:
    """The three entries of a box's extents or an ellipsoid's semi-axes."""
    return size[0], size[1], size[2]


def _node_name(name: str) -> str:
    return f"{ROOT}/{name}" if name else f"{ROOT}/world"


class SceneMirror:
    """The viser side of one compiled MuJoCo model (see the module docstring).

    Attributes:
        bodies: ids (N,) of the mirrored bodies, the order of :class:`BodyPoses` rows.
        node_names: names of every node the mirror created (bodies and geoms).
        unsupported: visible geoms that are not drawn (height fields, SDFs).
    """

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self.model: mujoco.MjModel | None = None
        self.bodies = np.zeros(0, dtype=int)
        self.node_names: list[str] = []
        self.unsupported: list[str] = []
        self._body_handles: list[viser.FrameHandle] = []
        self._handles: list[viser.SceneNodeHandle] = []
        self._sent: BodyPoses | None = None
        self.messages = 0
        """Pose messages sent since construction (two per moved body per :meth:`show`)."""

    # ---------------------------------------------------------------- build
    def build(self, model: mujoco.MjModel) -> None:
        """(Re)create the nodes for ``model`` (after a scene rebuild, e.g. new geometry)."""
        self.clear()
        self.model = model
        visuals, self.unsupported = geom_visuals(model)
        by_body: dict[int, list[GeomVisual]] = {}
        for v in visuals:
            by_body.setdefault(v.body, []).append(v)
        scene = self.server.scene
        made: set[str] = set()
        self.bodies = np.array(sorted(by_body), dtype=int)
        for b in self.bodies:
            name = _node_name(model.body(int(b)).name)
            parts = name.split("/")
            for i in range(2, len(parts)):  # explicit parents: /scene, /scene/left, ...
                parent = "/".join(parts[:i])
                if parent not in made:
                    self._add(scene.add_frame(parent, show_axes=False), parent)
                    made.add(parent)
            body = scene.add_frame(name, show_axes=False)
            self._add(body, name)
            made.add(name)
            self._body_handles.append(body)
            for v in by_body[int(b)]:
                self._add(self._geom_node(f"{name}/{v.name}", v), f"{name}/{v.name}")

    def _add(self, handle: viser.SceneNodeHandle, name: str) -> None:
        self._handles.append(handle)
        self.node_names.append(name)

    def _geom_node(self, name: str, v: GeomVisual) -> viser.SceneNodeHandle:
        scene = self.server.scene
        opacity = v.opacity if v.opacity < 1.0 else None
        common = _Placement(color=v.rgb, opacity=opacity, position=v.position, wxyz=v.wxyz)
        if v.kind == "box":
            return scene.add_box(name, dimensions=_xyz(v.size), **common)
        if v.kind == "sphere":
            return scene.add_icosphere(name, radius=v.size[0], subdivisions=3, **common)
        if v.kind == "ellipsoid":
            return scene.add_icosphere(name, radius=1.0, subdivisions=3, scale=_xyz(v.size),
                                       **common)
        if v.kind == "cylinder":
            return scene.add_cylinder(name, radius=v.size[0], height=v.size[1], **common)
        assert v.vertices is not None and v.faces is not None  # geom_visuals: a mesh has both
        return scene.add_mesh_simple(name, v.vertices, v.faces, side="double", **common)

    def clear(self) -> None:
        """Remove every node of the mirror."""
        for handle in reversed(self._handles):
            handle.remove()
        self._handles, self._body_handles, self.node_names = [], [], []
        self._sent = None
        self.bodies = np.zeros(0, dtype=int)

    # --------------------------------------------------------------- update
    def capture(self, data: mujoco.MjData) -> BodyPoses:
        """Current world poses of the mirrored bodies (copies)."""
        return BodyPoses(data.xpos[self.bodies].copy(), data.xquat[self.bodies].copy())

    def show(self, poses: BodyPoses) -> int:
        """Move the body nodes to ``poses`` in one atomic batch; returns the number of bodies
        sent (those that moved by more than :data:`MOVE_TOL` since the last call)."""
        if self._sent is None:
            moved = np.arange(len(self.bodies))
        else:
            moved = np.flatnonzero(
                (np.abs(poses.position - self._sent.position).max(axis=1) > MOVE_TOL)
                | (np.abs(poses.wxyz - self._sent.wxyz).max(axis=1) > MOVE_TOL))
        if len(moved):
            with self.server.atomic():
                for i in moved:
                    send_pose(self._body_handles[i], poses.position[i], poses.wxyz[i])
            self.messages += 2 * len(moved)
        if self._sent is None:
            self._sent = BodyPoses(poses.position.copy(), poses.wxyz.copy())
        else:
            self._sent.position[moved] = poses.position[moved]
            self._sent.wxyz[moved] = poses.wxyz[moved]
        return len(moved)
