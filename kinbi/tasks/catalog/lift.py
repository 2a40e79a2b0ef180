"""``lift`` and ``lift_rotated`` (thesis A.2 and section 9.3).

A box-shaped cup with two handle tabs stands between the opposed arms; each arm grasps the
handle on its side from above and both lift. Success: the cup 10 cm above its start height.
The cup's centre is drawn uniformly in a 6 × 6 cm square at the rig centre and its yaw in
±60°. ``lift_rotated`` is the same task with rig and cup rotated 90° about the vertical and
moved to the table's left edge, the world frame unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.robots.rig import SIDES, yaw_pose
from kinbi.sim.lie import matrix_to_quat
from kinbi.tasks.base import BimanualTask, PoseFeature, TaskDef
from kinbi.tasks.expert import Waypoint, left_right
from kinbi.tasks.grasps import handle_grasps, raised
from kinbi.tasks.objects import ContactSpec, add_box, add_free_body, set_free_pose
from kinbi.tasks.registry import register_task

LIFT_HEIGHT = 0.10
ROTATED_TRANSFORM = yaw_pose(0.0, 0.35, 0.0, np.pi / 2)
"""lift → lift_rotated: 90° about z, rig centre moved to the table's left half (+y)."""


@dataclass(frozen=True)
class CupSpec:
    """Cup geometry [m]: outer half-extents, wall thickness, handle tab half-extents."""

    half: tuple[float, float, float] = (0.06, 0.06, 0.045)
    wall: float = 0.008
    handle_half: tuple[float, float, float] = (0.0125, 0.03, 0.01)
    contact: ContactSpec = ContactSpec(friction=(1.2, 0.01, 0.0001), density=400.0)


class LiftTask(TaskDef):
    name = "lift"
    prompt = "Lift the cup by its two handles with both arms."
    horizon = 150

    def __init__(self, cup: CupSpec = CupSpec()):
        self.cup = cup
        self._start_z = 0.0

    def build(self, spec: mujoco.MjSpec) -> None:
        c, (hx, hy, hz), w = self.cup, self.cup.half, self.cup.wall
        body = add_free_body(spec, "cup")
        color = (0.85, 0.35, 0.2, 1.0)
        add_box(body, "cup_bottom", (hx, hy, w / 2), (0, 0, -hz + w / 2), c.contact, color)
        # walls stand on the bottom plate, so only the plate touches the table
        wz, cz = hz - w / 2, w / 2
        add_box(body, "cup_wall_px", (w / 2, hy, wz), (hx - w / 2, 0, cz), c.contact, color)
        add_box(body, "cup_wall_nx", (w / 2, hy, wz), (-hx + w / 2, 0, cz), c.contact, color)
        add_box(body, "cup_wall_py", (hx - w, w / 2, wz), (0, hy - w / 2, cz), c.contact, color)
        add_box(body, "cup_wall_ny", (hx - w, w / 2, wz), (0, -hy + w / 2, cz), c.contact, color)
        tx, ty, tz = c.handle_half
        for sign, label in ((1, "py"), (-1, "ny")):
            add_box(body, f"cup_handle_{label}", (tx, ty, tz),
                    (0, sign * (hy + ty), hz - tz), c.contact, (0.2, 0.4, 0.85, 1.0))
            body.add_site(name=f"cup_handle_{label}", pos=[0, sign * (hy + ty), hz - tz],
                          size=[0.005, 0.005, 0.005], group=4)

    def randomize(self, model, data, rng, T_world_task) -> None:
        xy = rng.uniform(-0.03, 0.03, size=2)
        yaw = rng.uniform(-np.pi / 3, np.pi / 3)
        T = T_world_task * yaw_pose(xy[0], xy[1], self.cup.half[2], yaw)
        set_free_pose(model, data, "cup", T.translation, matrix_to_quat(T.rotation))
        self._start_z = float(T.translation[2])

    # handles: the +y tab belongs to the left arm (left sits at +y of the rig frame)
    def _cup(self, model, data) -> pin.SE3:
        body = model.body("cup").id
        return pin.SE3(data.xmat[body].reshape(3, 3).copy(), data.xpos[body].copy())

    def handles(self, model, data) -> dict[str, np.ndarray]:
        return {side: data.site_xpos[model.site(f"cup_handle_{label}").id].copy()
                for side, label in zip(SIDES, ("py", "ny"), strict=True)}

    def observe(self, model, data) -> dict[str, np.ndarray]:
        cup = self._cup(model, data)
        handles = self.handles(model, data)
        return {"cup_pos": cup.translation, "cup_quat": matrix_to_quat(cup.rotation),
                "handle_left_pos": handles["left"], "handle_right_pos": handles["right"]}

    def poses(self, model, data) -> dict[str, PoseFeature]:
        cup = self._cup(model, data)
        out = {"cup": PoseFeature(cup, np.zeros(0))}
        for side, pos in self.handles(model, data).items():
            out[f"handle_{side}"] = PoseFeature(pin.SE3(cup.rotation, pos), np.zeros(0))
        return out

    def success(self, model, data) -> bool:
        return bool(data.xpos[model.body("cup").id][2] - self._start_z >= LIFT_HEIGHT)

    def failure(self, model, data) -> str:
        dz = data.xpos[model.body("cup").id][2] - self._start_z
        return f"cup raised {100 * dz:.1f} cm of {100 * LIFT_HEIGHT:.0f}"

    def plan(self, env: BimanualTask) -> list[Waypoint]:
        model, data = env.model, env.data
        cup = self._cup(model, data)
        handles = self.handles(model, data)
        # grasp the tab's outer half, fingertips 4 mm below its top face
        grasp = handle_grasps(cup.rotation, handles, env.tcp_poses(), outward=0.008,
                              dz=self.cup.handle_half[2] - 0.006)
        return [
            Waypoint(*left_right(raised(grasp, 0.08, -1.0)), name="above handles",
                     pos_tol=0.01, rot_tol=np.deg2rad(5)),
            Waypoint(*left_right(raised(grasp, 0.0, -1.0)), name="at handles", pos_tol=0.003),
            Waypoint(*left_right(raised(grasp, 0.0, 1.0)), name="close grippers",
                     pos_tol=0.01, min_steps=12),
            Waypoint(*left_right(raised(grasp, 0.2, 1.0)), name="lift", pos_tol=0.01),
        ]


register_task(LiftTask)
register_task(LiftTask, name="lift_rotated", transform=ROTATED_TRANSFORM)
