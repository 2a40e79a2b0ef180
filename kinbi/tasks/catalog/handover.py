"""``handover_simple`` (thesis A.3): the right arm hands a hammer to the left arm.

The hammer starts in the right gripper (held near its head, from above). Handle thickness
and length are drawn per episode in [3, 4] cm and [10, 25] cm. The right arm presents the
hammer with the handle horizontal, pointing at the left arm, gripping it from the −x side;
the left arm grips the free end from the +x side (both grippers close vertically, so the two
hands sit on opposite sides of the handle and only the fingers share its length), then the
right arm lets go and backs away. Success: the left gripper holds the handle at least 10 cm
above the table and the right arm no longer touches the hammer.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError
from kinbi.robots.rig import yaw_pose
from kinbi.robots.spec import TCP_FRAME
from kinbi.sim.lie import matrix_to_quat
from kinbi.sim.scene import GRASP_FRICTION
from kinbi.tasks.base import BimanualTask, PoseFeature, TaskDef
from kinbi.tasks.contacts import gripper_joints, touching
from kinbi.tasks.expert import ArmWaypoint, Waypoint
from kinbi.tasks.hammer import HammerSizes, HammerSpec, build_hammer, hammer_geoms, side_grasp
from kinbi.tasks.hammer_pick import hand_points, pick_waypoints, plans_by_end
from kinbi.tasks.hammer_pick import handover_waypoints as top_handover_waypoints
from kinbi.tasks.objects import body_pose, set_free_pose, site_pose
from kinbi.tasks.registry import register_task

HOLD_HEIGHT = 0.10
HANDOVER_HEIGHT = 0.40
HAND_GAP = 0.09
"""Distance [m] between the hands on the handle in ``handover`` (less on short handles)."""
WIDE_TILT, NARROW_TILT = np.deg2rad(20.0), np.deg2rad(40.0)
"""Lean of the receiving hand: 20° clears the giving hand 9 cm away, 40° one 5 cm away."""
T_TCP_HAMMER_ROT = pin.utils.rotate("z", np.pi)
"""Hammer axes in the holding TCP's frame: handle (+x, toward the head) along −x_tcp."""


def hammer_observation(model, data) -> dict[str, np.ndarray]:
    T = body_pose(model, data, "hammer")
    return {"hammer_pos": T.translation, "hammer_quat": matrix_to_quat(T.rotation)}


def handed_over(model, data) -> bool:
    """The left gripper holds the hammer ≥ 10 cm up and the right arm does not touch it."""
    return handover_failure(model, data) is None


def handover_failure(model, data) -> str | None:
    """The first condition of :func:`handed_over` that fails (None: handed over)."""
    geoms = set(hammer_geoms(model))
    fingers = {model.body(model.jnt_bodyid[j]).name for j in gripper_joints(model, "left")}
    if not fingers <= touching(model, data, geoms, "left/"):
        return "left fingers not both on the hammer"
    if touching(model, data, geoms, "right/"):
        return "right arm still touches the hammer"
    z = body_pose(model, data, "hammer").translation[2]
    if z < HOLD_HEIGHT:
        return f"hammer at {100 * z:.1f} cm, below {100 * HOLD_HEIGHT:.0f}"
    return None


class HandoverSimpleTask(TaskDef):
    name = "handover_simple"
    prompt = "Hand the hammer from the right gripper to the left gripper."
    horizon = 150
    hammer_sizes = HammerSizes(length=(0.10, 0.25))

    def __init__(self):
        self.hammer = HammerSpec()

    def sample_params(self, rng: np.random.Generator) -> tuple[float, ...]:
        return self.hammer_sizes.sample(rng)

    def build(self, spec: mujoco.MjSpec) -> None:
        self.hammer = self.hammer_sizes.hammer(self.params, self.hammer)
        build_hammer(spec, self.hammer)

    def initial_grippers(self) -> dict[str, float]:
        return {"left": -1.0, "right": 1.0}

    def T_tcp_hammer(self) -> pin.SE3:
        grasp = self.hammer.grasp_point("head")
        return pin.SE3(T_TCP_HAMMER_ROT, -T_TCP_HAMMER_ROT @ grasp)

    def randomize(self, model, data, rng, T_world_task) -> None:
        mujoco.mj_kinematics(model, data)
        T = site_pose(model, data, f"right/{TCP_FRAME}") * self.T_tcp_hammer()
        set_free_pose(model, data, "hammer", T.translation, matrix_to_quat(T.rotation))
        for j in gripper_joints(model, "right"):
            if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_SLIDE:
                raise ConfigError(f"{self.name} needs a parallel-finger gripper on the right arm")
            data.qpos[model.jnt_qposadr[j]] = self.hammer.thickness / 2

    def observe(self, model, data) -> dict[str, np.ndarray]:
        return hammer_observation(model, data)

    def poses(self, model, data) -> dict[str, PoseFeature]:
        size = np.array([self.hammer.thickness, self.hammer.length])
        return {"hammer": PoseFeature(body_pose(model, data, "hammer"), size)}

    def success(self, model, data) -> bool:
        return handed_over(model, data)

    def failure(self, model, data) -> str:
        return handover_failure(model, data) or "not solved"

    def plan(self, env: BimanualTask) -> list[Waypoint]:
        return handover_waypoints(env, self.hammer, lambda e: self.T_tcp_hammer(),
                                  self.T_tcp_hammer())


def _wp(left: pin.SE3, g_left: float, right: pin.SE3, g_right: float, **kw) -> Waypoint:
    return Waypoint(ArmWaypoint(left, g_left), ArmWaypoint(right, g_right), **kw)


def handover_waypoints(env: BimanualTask, hammer: HammerSpec,
                       grasp: Callable[[BimanualTask], pin.SE3],
                       expected: pin.SE3) -> list[Waypoint]:
    """Present, reach, grip, release, retreat: the right arm, holding the hammer with
    ``grasp(env)`` (the hammer's pose in its TCP frame, ``expected`` before the episode),
    hands it to the left arm.

    The right arm presents the handle horizontally over the rig centre, head toward itself,
    gripping from the −x side; the left arm grips the free end from the +x side. Targets
    follow the hammer as observed: the loaded arm sags a few mm and a picked-up hammer
    sits in the hand as it was picked.
    """
    T = env.rig.T_world_rig
    x, y, z = (T.rotation[:, i] for i in range(3))
    centre = T.act(np.array([0.0, 0.0, HANDOVER_HEIGHT]))
    held: dict[str, pin.SE3] = {}  # the latest targets, shared by the waypoints below

    def present_targets(e: BimanualTask, G: pin.SE3) -> tuple[pin.SE3, pin.SE3]:
        a = G.rotation[:, 0]  # the handle (toward the head) in the right TCP's frame
        # head toward -y: R a = -y. The right TCP grips from the side its x axis allows
        # (z = s x, closing vertical), the left arm from the other side.
        s = -np.sign(a[0]) if abs(a[0]) > 1e-9 else 1.0
        R = np.column_stack([s * y, z, s * x])
        right = pin.SE3(R, centre - R @ G.translation)
        hammer_goal = right * G
        free_end = hammer_goal.act(hammer.grasp_point("free"))
        left = side_grasp(free_end, hammer_goal.rotation[:, 0], -s * x,
                          e.tcp_poses()["left"].rotation)
        held["approach"] = s * x
        return right, pin.SE3(left.rotation, left.translation + 0.10 * s * x)

    def present(e: BimanualTask, G: pin.SE3 | None = None) -> Waypoint:
        right, back = present_targets(e, grasp(e) if G is None else G)
        held["right"] = right
        return _wp(back, -1.0, right, 1.0, name="present", pos_tol=0.02,
                   rot_tol=np.deg2rad(4.0), speed=0.5, update=present)

    def aim(name: str, g_left: float, g_right: float, **kw):
        def update(e: BimanualTask) -> Waypoint:
            ham = body_pose(e.model, e.data, "hammer")
            point = ham.act(hammer.grasp_point("free"))
            left = side_grasp(point, ham.rotation[:, 0], -held["approach"],
                              e.tcp_poses()["left"].rotation)
            held["left"] = left
            return _wp(left, g_left, held["right"], g_right, name=name, update=update, **kw)
        return update

    def hold(name: str, g_right: float, back_off: float, **kw):
        def update(e: BimanualTask) -> Waypoint:
            right = pin.SE3(held["right"].rotation,
                            held["right"].translation - back_off * held["approach"])
            return _wp(held["left"], 1.0, right, g_right, name=name, update=update, **kw)
        return update

    first = present(env, expected)
    right, back = first.right.T_world_tcp, first.left.T_world_tcp
    left_grasp = pin.SE3(back.rotation, back.translation - 0.10 * held["approach"])
    return [
        first,
        _wp(left_grasp, -1.0, right, 1.0, name="reach", pos_tol=0.003, judged=("left",),
            update=aim("reach", -1.0, 1.0, pos_tol=0.003, judged=("left",))),
        # grip and release are waits; the receiving arm may sag under the load
        _wp(left_grasp, 1.0, right, 1.0, name="grip", pos_tol=0.03, min_steps=12,
            judged=("left",)),
        _wp(left_grasp, 1.0, right, -1.0, name="release", pos_tol=0.03, min_steps=12,
            judged=("left",), update=hold("release", -1.0, 0.0, pos_tol=0.03, min_steps=12,
                                          judged=("left",))),
        _wp(left_grasp, 1.0, pin.SE3(right.rotation, right.translation
                                     - 0.12 * held["approach"]), -1.0,
            name="retreat", pos_tol=0.01, judged=("right",),
            update=hold("retreat", -1.0, 0.12, pos_tol=0.01, judged=("right",))),
    ]


class HandoverTask(HandoverSimpleTask):
    """``handover`` (thesis A.3): the right arm picks the hammer from the table first.

    The hammer lies in a 20 × 10 cm region in front of the right arm, any yaw, tip either
    way (rolled 180° about the handle). The right arm grips the handle from above next to
    the centre of mass, on the side of the end nearer to it, lifts and carries the hammer
    to the rig centre; the left arm grips it 8 cm further along (less on short handles)
    with a tilted top grasp (see :mod:`kinbi.tasks.hammer_pick`). Alternative plan: the
    right arm on the other side.
    """

    name = "handover"
    prompt = "Pick the hammer up from the table with the right arm and hand it to the left arm."
    horizon = 200
    friction = GRASP_FRICTION
    region = ((-0.10, 0.10), (-0.17, -0.07))
    """x and y ranges [m] of the hammer centre in the task frame (in front of the right arm)."""

    def initial_grippers(self) -> dict[str, float]:
        return {"left": -1.0, "right": -1.0}

    def randomize(self, model, data, rng, T_world_task) -> None:
        (x0, x1), (y0, y1) = self.region
        T = T_world_task * yaw_pose(rng.uniform(x0, x1), rng.uniform(y0, y1),
                                    self.hammer.thickness / 2, rng.uniform(-np.pi, np.pi))
        if rng.random() < 0.5:  # tip pointing the other way round
            T = T * pin.SE3(pin.utils.rotate("x", np.pi), np.zeros(3))
        set_free_pose(model, data, "hammer", T.translation, matrix_to_quat(T.rotation))

    def plan(self, env: BimanualTask) -> list[Waypoint]:
        return self.plans(env)[0]

    def plans(self, env: BimanualTask) -> list[list[Waypoint]]:
        """Gripping the end nearer to the right arm first, the other end second."""
        return plans_by_end(env, self.hammer, self.plan_for)

    def plan_for(self, env: BimanualTask, end: str) -> list[Waypoint]:
        left = ArmWaypoint(env.tcp_poses()["left"], -1.0)
        giver, taker = hand_points(env.model, self.hammer, end, HAND_GAP, inset=0.015)
        pick, grip = pick_waypoints(env, "right", giver, lambda e: left)
        centre = env.rig.T_world_rig.act(np.array([0.0, 0.0, HANDOVER_HEIGHT]))
        tilt = WIDE_TILT if abs(giver[0] - taker[0]) >= HAND_GAP - 1e-9 else NARROW_TILT
        return pick + top_handover_waypoints(env, "right", end, taker, centre, grip,
                                             tilt=tilt, start=pick[-1].right.T_world_tcp)


register_task(HandoverSimpleTask)
register_task(HandoverTask)
