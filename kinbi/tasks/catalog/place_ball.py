"""``place_ball`` (thesis A.5): a ball too large for one gripper is lifted with both arms
and placed in a box.

Geometry (rig frame: x toward the camera, the left arm at +y): a light ball of radius
7.5 cm (15 cm across; the Panda opens 8 cm) lies on the table behind the rig centre at
x = -0.16 m, an open square box (a mocap body) stands in front of it at x = +0.20 m. Both
centres are drawn uniformly in 10 × 10 cm squares, the box yaw in ±180°. The box's inner
floor is 20 × 20 cm, its walls rise 4 cm above the floor, below the ball's equator.

The expert squeezes the ball between the two closed grippers from the two sides (along the
rig's y axis, the line between the arms): the fingers point down, beside the ball, leaning
5° toward it, their flat outer face (TCP x) against the ball a few millimetres above the
fingertips' end and the hand's width along the rig's x. The Panda hand body sits 3.5 cm
above the TCP but reaches 9 mm further out than the fingertips, so the ball must meet the
fingers that low to stay clear of it (a horizontal, fingertips-first approach would put
the wrist link, panda_link6, under the hand and into the table). The targets lie 2.5 cm
inside the ball, and friction with the leaning faces' slight cradle carries it: no weld,
no teleport. Squeeze, lift, carry and lowering are one servo on the observed ball
(:class:`BallServo`); the ball is lowered until it rests on the box floor (the lowest
fingertip then still 2 cm above the walls), then the hands move apart and up.

Success: the ball centre lies inside the box's inner footprint, the ball rests low (its
centre at most 1 cm above resting on the floor, slower than 5 cm/s) and no body of either
arm touches it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.robots.rig import SIDES, yaw_pose
from kinbi.sim.lie import matrix_to_quat
from kinbi.tasks.base import BimanualTask, PoseFeature, TaskDef
from kinbi.tasks.contacts import touching
from kinbi.tasks.containers import (
    OpenBoxSpec,
    box_floor_z,
    build_open_box,
    mocap_pose,
    set_mocap_pose,
)
from kinbi.tasks.expert import ArmWaypoint, Waypoint, left_right
from kinbi.tasks.objects import (
    ContactSpec,
    add_free_body,
    free_joint_qvel,
    set_free_pose,
)
from kinbi.tasks.registry import register_task

FINGER_HALF = 0.009
"""Half thickness of the closed Panda fingertips along TCP x: their flat outer face [m]."""
CONTACT_DOWN = 0.007
"""Where the fingertip face touches the ball: this far beyond the TCP toward the fingertips'
end (which is 9 mm beyond it) [m]. The hand body starts 3.5 cm above the TCP and reaches
1.8 cm out along TCP x, 9 mm past the fingertip face; touching the ball this low on the
fingers keeps the hand about 6 mm clear of it (measured with mj_geomDistance)."""
TILT = np.deg2rad(5.0)
"""The holding fingers lean this far from vertical, fingertips toward the ball [rad]: their
faces touch it below its equator and cradle it, so that the squeeze's normal force itself
carries part of its weight."""
REST_SPEED = 0.05
"""Largest ball speed [m/s] that counts as resting."""
REST_TOL = 0.01
"""A ball counts as resting in the box with its centre at most this far above its rest
height on the floor [m]."""


@dataclass(frozen=True)
class BallSpec:
    """The ball [m, kg/m³].

    Attributes:
        radius: 7.5 cm, too large for one Panda gripper (8 cm opening).
        region: centre of its 10 × 10 cm start square (x, y) in the rig frame.
        half_range: half side of that square.
        contact: every contact of the ball (see ``priority``). Friction 1.5 with torsional
            0.02 m and rolling 0.002 m under condim 6: the two fingertip contacts resist
            the ball turning about the line between them, and a released ball stops
            rolling on the box floor. solref 4 ms (the stiffest MuJoCo allows at 2 ms
            steps) and solimp dmin/dmax 0.99/0.999 make the contact stiff, so that the
            squeeze barely sinks in and the soft contact's creep under the steady load of
            the held ball stays under 0.1 mm per control step. Density 80 kg/m³ (a light,
            hollow-ish ball): 0.14 kg.
        priority: MuJoCo geom priority, above the fingers', table's and box's 0, so that
            every ball contact uses the ball's ``contact`` settings instead of mixing them
            with the other geom's (MuJoCo averages solref and solimp of equal-priority
            geoms, which halves the stiffness against the fingers' defaults and lets the
            held ball creep down by about 2 mm per control step).
    """

    radius: float = 0.075
    region: tuple[float, float] = (-0.16, 0.0)
    half_range: float = 0.05
    contact: ContactSpec = ContactSpec(friction=(1.5, 0.02, 0.002), condim=6,
                                       solref=(0.004, 1.0),
                                       solimp=(0.99, 0.999, 0.001, 0.5, 2.0), density=80.0)
    priority: int = 1


@dataclass(frozen=True)
class BoxSpec:
    """The open box [m]: a mocap body (immovable, its pose part of the MuJoCo state) built
    by :func:`~kinbi.tasks.containers.build_open_box`, its frame at the centre of the
    floor's top face.

    Attributes:
        inner_half: half side of the square inner floor, 2.5 cm more than the ball's
            radius.
        wall: wall and floor thickness.
        wall_height: wall height above the floor, about half the ball's radius: below its
            equator, so that the lowest fingertip of a hand holding the ball stays 2 cm
            above the walls while the ball rests on the floor.
        region: centre of its 10 × 10 cm start square (x, y) in the rig frame.
        half_range: half side of that square.
        contact: the box's contact settings; every ball contact uses the ball's instead
            (see :attr:`BallSpec.priority`), so these matter only for the arms.
    """

    inner_half: float = 0.10
    wall: float = 0.008
    wall_height: float = 0.04
    region: tuple[float, float] = (0.20, 0.0)
    half_range: float = 0.05
    contact: ContactSpec = ContactSpec(friction=(1.0, 0.005, 0.0001), condim=4)

    @property
    def shape(self) -> OpenBoxSpec:
        return OpenBoxSpec(inner=(2 * self.inner_half, 2 * self.inner_half),
                           height=self.wall_height, wall=self.wall, contact=self.contact,
                           rgba=(0.3, 0.5, 0.75, 1.0))


class Grip:
    """The integral state of one two-handed hold, shared by its :class:`BallServo` stages
    so that each stage starts where the previous one left the hands.

    Attributes:
        aim: the ramped aim point of the ball (``None`` until the first stage runs).
        depth: the squeeze so far [m], ramped up to :attr:`PlaceBallTask.squeeze`.
        offset: integral of the ball's position error, added to the aim [m].
        rotation: per arm, integral of the TCP's rotation error, applied to the target
            rotation (rotation vector in the world [rad]).
    """

    def __init__(self) -> None:
        self.aim: np.ndarray | None = None
        self.depth = 0.0
        self.offset = np.zeros(3)
        self.rotation = {s: np.zeros(3) for s in SIDES}


class BallServo:
    """Dynamic waypoint that carries the squeezed ball to ``goal(env)``.

    The TCP targets are :meth:`PlaceBallTask.hold` targets squeezing ``grip.depth`` into
    the ball (ramped up by ``squeeze_rate`` per step) around an aim point, plus an integral
    offset. The aim moves from where the previous stage left it toward the goal by at most
    ``step`` per control step, and only while no TCP target lies more than ``lead`` from its
    TCP along a world axis: the expert clips its action at 5 cm per axis, and the compliant
    arms trail a moving target by about 2 v / sqrt(Kp); where the carry does not run along
    a world axis (under a global transform) the clipping would eat into the squeeze.

    The offset integrates the ball's position error (gain ``ki`` per step, at most
    ``limit``) once the aim has reached the goal, so that the arms' lag does not wind it
    up; it cancels the sag of the compliant arms under the load and any slip of the ball
    between the fingers. The contact force also twists each compliant hand, fingertips
    outward, which would bring the ball up against the hand body: an integral of each
    TCP's rotation error (gain ``kr``, at most ``rot_limit``) turns the target so that the
    hand itself stays at its grasp rotation.
    """

    def __init__(self, task: PlaceBallTask, grip: Grip,
                 goal: Callable[[BimanualTask], np.ndarray], name: str, tol: dict,
                 below_ok: bool = False, step: float = 0.02, ki: float = 0.2,
                 limit: float = 0.03, kr: float = 0.3, rot_limit: float = 0.25,
                 squeeze_rate: float = 0.005, lead: float = 0.048):
        self.task, self.grip, self.goal, self.name, self.tol = task, grip, goal, name, tol
        self.below_ok = below_ok
        self.step, self.ki, self.limit, self.kr, self.rot_limit = step, ki, limit, kr, rot_limit
        self.squeeze_rate, self.lead = squeeze_rate, lead

    def error(self, env: BimanualTask) -> tuple[float, float]:
        """Distance of the ball from the goal (with ``below_ok``, a ball below the goal
        counts only horizontally); the rotation is not judged."""
        delta = self.task.ball(env.model, env.data) - self.goal(env)
        if self.below_ok:
            delta[2] = max(delta[2], 0.0)
        return float(np.linalg.norm(delta)), 0.0

    def __call__(self, env: BimanualTask) -> Waypoint:
        g, task = self.grip, self.task
        ball, goal = task.ball(env.model, env.data), self.goal(env)
        if g.aim is None:
            g.aim = ball.copy()
        if np.array_equal(g.aim, goal):  # integrate the steady error only: no wind-up
            g.offset += self.ki * (g.aim - ball)
            g.offset *= min(1.0, self.limit / max(float(np.linalg.norm(g.offset)), 1e-12))
        g.depth = min(task.squeeze, g.depth + self.squeeze_rate)
        delta = goal - g.aim
        dist = np.linalg.norm(delta)
        step = min(self.step, 0.3 * dist + 0.002)  # slowing down near the goal
        aim = goal.copy() if dist <= step else g.aim + delta * step / dist
        tcp = env.tcp_poses()
        targets = task.hold(aim + g.offset, -g.depth)
        if max(np.abs(targets[s].T_world_tcp.translation - tcp[s].translation).max()
               for s in SIDES) <= self.lead:
            g.aim = aim
        else:  # wait for the arms to catch up
            targets = task.hold(g.aim + g.offset, -g.depth)
        for side in SIDES:
            T = targets[side].T_world_tcp
            r = g.rotation[side] + self.kr * pin.log3(T.rotation @ tcp[side].rotation.T)
            g.rotation[side] = r * min(1.0, self.rot_limit / max(float(np.linalg.norm(r)), 1e-12))
            targets[side] = ArmWaypoint(pin.SE3(pin.exp3(g.rotation[side]) @ T.rotation,
                                                T.translation), targets[side].gripper)
        return Waypoint(*left_right(targets), name=self.name, update=self, error=self.error,
                        **self.tol)


class PlaceBallTask(TaskDef):
    name = "place_ball"
    prompt = "Squeeze the ball between both grippers and place it in the box."
    horizon = 160

    def __init__(self, ball: BallSpec = BallSpec(), box: BoxSpec = BoxSpec()):
        self.ball_spec = ball
        self.box_spec = box
        self.squeeze = 0.025
        """How far inside the ball the fingertip targets lie while holding it [m]."""
        self._R_world_task = np.eye(3)

    # ------------------------------------------------------------------ build
    def build(self, spec: mujoco.MjSpec) -> None:
        b, x = self.ball_spec, self.box_spec
        ball = add_free_body(spec, "ball")
        geom = ball.add_geom(name="ball", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                             size=[b.radius, 0, 0], rgba=[0.9, 0.55, 0.1, 1.0])
        b.contact.apply(geom)
        geom.priority = b.priority
        build_open_box(spec, "box", x.shape)

    # -------------------------------------------------------------- episodes
    def randomize(self, model, data, rng, T_world_task) -> None:
        b, x = self.ball_spec, self.box_spec
        self._R_world_task = T_world_task.rotation.copy()
        bxy = np.asarray(b.region) + rng.uniform(-b.half_range, b.half_range, size=2)
        cxy = np.asarray(x.region) + rng.uniform(-x.half_range, x.half_range, size=2)
        yaw = rng.uniform(-np.pi, np.pi)
        T_ball = T_world_task * yaw_pose(bxy[0], bxy[1], b.radius, 0.0)
        T_box = T_world_task * yaw_pose(cxy[0], cxy[1], box_floor_z(x.shape), yaw)
        set_free_pose(model, data, "ball", T_ball.translation, matrix_to_quat(T_ball.rotation))
        set_mocap_pose(model, data, "box", T_box)

    def ball(self, model, data) -> np.ndarray:
        return data.xpos[model.body("ball").id].copy()

    def box(self, model, data) -> pin.SE3:
        """The box frame: centre of the floor's top face."""
        return mocap_pose(model, data, "box")

    def observe(self, model, data) -> dict[str, np.ndarray]:
        box = self.box(model, data)
        return {"ball_pos": self.ball(model, data), "box_pos": box.translation,
                "box_quat": matrix_to_quat(box.rotation)}

    def poses(self, model, data) -> dict[str, PoseFeature]:
        # a sphere has no orientation of its own: its frame is aligned with the task frame
        return {"ball": PoseFeature(pin.SE3(self._R_world_task, self.ball(model, data)),
                                    np.zeros(0)),
                "box": PoseFeature(self.box(model, data), np.zeros(0))}

    def in_box(self, model, data) -> bool:
        """The ball centre inside the box's inner footprint and the ball resting low: its
        centre at most ``REST_TOL`` above resting on the floor, slower than ``REST_SPEED``."""
        b, x = self.ball_spec, self.box_spec
        rel = self.box(model, data).actInv(self.ball(model, data))
        inside = np.abs(rel[:2]).max() <= x.inner_half
        low = rel[2] <= b.radius + REST_TOL
        speed = np.linalg.norm(data.qvel[free_joint_qvel(model, "ball")][:3])
        return bool(inside and low and speed <= REST_SPEED)

    def success(self, model, data) -> bool:
        if not self.in_box(model, data):
            return False
        ball = {model.geom("ball").id}
        return not any(touching(model, data, ball, f"{side}/") for side in SIDES)

    def failure(self, model, data) -> str:
        return "ball in the box but still touched" if self.in_box(model, data) \
            else "ball not in the box"

    # ------------------------------------------------------------------ expert
    @property
    def up(self) -> np.ndarray:
        """The task frame's vertical (the world's, under a yaw-only global transform)."""
        return self._R_world_task[:, 2]

    def approach(self, side: str) -> np.ndarray:
        """Unit vector from the ball toward ``side``'s arm (the rig's ±y axis)."""
        return self._R_world_task[:, 1] * (1.0 if side == "left" else -1.0)

    def grasp_rotation(self, side: str) -> np.ndarray:
        """TCP rotation of ``side``: fingers pointing down and leaning ``TILT`` toward the
        ball, the flat face of the closed fingertips (TCP +x) toward the ball, the closing
        axis (the hand's width) along the rig's x axis."""
        sign = 1.0 if side == "left" else -1.0
        x, y, z = (self._R_world_task[:, i] for i in range(3))
        upright = np.column_stack([-sign * y, -sign * x, -z])
        return upright @ pin.utils.rotate("y", TILT)

    def hold(self, centre: np.ndarray, gap: float, lift: float = 0.0,
             gripper: float = 1.0) -> dict[str, ArmWaypoint]:
        """Both TCPs where their fingertip faces are ``gap`` from a ball at ``centre``
        (negative: ``-gap`` further in along the rig's y, a squeeze), at the contact point
        ``CONTACT_DOWN`` below the TCP, raised by ``lift``.

        The squeeze is horizontal, not along the leaning face's normal, so that a blocked
        hand stays at the height where the ball meets its fingertips."""
        up = self.up
        touch = np.array([self.ball_spec.radius + FINGER_HALF + max(gap, 0.0), 0.0,
                          CONTACT_DOWN])
        out = {}
        for s in SIDES:
            R = self.grasp_rotation(s)
            p = centre - R @ touch + lift * up + min(gap, 0.0) * self.approach(s)
            out[s] = ArmWaypoint(pin.SE3(R, p), gripper)
        return out

    def squeeze_targets(self, centre: np.ndarray) -> dict[str, ArmWaypoint]:
        """TCP targets holding a ball centred at ``centre``: ``self.squeeze`` inside it."""
        return self.hold(centre, -self.squeeze)

    def rest(self, env: BimanualTask, height: float = 0.0) -> np.ndarray:
        """Ball centre resting on the box floor (raised by ``height``)."""
        return self.box(env.model, env.data).translation \
            + (self.ball_spec.radius + height) * self.up

    def plan(self, env: BimanualTask) -> list[Waypoint]:
        up = self.up
        start = self.ball(env.model, env.data)
        carry = self.box_spec.wall + self.box_spec.wall_height + 0.05  # clearance
        lift = start + carry * up

        def over_box(e: BimanualTask) -> np.ndarray:
            return self.rest(e, carry)

        def near(e: BimanualTask) -> np.ndarray:
            return self.rest(e, 0.02)

        def down(e: BimanualTask) -> np.ndarray:
            return self.rest(e, 0.002)

        grip = Grip()

        def servo(goal, name: str, below_ok: bool = False, step: float = 0.02,
                  check: bool = True, **tol) -> Waypoint:
            """A :class:`BallServo` stage; its initial value, checked before the episode,
            assumes the ball where the goal is."""
            servo = BallServo(self, grip, goal, name, tol, below_ok=below_ok, step=step)
            return Waypoint(*left_right(self.squeeze_targets(goal(env))), name=name,
                            update=servo, error=servo.error, check=check, **tol)

        release: dict[str, np.ndarray] = {}

        def apart(name: str, dz: float, **tol):
            """The hands 5 cm back along their fingertip faces' normals from where they
            released the ball (the hold positions, seen at the first call), raised by dz."""
            def update(e: BimanualTask) -> Waypoint:
                if not release:
                    tcp = e.tcp_poses()
                    release.update({s: tcp[s].translation for s in SIDES})
                return Waypoint(*left_right({s: ArmWaypoint(pin.SE3(
                    self.grasp_rotation(s), release[s] - 0.05 * self.grasp_rotation(s)[:, 0]
                    + dz * up), 1.0) for s in SIDES}), name=name, update=update, **tol)
            return update

        placed = self.rest(env)
        return [
            Waypoint(*left_right(self.hold(start, 0.03, 0.12)), name="above the ball",
                     pos_tol=0.01, rot_tol=np.deg2rad(5.0)),
            Waypoint(*left_right(self.hold(start, 0.03)), name="beside the ball", pos_tol=0.004),
            # a wait while the squeeze builds up (the ball stays where it is)
            servo(lambda e: start, "squeeze", pos_tol=0.01, min_steps=10, check=False),
            servo(lambda e: lift, "lift", pos_tol=0.01),
            servo(over_box, "over the box", pos_tol=0.01),
            servo(near, "into the box", pos_tol=0.01),
            # slowly, so that the hands do not overshoot and slide down along the ball
            servo(down, "onto the floor", below_ok=True, pos_tol=0.004, step=0.003),
            Waypoint(*left_right(self.hold(placed, 0.05)), name="apart", pos_tol=0.01,
                     update=apart("apart", 0.0, pos_tol=0.01)),
            Waypoint(*left_right(self.hold(placed, 0.05, 0.1)), name="up", pos_tol=0.01,
                     update=apart("up", 0.10, pos_tol=0.01)),
        ]


register_task(PlaceBallTask)
