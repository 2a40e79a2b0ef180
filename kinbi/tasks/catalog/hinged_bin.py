"""``hinged_bin`` (thesis A.8): the arms put the hammer into a bin under a hinged lid.

Geometry (rig frame: x toward the camera, the left arm at +y). The bin is an open box, a
mocap body (immovable, its pose part of the MuJoCo state) of inner length 25 cm, width
13 cm and wall height 5 cm above its floor. Bin frame: origin at the centre of the floor's
top face, +x along the length from the open side (front) to the hinge (back), z up. The lid
is a plate as large as the bin's outer top, a child body hinged on the top edge of the back
wall about the bin's y axis. Its angle θ (0 closed … :attr:`LidSpec.max_angle` = 70°) is
limited by the hinge range, so an opened lid falls shut when released (the gravity torque
about the hinge, ∝ cos θ, never vanishes below 90°); closed, it rests on the hinge limit,
level with the wall tops. A handle stands on the lid next to its free (front) edge: a
stem the fingers pinch along the hinge axis, under a knob that catches the finger pads.
The bin stands in front of the left arm with its front, the side toward which the lid
opens, facing the table centre line (-y, the right arm): its floor centre is drawn in a
10 × 10 cm square at (0.17, 0.05) m, its yaw in 90° ± 22.5°.

The hammer (see :mod:`kinbi.tasks.hammer`; handle thickness 3–4 cm and length 10–15 cm per
episode) lies flat in front of the right arm, its head toward the right arm's base: handle
centre in a 10 × 10 cm square at (-0.17, -0.07) m, 40–55 cm from the right arm's base,
yaw -90° ± 22.5°.

Expert. The right arm picks the hammer with a top grasp next to the head (near its centre
of mass) while the left arm grips the lid handle from above, its fingers closing along the
hinge axis, and swings the lid open along the handle's arc to 65° (:class:`LidServo`).
The right arm brings the hammer in over the bin's front wall, head first toward the front,
lowers it to 1.5 cm above the floor and lets go, rises and parks out of the lid's sweep.
The left arm then lets go of the lid, which swings shut on its damped hinge in 0.7 s, and
backs away. (Lowering the lid by hand takes the left shoulder through its singular pose,
joint 2 at zero, where both trackers can stall or whip the elbow round and drop the
handle.) Which tilt of the left hand about the hinge axis keeps its wrist within the joint
limits along the arc depends on the bin's pose: :meth:`HingedBinTask.plans` offers
several.

Success: the hammer lies inside the bin (handle centre, free end and the head's corners
within the inner volume), the lid is closed (θ below :attr:`LidSpec.closed_angle`, 3°)
and no body of either arm touches the hammer or the lid.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.robots.rig import SIDES, yaw_pose
from kinbi.sim.lie import matrix_to_quat
from kinbi.sim.scene import GRASP_FRICTION
from kinbi.tasks.base import BimanualTask, PoseFeature, TaskDef
from kinbi.tasks.contacts import touching
from kinbi.tasks.containers import (
    BinSpec,
    LidSpec,
    build_hinged_bin,
    inside,
    mocap_pose,
    set_mocap_pose,
)
from kinbi.tasks.expert import ArmWaypoint, Follow, Parking, Retreat, Waypoint, stage
from kinbi.tasks.hammer import (
    HEAD_LENGTH,
    HEAD_WIDTH,
    HammerSizes,
    HammerSpec,
    build_hammer,
    hammer_geoms,
)
from kinbi.tasks.hammer_pick import PRE_GRASP, backed_off, lifted, top_grasp
from kinbi.tasks.objects import body_pose, set_free_pose
from kinbi.tasks.registry import register_task

BIN, LID = BinSpec(), LidSpec()
"""The bin and lid of the task (thesis A.8)."""


class HingedBinTask(TaskDef):
    name = "hinged_bin"
    prompt = "Hold the bin's lid open with one arm and put the hammer in with the other."
    horizon = 300
    hammer_sizes = HammerSizes(length=(0.10, 0.15))
    friction = GRASP_FRICTION
    hammer_region = ((-0.17, -0.07), 0.05)
    """Centre (rig frame x, y) and half side [m] of the hammer's handle-centre square."""
    hammer_yaw = (-np.pi / 2, np.pi / 8)
    """Nominal yaw of the hammer's head direction (toward the right arm) and its range."""

    # expert: the right arm and the hammer
    lift = 0.15
    """Height [m] the right arm lifts the hammer by before carrying it."""
    carry_clearance = 0.025
    """Height [m] of the carried hammer's underside above the bin walls."""
    front_approach = 0.08
    """The carried hammer first goes this far [m] in front of its place over the bin."""
    carry_speed = 0.6
    """Largest delta action while the hammer goes in over the bin and down."""
    front_gap = 0.01
    """Gap [m] between the placed hammer's head and the bin's front wall."""
    drop = 0.015
    """Height [m] above resting on the floor at which the right arm lets the hammer go."""
    right_parking = (-0.12, -0.20, 0.28)
    """Where (rig frame [m]) the right TCP waits while the lid closes: out of the lid's
    sweep and clear of the left arm."""

    # expert: the left arm and the lid
    open_angle = np.deg2rad(65.0)
    """Lid angle the left arm holds while the hammer goes in."""
    min_open_angle = np.deg2rad(55.0)
    """A lid that stalls on its way to :attr:`open_angle` counts as open above this."""
    left_back_off = 0.10
    """How far [m] the left hand backs away from the handle once it has let go."""
    lid_gain = 0.6
    """The commanded lid angle leads the measured one by this fraction of the way to the
    goal (at most :attr:`lid_lead`): the hand slows down before the goal instead of
    overshooting it into the hinge limit."""
    lid_lead = np.deg2rad(6.0)
    """Largest lead [rad] of the commanded lid angle over the measured one (see
    :class:`LidServo`): the hand swings the lid at about 2.5 cm per step at most."""
    grasp_tilts = tuple(np.deg2rad(t) for t in (15.0, 20.0, 10.0, 25.0, 5.0))
    """Tilts of the handle grasp (see :meth:`handle_grasp`), one plan each, best first."""
    grip_depth = 0.013
    """The left TCP grips the stem this far below the knob [m]: the Panda's finger pads
    reach 9 mm either side of the TCP along the approach, so 4 mm stay between pads and
    knob (a hand tilted by 25° tips its pad corners by 3.7 mm) and the fingertips stay
    2 cm above the plate."""

    def __init__(self, bin_spec: BinSpec = BIN, lid: LidSpec = LID):
        self.bin_spec = bin_spec
        self.lid = lid
        self.hammer = HammerSpec()

    # ------------------------------------------------------------------ build
    def sample_params(self, rng: np.random.Generator) -> tuple[float, ...]:
        return self.hammer_sizes.sample(rng)

    def build(self, spec: mujoco.MjSpec) -> None:
        self.hammer = self.hammer_sizes.hammer(self.params, self.hammer)
        build_hammer(spec, self.hammer)
        build_hinged_bin(spec, "bin", self.bin_spec, self.lid)

    # -------------------------------------------------------------- episodes
    def randomize(self, model, data, rng, T_world_task) -> None:
        b = self.bin_spec
        (hx, hy), hr = self.hammer_region
        yaw0, yaw_range = self.hammer_yaw
        T = T_world_task * yaw_pose(hx + rng.uniform(-hr, hr), hy + rng.uniform(-hr, hr),
                                    self.hammer.thickness / 2,
                                    yaw0 + rng.uniform(-yaw_range, yaw_range))
        set_free_pose(model, data, "hammer", T.translation, matrix_to_quat(T.rotation))
        bx, by = b.region
        T_bin = T_world_task * yaw_pose(bx + rng.uniform(-b.half_range, b.half_range),
                                        by + rng.uniform(-b.half_range, b.half_range),
                                        b.wall, b.yaw + rng.uniform(-b.yaw_range, b.yaw_range))
        set_mocap_pose(model, data, "bin", T_bin)
        data.qpos[model.jnt_qposadr[model.joint("bin_hinge").id]] = 0.0

    # -------------------------------------------------------------- state
    def bin(self, model, data) -> pin.SE3:
        """The bin frame (floor top centre) in the world."""
        return mocap_pose(model, data, "bin")

    def lid_angle(self, model, data) -> float:
        return float(data.qpos[model.jnt_qposadr[model.joint("bin_hinge").id]])

    def handle(self, model, data) -> pin.SE3:
        """Pose of the lid handle's centre (axes of the lid) in the world."""
        i = model.site("bin_handle").id
        return pin.SE3(data.site_xmat[i].reshape(3, 3).copy(), data.site_xpos[i].copy())

    def T_bin_lid(self, angle: float) -> pin.SE3:
        """Lid frame (on the hinge line) in the bin frame at lid ``angle``."""
        ox, _ = self.bin_spec.outer_half
        return pin.SE3(pin.utils.rotate("y", angle), np.array([ox, 0.0, self.bin_spec.height]))

    def hammer_points(self, H: pin.SE3) -> np.ndarray:
        """Handle centre, free end and the head's four corners (mid-plane) in the world."""
        L = self.hammer.length / 2
        w = HEAD_WIDTH / 2
        local = np.array([[0, 0, 0], [-L, 0, 0], [L, w, 0], [L, -w, 0],
                          [L + HEAD_LENGTH, w, 0], [L + HEAD_LENGTH, -w, 0]], dtype=float)
        return (H.rotation @ local.T).T + H.translation

    def observe(self, model, data) -> dict[str, np.ndarray]:
        H, B, G = body_pose(model, data, "hammer"), self.bin(model, data), \
            self.handle(model, data)
        return {"hammer_pos": H.translation, "hammer_quat": matrix_to_quat(H.rotation),
                "bin_pos": B.translation, "bin_quat": matrix_to_quat(B.rotation),
                "lid_handle_pos": G.translation, "lid_handle_quat": matrix_to_quat(G.rotation)}

    def poses(self, model, data) -> dict[str, PoseFeature]:
        size = np.array([self.hammer.thickness, self.hammer.length])
        return {"hammer": PoseFeature(body_pose(model, data, "hammer"), size),
                "bin": PoseFeature(self.bin(model, data), np.zeros(0)),
                "lid_handle": PoseFeature(self.handle(model, data),
                                          np.array([self.lid_angle(model, data)]))}

    def hammer_inside(self, model, data) -> bool:
        points = self.hammer_points(body_pose(model, data, "hammer"))
        return inside(self.bin(model, data), self.bin_spec.box, points)

    def lid_closed(self, model, data) -> bool:
        return self.lid_angle(model, data) < self.lid.closed_angle

    def touched(self, model, data) -> bool:
        """Whether any arm body touches the hammer or the lid."""
        lid_body = model.body("bin_lid").id
        geoms = set(hammer_geoms(model)) | {g for g in range(model.ngeom)
                                            if model.geom_bodyid[g] == lid_body}
        return any(touching(model, data, geoms, f"{side}/") for side in SIDES)

    def success(self, model, data) -> bool:
        return bool(self.hammer_inside(model, data) and self.lid_closed(model, data)
                    and not self.touched(model, data))

    def failure(self, model, data) -> str:
        if not self.hammer_inside(model, data):
            return "hammer not in the bin"
        if not self.lid_closed(model, data):
            return "lid not closed"
        return "bin closed but still touched"

    # ------------------------------------------------------------------ expert
    def handle_grasp(self, B: pin.SE3, angle: float, tilt: float = 0.0) -> pin.SE3:
        """Left TCP gripping the handle at lid ``angle``: fingers closing along the hinge
        axis (TCP y = lid y, TCP x toward the free edge, so that the wrist's side lies
        toward the hinge and the left arm), approach along −lid z turned by ``tilt`` about
        the closing axis (positive: the hand leans out over the lid's free edge)."""
        hz = self.lid.handle_half[2]
        ox, _ = self.bin_spec.outer_half
        p = np.array([-2 * ox + self.lid.handle_inset, 0.0,
                      self.lid.thickness + 2 * hz - self.grip_depth])
        y = np.array([0.0, 1.0, 0.0])
        z = pin.utils.rotate("y", -tilt) @ np.array([0.0, 0.0, -1.0])
        return B * self.T_bin_lid(angle) * pin.SE3(np.column_stack([np.cross(y, z), y, z]), p)

    def hammer_goal(self, B: pin.SE3, raise_by: float, forward: float = 0.0) -> pin.SE3:
        """Hammer pose in the bin: head toward the front wall, ``raise_by`` above resting
        (and moved ``forward`` along −bin x, toward the front)."""
        L = self.hammer.length / 2
        x_head = -self.bin_spec.inner[0] / 2 + self.front_gap + HEAD_LENGTH
        # hammer +x (toward the head) along −bin x, hammer z up
        R = np.diag([-1.0, -1.0, 1.0])
        p = np.array([x_head + L - forward, 0.0, self.hammer.thickness / 2 + raise_by])
        return B * pin.SE3(R, p)

    def pick_waypoints(self, env: BimanualTask) -> tuple[list[ArmWaypoint], pin.SE3]:
        """Right-arm targets to pick the hammer with a top grasp next to its head (near the
        centre of mass): above, at, gripped, lifted; and the hammer's expected pose in the
        right TCP frame once held."""
        H = body_pose(env.model, env.data, "hammer")
        grasp = top_grasp(H.act(self.hammer.grasp_point("head")), H.rotation[:, 0],
                          env.tcp_poses()["right"].rotation)
        return [ArmWaypoint(lifted(grasp, PRE_GRASP), -1.0), ArmWaypoint(grasp, -1.0),
                ArmWaypoint(grasp, 1.0), ArmWaypoint(lifted(grasp, self.lift), 1.0)], \
            grasp.inverse() * H

    def plans(self, env: BimanualTask) -> list[list[Waypoint]]:
        """One plan per handle-grasp tilt, best first (which tilt keeps the left wrist
        within its limits along the lid's arc depends on where the bin stands)."""
        return [self.plan(env, tilt) for tilt in self.grasp_tilts]

    def plan(self, env: BimanualTask, tilt: float | None = None) -> list[Waypoint]:
        tilt = self.grasp_tilts[0] if tilt is None else tilt
        B = self.bin(env.model, env.data)
        pick, grip = self.pick_waypoints(env)
        above_hammer, at_hammer, grip_hammer, lift_hammer = pick
        lid = LidServo(self, B, tilt)
        closed = self.handle_grasp(B, 0.0, tilt)
        place = HammerPlacer(self, B, grip)
        right_clear = Retreat("right", place.target(self.drop, -1.0).planned.T_world_tcp)
        left_clear = Retreat("left", lid.planned(self.open_angle, -1.0).T_world_tcp)
        parking = Parking("right", env.rig.T_world_rig.act(np.asarray(self.right_parking)),
                          right_clear.start.rotation)
        carry_height = self.bin_spec.height + self.carry_clearance
        deg = np.deg2rad
        front = place.target(carry_height, forward=self.front_approach)
        ramp = deg(6.0)  # intermediate lid angles are passed, not stopped at
        return [
            stage("above hammer and handle", ArmWaypoint(backed_off(closed, 0.08), -1.0),
                  above_hammer, pos_tol=0.01, rot_tol=deg(5)),
            stage("at hammer and handle", ArmWaypoint(closed, -1.0), at_hammer,
                  pos_tol=0.003),
            stage("grip hammer and handle", ArmWaypoint(closed, 1.0), grip_hammer,
                  pos_tol=0.01, min_steps=12),
            stage("lift hammer, open lid to 25 deg", lid.to(deg(25.0)), lift_hammer,
                  done=lid.near(deg(25.0), ramp), judged=(), max_steps=40),
            stage("lift hammer, open lid to 45 deg", lid.to(deg(45.0)), lift_hammer,
                  done=lid.near(deg(45.0), ramp), judged=("right",), pos_tol=0.03,
                  rot_tol=deg(6), max_steps=40),
            # in over the front wall, out of the lid's way: the right wrist stays clear
            # of the raised lid and the left hand
            stage("carry to bin front, open lid", lid.to(self.open_angle), front,
                  done=lid.opened(self.open_angle, deg(3.0)), judged=("right",),
                  pos_tol=0.02, rot_tol=deg(6), max_steps=100),
            stage("carry over bin", lid.to(self.open_angle), place.target(carry_height),
                  judged=("right",), pos_tol=0.01, rot_tol=deg(4), speed=self.carry_speed),
            stage("lower hammer", lid.to(self.open_angle), place.target(self.drop),
                  done=place.lowered(self.drop), judged=(), speed=self.carry_speed),
            stage("release hammer", lid.to(self.open_angle), place.target(self.drop, -1.0),
                  judged=(), min_steps=8),
            stage("rise", lid.to(self.open_angle), right_clear.up(0.06),
                  judged=("right",), pos_tol=0.02, rot_tol=deg(10)),
            # the lid's sweep reaches 27 cm from the hinge: close it once the right hand
            # is near its parking place
            stage("back out", lid.to(self.open_angle), parking, judged=("right",),
                  pos_tol=0.06, rot_tol=deg(20)),
            # the lid swings shut on its damped hinge once let go of: lowering it by hand
            # would take the left shoulder through its singular pose (joint 2 at 0)
            stage("let go of lid", left_clear.back(0.0), parking, judged=(), min_steps=6),
            stage("back away from lid", left_clear.back(self.left_back_off), parking,
                  judged=("left",), pos_tol=0.02),
        ]


class LidServo:
    """Left-arm targets on the handle's arc.

    The TCP target lies on the arc at the measured lid angle plus at most ``task.lid_lead``
    toward the waypoint's goal, so the hand is pulled along the arc, never across it (a
    hand lagging far behind a target on the arc would cut the chord and pull the handle out
    of the fingers toward the hinge), and a lid that stops stops the hand. The target
    orientation is the grasp's at the measured angle: the hand turns with the lid instead of
    twisting the handle in its fingers.
    """

    def __init__(self, task: HingedBinTask, B: pin.SE3, tilt: float):
        self.task, self.B, self.tilt = task, B, tilt

    def planned(self, angle: float, gripper: float = 1.0) -> ArmWaypoint:
        return ArmWaypoint(self.task.handle_grasp(self.B, angle, self.tilt), gripper)

    def to(self, goal: float, gripper: float = 1.0) -> Follow:
        def fn(env: BimanualTask) -> ArmWaypoint:
            angle = self.task.lid_angle(env.model, env.data)
            lead = self.task.lid_lead
            step = float(np.clip(self.task.lid_gain * (goal - angle), -lead, lead))
            ahead = self.task.handle_grasp(self.B, angle + step, self.tilt)
            now = self.task.handle_grasp(self.B, angle, self.tilt)
            return ArmWaypoint(pin.SE3(now.rotation, ahead.translation), gripper)
        return Follow(fn, self.planned(goal, gripper))

    def near(self, goal: float, tol: float) -> Callable[[BimanualTask], bool]:
        return lambda env: abs(self.task.lid_angle(env.model, env.data) - goal) <= tol

    def opened(self, goal: float, tol: float, steps: int = 8) -> Callable[[BimanualTask], bool]:
        """Done (evaluated once per control step) when the lid is within ``tol`` of
        ``goal``, or when it has stalled above :attr:`HingedBinTask.min_open_angle`
        (turned less than 0.5° in ``steps`` steps: an arm caught near a singular pose),
        which leaves room enough for the hammer."""
        history: list[float] = []

        def done(env: BimanualTask) -> bool:
            angle = self.task.lid_angle(env.model, env.data)
            history.append(angle)
            stalled = (len(history) > steps and angle >= self.task.min_open_angle
                       and abs(history[-1 - steps] - angle) < np.deg2rad(0.5))
            return bool(abs(angle - goal) <= tol or stalled)
        return done


class HammerPlacer:
    """Right-arm targets that put the hammer, as held, at a height above its place in the
    bin. The grip (hammer pose in the TCP frame) is measured when the first target is
    computed, after the lift; before that (the reachability check) it is the planned one."""

    def __init__(self, task: HingedBinTask, B: pin.SE3, grip: pin.SE3):
        self.task, self.B, self.grip, self.measured = task, B, grip, False

    def target(self, raise_by: float, gripper: float = 1.0, forward: float = 0.0) -> Follow:
        def pose() -> pin.SE3:
            return self.task.hammer_goal(self.B, raise_by, forward) * self.grip.inverse()

        def fn(env: BimanualTask) -> ArmWaypoint:
            if not self.measured:
                H = body_pose(env.model, env.data, "hammer")
                self.grip = env.tcp_poses()["right"].inverse() * H
                self.measured = True
            return ArmWaypoint(pose(), gripper)
        return Follow(fn, ArmWaypoint(pose(), gripper))

    def lowered(self, raise_by: float, tol: float = 0.005) -> Callable[[BimanualTask], bool]:
        """Whether the hammer is within ``tol`` of its place ``raise_by`` above resting
        horizontally and at most ``tol`` above it (lower counts: a sagging arm may set it
        down early)."""
        def done(env: BimanualTask) -> bool:
            goal = self.task.hammer_goal(self.B, raise_by)
            delta = goal.actInv(body_pose(env.model, env.data, "hammer").translation)
            return bool(np.linalg.norm(delta[:2]) <= 2 * tol and delta[2] <= tol)
        return done


register_task(HingedBinTask)
