"""Overlays drawn over the mirrored scene: what the controllers and policies intend.

* end-effector frames of both arms (the kinematic TCP frames, ``/overlays/tcp/<side>``);
* the current PoseTargets (``/overlays/target/<side>``, the origin green for an open gripper
  command, red for a closed one);
* the expert's waypoints per arm as small frames joined by a line, the current one larger
  (``/overlays/waypoints/...``);
* a policy's predicted chunk per arm, a trail of T_p frames joined by a line
  (``/overlays/chunk/<side>``), replaced at every prediction;
* a banner with the episode's status, seed and step (:func:`banner_html`, shown in the GUI
  panel and as a label above the scene).

Every pose is world-frame; quaternions are wxyz.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
import viser

from kinbi.ik.targets import PoseTargets
from kinbi.robots.rig import SIDES
from kinbi.sim.lie import matrix_to_quat
from kinbi.viewer.mirror import send_pose

if TYPE_CHECKING:
    from kinbi.tasks.expert import Waypoint

ROOT = "/overlays"
ARM_RGB = {"left": (40, 110, 230), "right": (235, 120, 20)}
"""Colour of each arm's waypoint and chunk lines."""
OPEN_RGB, CLOSED_RGB = (40, 200, 80), (220, 40, 40)
STATUS_RGB = {"running": "#2f6fdb", "success": "#1f9d4a", "failure": "#c62828",
              "paused": "#6b7280", "recording": "#b45309"}


def se3_arrays(poses: list[pin.SE3]) -> tuple[np.ndarray, np.ndarray]:
    """Positions (N, 3) [m] and wxyz quaternions (N, 4) of a list of poses."""
    if not poses:
        return np.zeros((0, 3)), np.zeros((0, 4))
    return (np.array([T.translation for T in poses]),
            np.array([matrix_to_quat(T.rotation) for T in poses]))


def polyline(points: np.ndarray) -> np.ndarray:
    """Segments (N - 1, 2, 3) joining consecutive points (N, 3); one degenerate segment if
    N < 2 (viser needs at least one)."""
    if len(points) < 2:
        p = points[0] if len(points) else np.zeros(3)
        return np.stack([p, p])[None]
    return np.stack([points[:-1], points[1:]], axis=1)


def banner_html(status: str, text: str) -> str:
    """The banner: a coloured bar with the status word and ``text`` (seed, step, reason)."""
    colour = STATUS_RGB.get(status, "#374151")
    return (f'<div style="background:{colour};color:white;padding:8px 10px;border-radius:6px;'
            f'font-family:sans-serif;font-size:14px;line-height:1.3">'
            f'<b style="text-transform:uppercase">{status}</b><br>{text}</div>')


class _Trail:
    """Frames joined by a line, for one arm (waypoints or a predicted chunk)."""

    def __init__(self, server: viser.ViserServer, name: str, rgb: tuple[int, int, int],
                 axes_length: float):
        scene = server.scene
        self.axes = scene.add_batched_axes(f"{name}/frames", np.array([[1.0, 0, 0, 0]]),
                                           np.zeros((1, 3)), axes_length=axes_length,
                                           axes_radius=axes_length / 12, visible=False)
        self.line = scene.add_line_segments(f"{name}/line", polyline(np.zeros((1, 3))), rgb,
                                            thickness=0.003, visible=False)
        self.count = 0

    def set(self, position: np.ndarray, wxyz: np.ndarray, visible: bool) -> None:
        """Show frames at ``position`` (N, 3) with orientations ``wxyz`` (N, 4)."""
        self.count = len(position)
        if self.count == 0:
            self.axes.visible = self.line.visible = False
            return
        self.axes.batched_positions = position.astype(np.float32)
        self.axes.batched_wxyzs = wxyz.astype(np.float32)
        self.line.points = polyline(position).astype(np.float32)
        self.axes.visible = self.line.visible = visible

    def show(self, visible: bool) -> None:
        self.axes.visible = self.line.visible = visible and self.count > 0


class Overlays:
    """The overlay nodes of one viewer (see the module docstring).

    Attributes:
        visible: per layer (``tcp``, ``targets``, ``waypoints``, ``chunk``), shown or not.
        chunks: predicted chunks drawn so far (one per prediction).
    """

    def __init__(self, server: viser.ViserServer):
        self.server = server
        scene = server.scene
        self.visible = {"tcp": True, "targets": True, "waypoints": True, "chunk": True}
        self.tcp = {s: scene.add_frame(f"{ROOT}/tcp/{s}", axes_length=0.09, axes_radius=0.005)
                    for s in SIDES}
        self.targets = {s: scene.add_frame(f"{ROOT}/target/{s}", axes_length=0.06,
                                           axes_radius=0.003, origin_radius=0.012,
                                           origin_color=OPEN_RGB) for s in SIDES}
        self._gripper = dict.fromkeys(SIDES, -1.0)
        self.waypoints = {s: _Trail(server, f"{ROOT}/waypoints/{s}", ARM_RGB[s], 0.04)
                          for s in SIDES}
        self.current = {s: scene.add_frame(f"{ROOT}/waypoints/current_{s}", axes_length=0.07,
                                           axes_radius=0.004, origin_color=ARM_RGB[s],
                                           visible=False) for s in SIDES}
        self.chunk = {s: _Trail(server, f"{ROOT}/chunk/{s}", ARM_RGB[s], 0.03) for s in SIDES}
        self.label = scene.add_label(f"{ROOT}/banner", "", position=(0.0, 0.0, 0.8),
                                     font_screen_scale=1.2)
        self.chunks = 0
        self._plan_id: int | None = None
        self._chunk_id: int | None = None

    # -------------------------------------------------------------- layers
    def set_visible(self, layer: str, visible: bool) -> None:
        """Show or hide one layer (``tcp``, ``targets``, ``waypoints``, ``chunk``)."""
        self.visible[layer] = visible
        nodes = {"tcp": list(self.tcp.values()), "targets": list(self.targets.values())}
        for node in nodes.get(layer, []):
            node.visible = visible
        if layer == "waypoints":
            for s in SIDES:
                self.waypoints[s].show(visible)
                self.current[s].visible = visible and self.waypoints[s].count > 0
        if layer == "chunk":
            for trail in self.chunk.values():
                trail.show(visible)

    # ------------------------------------------------------------- updates
    def show_tcp(self, position: np.ndarray, wxyz: np.ndarray) -> None:
        """TCP frames at ``position`` (2, 3), ``wxyz`` (2, 4), rows left then right."""
        for i, s in enumerate(SIDES):
            send_pose(self.tcp[s], position[i], wxyz[i])

    def show_targets(self, targets: PoseTargets | None) -> None:
        """The PoseTargets being tracked (hidden if ``None``)."""
        for s in SIDES:
            node = self.targets[s]
            if targets is None:
                node.visible = False
                continue
            T = targets[s].T_world_tcp
            send_pose(node, T.translation, matrix_to_quat(T.rotation))
            g = targets[s].gripper
            if g != self._gripper[s]:
                node.origin_color = OPEN_RGB if g <= 0 else CLOSED_RGB
                self._gripper[s] = g
            node.visible = self.visible["targets"]

    def show_plan(self, plan: list[Waypoint] | None, key: int = 0,
                  current: Waypoint | None = None) -> None:
        """An expert's waypoints (a list of :class:`~kinbi.tasks.expert.Waypoint`) and the
        current one; ``None`` hides them. The trail is resent only when ``key`` (e.g. the
        episode number) changes."""
        if plan is None:
            for s in SIDES:
                self.waypoints[s].set(np.zeros((0, 3)), np.zeros((0, 4)), False)
                self.current[s].visible = False
            self._plan_id = None
            return
        if key != self._plan_id:
            for s in SIDES:
                p, q = se3_arrays([w.arm(s).T_world_tcp for w in plan])
                self.waypoints[s].set(p, q, self.visible["waypoints"])
            self._plan_id = key
        for s in SIDES:
            node = self.current[s]
            if current is None:
                node.visible = False
                continue
            T = current.arm(s).T_world_tcp
            send_pose(node, T.translation, matrix_to_quat(T.rotation))
            node.visible = self.visible["waypoints"]

    def show_chunk(self, chunk: list[PoseTargets] | None, key: int = 0) -> None:
        """A predicted chunk (T_p PoseTargets) as a trail per arm; redrawn only when ``key``
        (the prediction's number) changes; ``None`` hides it."""
        if chunk is None or not chunk:
            for trail in self.chunk.values():
                trail.set(np.zeros((0, 3)), np.zeros((0, 4)), False)
            self._chunk_id = None
            return
        if key == self._chunk_id:
            return
        for s in SIDES:
            p, q = se3_arrays([t[s].T_world_tcp for t in chunk])
            self.chunk[s].set(p, q, self.visible["chunk"])
        self._chunk_id = key
        self.chunks += 1

    def show_banner(self, text: str) -> None:
        self.label.text = text
