"""``transport`` (thesis A.4): the longest task, four sub-tasks and a handover.

Scene (task frame; the arms stand 1.3 m apart on a 1.0 × 1.4 m table):

- a hammer box in front of the right arm, closed by a lid with a handle bar on top; the
  hammer (thickness 3 cm, handle 20 cm) lies inside, yawed by ±54°;
- a rear box (−x) in front of the left arm holding a red cube (yaw ±30°);
- a small front box (+x) in front of the left arm.

Every object and box position is drawn in a 1 × 1 cm region. The right arm lifts the lid off
and sets it down beside the box while the left arm moves the cube from the rear box to the
front box; then the right arm picks the hammer, hands it over at the rig centre, and the
left arm lays it in the rear box, which the right arm cannot reach. Success: the cube in the
front box, the hammer in the rear box, and neither touched by an arm.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.robots.rig import SIDES, yaw_pose
from kinbi.sim.lie import matrix_to_quat
from kinbi.sim.scene import GRASP_FRICTION, TableSpec
from kinbi.tasks.base import BimanualTask, PoseFeature, TaskDef
from kinbi.tasks.contacts import touching
from kinbi.tasks.containers import (
    OpenBoxSpec,
    box_floor_z,
    build_open_box,
    inside,
    mocap_pose,
    set_mocap_pose,
)
from kinbi.tasks.expert import ArmWaypoint, Waypoint
from kinbi.tasks.grasps import grasp_rotation
from kinbi.tasks.hammer import HammerSpec, build_hammer, hammer_geoms
from kinbi.tasks.hammer_pick import (
    PRE_GRASP,
    ends_nearest_first,
    hammer_points,
    lifted,
    pick_hand_over_and_lay,
    wrist_headroom,
)
from kinbi.tasks.objects import ContactSpec, add_box, add_free_body, body_pose, set_free_pose
from kinbi.tasks.registry import register_task

CARRY_HEIGHT = 0.14
"""Height [m] by which cube and lid are lifted before they are moved."""


@dataclass(frozen=True)
class TransportSpec:
    """Sizes [m] and contacts of the transport scene.

    Attributes:
        hammer_box, rear_box, front_box: the three open boxes.
        lid: half-extents of the lid plate (it rests on the hammer box's walls).
        lid_handle: half-extents of the bar on the lid (gripped across its width).
        cube: edge of the red cube.
        lid_contact, cube_contact: their contact settings (light, high-friction objects).
    """

    hammer_box: OpenBoxSpec = OpenBoxSpec(inner=(0.28, 0.28), height=0.05,
                                          rgba=(0.35, 0.45, 0.6, 1.0))
    rear_box: OpenBoxSpec = OpenBoxSpec(inner=(0.30, 0.14), height=0.05)
    front_box: OpenBoxSpec = OpenBoxSpec(inner=(0.12, 0.12), height=0.05,
                                         rgba=(0.6, 0.55, 0.3, 1.0))
    lid: tuple[float, float, float] = (0.155, 0.155, 0.005)
    lid_handle: tuple[float, float, float] = (0.05, 0.0125, 0.0125)
    cube: float = 0.04
    lid_contact: ContactSpec = ContactSpec(friction=(1.2, 0.01, 0.0001), density=250.0)
    cube_contact: ContactSpec = ContactSpec(friction=(1.2, 0.01, 0.0001), density=300.0)
    hammer: HammerSpec = HammerSpec(thickness=0.03, length=0.20)


SPEC = TransportSpec()
LAYOUT = {"hammer_box": (0.02, -0.25), "rear_box": (-0.16, 0.24), "front_box": (0.22, 0.24),
          "lid_aside": (-0.33, -0.33), "lid_aside_front": (0.34, -0.33)}
"""Nominal positions [m] in the task frame; each object is drawn within ±5 mm of its own.
``lid_aside`` and ``lid_aside_front`` are where the expert may set the lid down, behind and
in front of the hammer box (:func:`lid_aside_spots`); the front one leaves 1.5 cm to the box
wall and 5 mm to the table's edge."""

ASIDE_MARGIN = 0.05
"""How much farther [m] from the right arm's base the front lid spot must be to be tried
first (:func:`lid_aside_spots`)."""


def lid_aside_spots(env: BimanualTask) -> list[np.ndarray]:
    """Where the expert may set the lid down, world positions (3,) on the table, preferred
    first: ``LAYOUT["lid_aside"]`` behind the hammer box (−x), and ``"lid_aside_front"`` in
    front of it (+x).

    The front spot comes first when its horizontal distance from the right arm's base is
    more than :data:`ASIDE_MARGIN` larger: an arm standing to the −x side of the standard
    base pose (the UR5) would otherwise carry the lid into its own shoulder. For arms on the
    standard base line (Panda, xArm7, Z1) the two differ by 1-1.5 cm, so the spot behind stays
    first and their demonstrations are unchanged. The lid's final place is not part of the
    task's success."""
    T = env.rig.T_world_rig
    behind, front = (np.r_[LAYOUT[name], 0.0] for name in ("lid_aside", "lid_aside_front"))
    base = T.actInv(env.rig.base_pose("right").translation)

    def clearance(p: np.ndarray) -> float:
        return float(np.linalg.norm((p - base)[:2]))

    spots = [behind, front]
    if clearance(front) > clearance(behind) + ASIDE_MARGIN:
        spots.reverse()
    return [T.act(p) for p in spots]


class TransportTask(TaskDef):
    name = "transport"
    prompt = ("Take the lid off, put the cube in the front box and hand the hammer over into the "
              "rear box.")
    horizon = 450
    separation = 1.3
    table = TableSpec(size=(1.0, 1.4))
    friction = GRASP_FRICTION

    def __init__(self, spec: TransportSpec = SPEC):
        self.spec = spec
        self.hammer = spec.hammer

    # ---------------------------------------------------------------- scene
    def build(self, spec: mujoco.MjSpec) -> None:
        s = self.spec
        build_hammer(spec, s.hammer)
        for name in ("hammer_box", "rear_box", "front_box"):
            build_open_box(spec, name, getattr(s, name))
        lid = add_free_body(spec, "lid")
        add_box(lid, "lid_plate", s.lid, (0, 0, 0), s.lid_contact, (0.35, 0.45, 0.6, 1.0))
        hz = s.lid[2] + s.lid_handle[2]
        add_box(lid, "lid_handle", s.lid_handle, (0, 0, hz), s.lid_contact,
                (0.2, 0.2, 0.25, 1.0))
        lid.add_site(name="lid_handle", pos=[0, 0, hz], size=[0.005] * 3, group=4)
        cube = add_free_body(spec, "cube")
        h = s.cube / 2
        add_box(cube, "cube", (h, h, h), (0, 0, 0), s.cube_contact, (0.85, 0.1, 0.1, 1.0))

    def randomize(self, model, data, rng, T_world_task) -> None:
        s = self.spec

        def near(key: str, z: float, yaw: float = 0.0) -> pin.SE3:
            x, y = np.asarray(LAYOUT[key]) + rng.uniform(-0.005, 0.005, size=2)
            return T_world_task * yaw_pose(x, y, z, yaw)

        boxes = {}
        for name in ("hammer_box", "rear_box", "front_box"):
            boxes[name] = near(name, box_floor_z(getattr(s, name)))
            set_mocap_pose(model, data, name, boxes[name])
        hb = boxes["hammer_box"]
        yaw = rng.uniform(-0.3, 0.3) * np.pi  # ±54°
        R = pin.utils.rotate("z", yaw)
        centre = hb.translation + np.array([0.0, 0.0, s.hammer.thickness / 2])
        # the whole hammer (handle and head) centred in its box
        H = pin.SE3(hb.rotation @ R, centre - hb.rotation @ R @ np.array([0.02, 0.0, 0.0]))
        set_free_pose(model, data, "hammer", H.translation, matrix_to_quat(H.rotation))
        lid_z = hb.translation[2] + s.hammer_box.height + s.lid[2]
        set_free_pose(model, data, "lid", np.r_[hb.translation[:2], lid_z],
                      matrix_to_quat(hb.rotation))
        rb = boxes["rear_box"]
        dx, dy = rng.uniform(-0.005, 0.005, size=2)
        cube = rb * yaw_pose(dx, dy, s.cube / 2, rng.uniform(-np.pi / 6, np.pi / 6))
        set_free_pose(model, data, "cube", cube.translation, matrix_to_quat(cube.rotation))

    # ---------------------------------------------------------- observation
    def _handle(self, model, data) -> pin.SE3:
        i = model.site("lid_handle").id
        return pin.SE3(data.site_xmat[i].reshape(3, 3).copy(), data.site_xpos[i].copy())

    def observe(self, model, data) -> dict[str, np.ndarray]:
        cube, H = body_pose(model, data, "cube"), body_pose(model, data, "hammer")
        handle = self._handle(model, data)
        return {"cube_pos": cube.translation, "cube_quat": matrix_to_quat(cube.rotation),
                "hammer_pos": H.translation, "hammer_quat": matrix_to_quat(H.rotation),
                "lid_handle_pos": handle.translation,
                "lid_handle_quat": matrix_to_quat(handle.rotation),
                "rear_box_pos": mocap_pose(model, data, "rear_box").translation,
                "front_box_pos": mocap_pose(model, data, "front_box").translation}

    def poses(self, model, data) -> dict[str, PoseFeature]:
        none = np.zeros(0)
        return {"cube": PoseFeature(body_pose(model, data, "cube"), none),
                "hammer": PoseFeature(body_pose(model, data, "hammer"), none),
                "lid_handle": PoseFeature(self._handle(model, data), none),
                "rear_box": PoseFeature(mocap_pose(model, data, "rear_box"), none),
                "front_box": PoseFeature(mocap_pose(model, data, "front_box"), none)}

    def success(self, model, data) -> bool:
        s = self.spec
        cube = body_pose(model, data, "cube").translation
        H = body_pose(model, data, "hammer")
        if not inside(mocap_pose(model, data, "front_box"), s.front_box, cube):
            return False
        if not inside(mocap_pose(model, data, "rear_box"), s.rear_box,
                      hammer_points(H, s.hammer)):
            return False
        held = set(hammer_geoms(model)) | {model.geom("cube").id}
        return not any(touching(model, data, held, f"{side}/") for side in SIDES)

    def failure(self, model, data) -> str:
        s = self.spec
        if not inside(mocap_pose(model, data, "front_box"), s.front_box,
                      body_pose(model, data, "cube").translation):
            return "cube not in the front box"
        if not inside(mocap_pose(model, data, "rear_box"), s.rear_box,
                      hammer_points(body_pose(model, data, "hammer"), s.hammer)):
            return "hammer not in the rear box"
        return "both placed but still touched"

    # --------------------------------------------------------------- expert
    def plan(self, env: BimanualTask) -> list[Waypoint]:
        return self.plans(env)[0]

    def plans(self, env: BimanualTask) -> list[list[Waypoint]]:
        """Alternatives: the hammer end nearer to the right arm first; the lid handle gripped
        the way that leaves the wrist more headroom first (each also the other way); the
        preferred lid spot first (:func:`lid_aside_spots`), then the other."""
        return [self.plan_for(env, end, flip, aside) for aside in lid_aside_spots(env)
                for flip in (False, True) for end in ends_nearest_first(env, self.hammer)]

    def plan_for(self, env: BimanualTask, end: str, flip_lid: bool = False,
                 aside: np.ndarray | None = None) -> list[Waypoint]:
        """One plan; ``aside``: where the lid goes (world, (3,); default the preferred spot
        of :func:`lid_aside_spots`)."""
        clear = self.clear_waypoints(env, flip_lid, aside)
        rear = mocap_pose(env.model, env.data, "rear_box")
        return clear + pick_hand_over_and_lay(env, self.hammer, end, rear, clear[-1].left)

    def clear_waypoints(self, env: BimanualTask, flip_lid: bool = False,
                        aside: np.ndarray | None = None) -> list[Waypoint]:
        """Both arms at once: the right lifts the lid off and sets it down beside the box;
        the left moves the cube from the rear box to the front box. ``flip_lid``: grip the
        lid handle the way that leaves the wrist less headroom (:func:`wrist_headroom`)."""
        s, model, data = self.spec, env.model, env.data
        tcp = env.tcp_poses()
        cube = body_pose(model, data, "cube")
        # close across whichever pair of cube faces needs the smaller wrist turn
        options = [grasp_rotation(cube.rotation[:, i], tcp["left"].rotation) for i in (0, 1)]
        R_cube = min(options, key=lambda R: np.linalg.norm(pin.log3(R.T @ tcp["left"].rotation)))
        cube_grasp = pin.SE3(R_cube, cube.translation + np.array([0, 0, 0.005]))
        front = mocap_pose(model, data, "front_box")
        cube_drop = pin.SE3(R_cube, front.translation + np.array([0, 0, s.cube / 2 + 0.012]))

        handle = self._handle(model, data)
        aside = lid_aside_spots(env)[0] if aside is None else aside
        R_lid = grasp_rotation(handle.rotation[:, 0], tcp["right"].rotation)
        options = [R_lid, pin.utils.rotate("z", np.pi) @ R_lid]
        options.sort(key=lambda R: -wrist_headroom(env, "right", R, aside))
        R_lid = options[1] if flip_lid else options[0]
        lid_grasp = pin.SE3(R_lid, handle.translation + np.array([0, 0, 0.004]))
        lid_drop = pin.SE3(lid_grasp.rotation, np.r_[aside[:2], lid_grasp.translation[2]
                                                     - handle.translation[2]
                                                     + 2 * s.lid[2] + s.lid_handle[2] + 0.008])

        def wp(name: str, left: pin.SE3, g_left: float, right: pin.SE3, g_right: float,
               **kw) -> Waypoint:
            return Waypoint(ArmWaypoint(left, g_left), ArmWaypoint(right, g_right), name=name,
                            **kw)

        up = CARRY_HEIGHT
        return [
            wp("above cube and lid", lifted(cube_grasp, PRE_GRASP), -1.0,
               lifted(lid_grasp, PRE_GRASP), -1.0, pos_tol=0.01, rot_tol=np.deg2rad(5)),
            wp("at cube and lid", cube_grasp, -1.0, lid_grasp, -1.0, pos_tol=0.004),
            wp("grip cube and lid", cube_grasp, 1.0, lid_grasp, 1.0, pos_tol=0.01,
               min_steps=10),
            wp("lift cube and lid", lifted(cube_grasp, up), 1.0, lifted(lid_grasp, up), 1.0,
               pos_tol=0.015, speed=0.6),
            wp("over front box and aside", lifted(cube_drop, up), 1.0, lifted(lid_drop, up),
               1.0, pos_tol=0.015, rot_tol=np.deg2rad(5), speed=0.6),
            wp("lower cube and lid", cube_drop, 1.0, lid_drop, 1.0, pos_tol=0.015, speed=0.5),
            wp("let go of cube and lid", cube_drop, -1.0, lid_drop, -1.0, pos_tol=0.02,
               min_steps=8),
            wp("rise from cube and lid", lifted(cube_drop, up), -1.0, lifted(lid_drop, up),
               -1.0, pos_tol=0.015),
        ]


register_task(TransportTask)
