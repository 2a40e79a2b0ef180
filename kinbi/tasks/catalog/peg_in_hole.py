"""``peg_in_hole`` (thesis A.1): a peg on one arm, a plate with a square hole on the other.

The tools replace the grippers (the fingers stay closed; 12-value action). The left arm
carries a cylindrical peg along its TCP's approach axis; the right arm carries a square
plate with a square hole on a rod, the hole 15 cm ahead of and 6 cm beside its TCP so that
the peg can pass the plate without meeting the right hand. Success: the peg is pushed
through the hole by at least half its length (its midpoint past the plate, inside the hole).
Randomisation: N(0, 0.02) joint noise only.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.sim.lie import matrix_to_quat
from kinbi.tasks.base import BimanualTask, PoseFeature, TaskDef
from kinbi.tasks.expert import ArmWaypoint, Waypoint
from kinbi.tasks.objects import ContactSpec, add_tool_geom, add_tool_site, site_pose
from kinbi.tasks.registry import register_task

BOX = mujoco.mjtGeom.mjGEOM_BOX


@dataclass(frozen=True)
class PegHoleSpec:
    """Dimensions [m]."""

    peg_radius: float = 0.012
    peg_length: float = 0.16
    peg_offset: float = 0.02          # gap between the TCP and the peg's base
    plate_half: float = 0.07
    hole_half: float = 0.02
    plate_thickness: float = 0.01
    plate_ahead: float = 0.15         # hole centre along the right TCP's z
    plate_aside: float = 0.06         # hole centre along the right TCP's x
    contact: ContactSpec = ContactSpec(friction=(0.5, 0.005, 0.0001), density=1.0)


def align_z(R: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The rotation closest to ``R`` whose z axis is ``z`` (unit): R rotated about z_R × z."""
    axis = np.cross(R[:, 2], z)
    angle = np.arctan2(np.linalg.norm(axis), R[:, 2] @ z)
    if np.linalg.norm(axis) < 1e-12:
        return R.copy() if angle < 1.0 else pin.exp3(np.pi * R[:, 0]) @ R
    return pin.exp3(axis / np.linalg.norm(axis) * angle) @ R


class PegInHoleTask(TaskDef):
    name = "peg_in_hole"
    prompt = ("Push the peg held by one arm through the square hole of the plate held by the "
              "other.")
    horizon = 150
    grippers = False
    separation = 1.5  # peg, plate and both hands span ~0.8 m between the wrists

    def __init__(self, dims: PegHoleSpec = PegHoleSpec()):
        self.dims = dims

    def build(self, spec: mujoco.MjSpec) -> None:
        d = self.dims
        c, red, green = d.contact, (0.8, 0.2, 0.2, 1.0), (0.2, 0.7, 0.3, 1.0)
        peg_center = d.peg_offset + d.peg_length / 2
        add_tool_geom(spec, "left", "peg", mujoco.mjtGeom.mjGEOM_CYLINDER,
                      (d.peg_radius, d.peg_length / 2, 0.0),
                      pin.SE3(np.eye(3), np.array([0, 0, peg_center])), c, green)
        add_tool_site(spec, "left", "peg", pin.SE3(np.eye(3), np.array([0, 0, peg_center])))
        # plate frame: origin at the hole centre, z along the right TCP's z
        T_tcp_hole = pin.SE3(np.eye(3), np.array([d.plate_aside, 0.0, d.plate_ahead]))
        P, h, t = d.plate_half, d.hole_half, d.plate_thickness / 2
        bars = {  # (centre x, centre y), (half x, half y) in the hole frame
            "top": (((P + h) / 2, 0.0), ((P - h) / 2, P)),
            "bottom": ((-(P + h) / 2, 0.0), ((P - h) / 2, P)),
            "side_a": ((0.0, (P + h) / 2), (h, (P - h) / 2)),
            "side_b": ((0.0, -(P + h) / 2), (h, (P - h) / 2)),
        }
        for label, ((cx, cy), (hx, hy)) in bars.items():
            add_tool_geom(spec, "right", f"plate_{label}", BOX, (hx, hy, t),
                          T_tcp_hole * pin.SE3(np.eye(3), np.array([cx, cy, 0.0])), c, red)
        rod_half = (d.plate_ahead - t) / 2
        add_tool_geom(spec, "right", "plate_rod", BOX, (0.008, 0.008, rod_half),
                      pin.SE3(np.eye(3), np.array([0.0, 0.0, rod_half])), c, red)
        add_tool_site(spec, "right", "hole", T_tcp_hole)

    def randomize(self, model, data, rng, T_world_task) -> None:
        self._T_world_task = T_world_task

    def observe(self, model, data) -> dict[str, np.ndarray]:
        hole, peg = site_pose(model, data, "hole"), site_pose(model, data, "peg")
        return {"hole_pos": hole.translation, "hole_quat": matrix_to_quat(hole.rotation),
                "peg_pos": peg.translation, "peg_quat": matrix_to_quat(peg.rotation)}

    def poses(self, model, data) -> dict[str, PoseFeature]:
        return {name: PoseFeature(site_pose(model, data, name), np.zeros(0))
                for name in ("hole", "peg")}

    def success(self, model, data) -> bool:
        hole, peg = site_pose(model, data, "hole"), site_pose(model, data, "peg")
        mid = hole.actInv(peg.translation)  # peg midpoint in the hole frame
        axis = hole.rotation.T @ peg.rotation[:, 2]
        inside = max(abs(mid[0]), abs(mid[1])) < self.dims.hole_half
        return bool(inside and mid[2] < 0.0 and axis[2] < -np.cos(np.deg2rad(30)))

    def failure(self, model, data) -> str:
        hole, peg = site_pose(model, data, "hole"), site_pose(model, data, "peg")
        mid = hole.actInv(peg.translation)
        if max(abs(mid[0]), abs(mid[1])) >= self.dims.hole_half:
            return f"peg {1000 * max(abs(mid[0]), abs(mid[1])):.1f} mm off the hole axis"
        if mid[2] >= 0.0:
            return f"peg midpoint {1000 * mid[2]:.1f} mm short of the hole"
        return "peg axis more than 30 deg off the hole's"

    def plan(self, env: BimanualTask) -> list[Waypoint]:
        d = self.dims
        T = env.rig.T_world_rig
        meet = T.act(np.array([0.0, -0.07, 0.70]))  # hole centre, nearer the right arm
        toward_left = T.rotation @ np.array([0.0, 1.0, 0.0])
        tcp = env.tcp_poses()
        # right TCP: z toward the left arm, the least rotation from where it is
        R_right = align_z(tcp["right"].rotation, toward_left)
        p_right = meet - d.plate_ahead * toward_left - d.plate_aside * R_right[:, 0]
        # left TCP: z toward the right arm, coaxial with the hole
        R_left = align_z(tcp["left"].rotation, -toward_left)
        tip = d.peg_offset + d.peg_length

        def left_at(tip_before_hole: float) -> ArmWaypoint:
            return ArmWaypoint(pin.SE3(R_left, meet + (tip_before_hole + tip) * toward_left))

        right = ArmWaypoint(pin.SE3(R_right, p_right))
        return [
            Waypoint(left=left_at(0.10), right=right, name="face each other", pos_tol=0.01,
                     rot_tol=np.deg2rad(3)),
            Waypoint(left=left_at(0.04), right=right, name="pre-insert", pos_tol=0.002,
                     rot_tol=np.deg2rad(1)),
            Waypoint(left=left_at(-(d.peg_length / 2 + 0.03)), right=right, name="insert",
                     pos_tol=0.005),
        ]


register_task(PegInHoleTask)
