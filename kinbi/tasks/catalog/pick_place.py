"""``pick_place`` (thesis A.6): the hammer goes into a box that only the other arm reaches.

The hammer (handle thickness 3–4 cm, length 22–25 cm, drawn per episode) lies in a 10 × 10 cm
region in front of the right arm, the open box in a 10 × 10 cm region in front of the left
arm; both yaws are drawn in ±180° (a layout where the box stands where the picking hand
goes is drawn again). The right arm picks the hammer at the end nearer to it
and hands it over (see :mod:`kinbi.tasks.hammer_pick`); the left arm lays it in the box, lets
go and rises. Success: handle and head inside the box and no arm touching the hammer.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.robots.rig import yaw_pose
from kinbi.sim.lie import matrix_to_quat
from kinbi.sim.scene import GRASP_FRICTION
from kinbi.tasks.base import BimanualTask, PoseFeature, TaskDef
from kinbi.tasks.contacts import touching
from kinbi.tasks.containers import (
    OpenBoxSpec,
    box_floor_z,
    build_open_box,
    footprints_apart,
    inside,
    mocap_pose,
    set_mocap_pose,
)
from kinbi.tasks.expert import ArmWaypoint, Waypoint
from kinbi.tasks.hammer import HEAD_LENGTH, HammerSizes, HammerSpec, build_hammer, hammer_geoms
from kinbi.tasks.hammer_pick import (
    hammer_points,
    pick_hand_over_and_lay,
    plans_by_end,
)
from kinbi.tasks.objects import body_pose, set_free_pose
from kinbi.tasks.registry import register_task

CLEARANCE = 0.01
"""Least distance [m] between the box and the hammer's footprint widened to the reach of a
hand gripping it (a Panda hand is 20 cm wide across the handle), at reset."""
HAND_REACH = 0.105
"""Half-width [m] of the region a top-grasping hand covers across the handle."""
BOX = OpenBoxSpec()
"""The target box: 36 × 15 cm inside, 5 cm walls."""
class PickPlaceTask(TaskDef):
    name = "pick_place"
    prompt = ("Pick up the hammer with the right arm, hand it to the left arm and place it in the "
              "box.")
    horizon = 300
    hammer_sizes = HammerSizes(length=(0.22, 0.25))
    separation = 1.3
    friction = GRASP_FRICTION
    hammer_region = ((-0.05, 0.05), (-0.24, -0.14))
    """x and y ranges [m] of the hammer centre in the task frame (in front of the right arm)."""
    box_region = ((-0.05, 0.05), (0.13, 0.23))
    """x and y ranges [m] of the box centre (in front of the left arm)."""

    def __init__(self, box: OpenBoxSpec = BOX):
        self.box = box
        self.hammer = HammerSpec(length=0.235)

    def sample_params(self, rng: np.random.Generator) -> tuple[float, ...]:
        return self.hammer_sizes.sample(rng)

    def build(self, spec: mujoco.MjSpec) -> None:
        self.hammer = self.hammer_sizes.hammer(self.params, self.hammer)
        build_hammer(spec, self.hammer)
        build_open_box(spec, "box", self.box)

    def randomize(self, model, data, rng, T_world_task) -> None:
        def draw(region, z: float) -> pin.SE3:
            (x0, x1), (y0, y1) = region
            return T_world_task * yaw_pose(rng.uniform(x0, x1), rng.uniform(y0, y1), z,
                                           rng.uniform(-np.pi, np.pi))
        L, w = self.hammer.length / 2, self.box.wall
        hammer = (np.array([-L, -HAND_REACH]), np.array([L + HEAD_LENGTH, HAND_REACH]))
        outer = np.array(self.box.inner) / 2 + w
        for _ in range(100):  # redraw layouts where the box is in the picking hand's way
            H = draw(self.hammer_region, self.hammer.thickness / 2)
            B = draw(self.box_region, box_floor_z(self.box))
            if footprints_apart((H, *hammer), (B, -outer, outer), CLEARANCE):
                break
        set_free_pose(model, data, "hammer", H.translation, matrix_to_quat(H.rotation))
        set_mocap_pose(model, data, "box", B)

    def observe(self, model, data) -> dict[str, np.ndarray]:
        H, B = body_pose(model, data, "hammer"), mocap_pose(model, data, "box")
        return {"hammer_pos": H.translation, "hammer_quat": matrix_to_quat(H.rotation),
                "box_pos": B.translation, "box_quat": matrix_to_quat(B.rotation)}

    def poses(self, model, data) -> dict[str, PoseFeature]:
        size = np.array([self.hammer.thickness, self.hammer.length])
        return {"hammer": PoseFeature(body_pose(model, data, "hammer"), size),
                "box": PoseFeature(mocap_pose(model, data, "box"), np.zeros(0))}

    def success(self, model, data) -> bool:
        H, B = body_pose(model, data, "hammer"), mocap_pose(model, data, "box")
        if not inside(B, self.box, hammer_points(H, self.hammer)):
            return False
        geoms = set(hammer_geoms(model))
        return not (touching(model, data, geoms, "left/") or touching(model, data, geoms,
                                                                          "right/"))

    def failure(self, model, data) -> str:
        H, B = body_pose(model, data, "hammer"), mocap_pose(model, data, "box")
        if not inside(B, self.box, hammer_points(H, self.hammer)):
            return "hammer not in the box"
        return "hammer in the box but still touched"

    def plan(self, env: BimanualTask) -> list[Waypoint]:
        return self.plans(env)[0]

    def plans(self, env: BimanualTask) -> list[list[Waypoint]]:
        """The right arm gripping the end nearer to it first, the other end second."""
        return plans_by_end(env, self.hammer, self.plan_for)

    def plan_for(self, env: BimanualTask, end: str) -> list[Waypoint]:
        left = ArmWaypoint(env.tcp_poses()["left"], -1.0)
        return pick_hand_over_and_lay(env, self.hammer, end, mocap_pose(env.model, env.data,
                                                                         "box"), left)


register_task(PickPlaceTask)
