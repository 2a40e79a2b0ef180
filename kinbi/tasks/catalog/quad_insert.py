"""``quad_insert`` (thesis A.7, after Drolet et al.): a bracket onto four pins, 1 mm clearance.

A flat bracket with four square holes and two upright handles lies on the table in front
of the right arm; a stand with four pins is in front of the left arm. Both arms grasp the
handles, lift the bracket, carry it over the stand and lower it onto the pins. Each hole is
1 mm wider than its pin (0.5 mm per side); the pins have rounded tips. Bracket and stand
centres are drawn in 4 × 4 cm squares, their yaws in ±15°. Success: the bracket is seated —
resting on the stand base with every pin inside its hole.

The stand is a mocap body: immovable, and its pose is part of the MuJoCo state.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.robots.rig import SIDES, yaw_pose
from kinbi.sim.lie import matrix_to_quat
from kinbi.tasks.base import BimanualTask, PoseFeature, TaskDef
from kinbi.tasks.expert import ArmWaypoint, Waypoint, left_right
from kinbi.tasks.grasps import handle_grasps, raised
from kinbi.tasks.objects import ContactSpec, add_box, add_free_body, body_pose, set_free_pose
from kinbi.tasks.registry import register_task


@dataclass(frozen=True)
class QuadInsertSpec:
    """Dimensions [m]. Holes sit at (±hole_x, ±hole_y) in the bracket frame, pins likewise."""

    plate_half: tuple[float, float, float] = (0.055, 0.10, 0.005)
    hole_x: float = 0.03
    hole_y: float = 0.06
    pin_radius: float = 0.005
    clearance: float = 0.001          # hole width − pin diameter
    pin_height: float = 0.03          # above the stand base, tip included
    base_half: tuple[float, float, float] = (0.045, 0.075, 0.02)
    handle_half: tuple[float, float, float] = (0.0125, 0.012, 0.025)
    bracket_y: float = -0.135         # centre of the bracket's 4 x 4 cm region, rig frame
    stand_y: float = 0.135
    # stiff contacts: a gripper's 12 N squeeze sinks < 1 mm into the handles
    contact: ContactSpec = ContactSpec(friction=(1.0, 0.01, 0.0001), solref=(0.004, 1.0),
                                       solimp=(0.95, 0.99, 0.001, 0.5, 2.0), density=500.0)

    @property
    def hole_half(self) -> float:
        return self.pin_radius + self.clearance / 2

    @property
    def seated_z(self) -> float:
        """Bracket centre height above the stand origin when seated."""
        return 2 * self.base_half[2] + self.plate_half[2]


class BracketServo:
    """Dynamic waypoint that puts the carried bracket ``height`` above its seat.

    Both TCPs move by the rigid correction that takes the observed bracket B to the aim A,
    T_tcp* = A B⁻¹ T_tcp, so slip in the grasp cancels. The aim is the goal plus an integral
    of the position error (gain ``ki`` per step, at most ``limit``): the compliant OSC lets
    the payload sag by ~m g / Kp, and the integral removes that offset.
    """

    def __init__(self, task: QuadInsertTask, height: float, name: str, tol: dict,
                 ki: float = 0.3, limit: float = 0.03, below_ok: bool = False):
        self.task, self.height, self.name, self.tol = task, height, name, tol
        self.below_ok = below_ok
        self.ki, self.limit = ki, limit
        self.offset = np.zeros(3)

    def targets(self, env: BimanualTask, tcp: dict[str, pin.SE3],
                bracket: pin.SE3) -> dict[str, ArmWaypoint]:
        goal = self.task.goal(env.model, env.data, self.height)
        aim = pin.SE3(goal.rotation, goal.translation + self.offset)
        correction = aim * bracket.inverse()
        return {s: ArmWaypoint(correction * tcp[s], 1.0) for s in SIDES}

    def error(self, env: BimanualTask) -> tuple[float, float]:
        return self.task.bracket_error(env, self.height, self.below_ok)

    def __call__(self, env: BimanualTask) -> Waypoint:
        model, data = env.model, env.data
        bracket = self.task.bracket(model, data)
        goal = self.task.goal(model, data, self.height)
        self.offset += self.ki * (goal.translation - bracket.translation)
        norm = np.linalg.norm(self.offset)
        if norm > self.limit:
            self.offset *= self.limit / norm
        return Waypoint(*left_right(self.targets(env, env.tcp_poses(), bracket)),
                        name=self.name, update=self, error=self.error, **self.tol)


class QuadInsertTask(TaskDef):
    name = "quad_insert"
    prompt = "Carry the bracket with both arms and seat it on the four pins."
    horizon = 300
    separation = 1.2

    def __init__(self, dims: QuadInsertSpec = QuadInsertSpec()):
        self.dims = dims

    # ------------------------------------------------------------------ build
    def build(self, spec: mujoco.MjSpec) -> None:
        d = self.dims
        body = add_free_body(spec, "bracket")
        W, L, T = d.plate_half
        a, b, h = d.hole_x, d.hole_y, d.hole_half
        grey = (0.75, 0.75, 0.8, 1.0)
        # the plate as 9 boxes around 4 holes: 3 full-length strips along y ...
        strips = {"s0": (-W, -a - h), "s1": (-a + h, a - h), "s2": (a + h, W)}
        for label, (x0, x1) in strips.items():
            add_box(body, f"bracket_{label}", ((x1 - x0) / 2, L, T), ((x0 + x1) / 2, 0, 0),
                    d.contact, grey)
        # ... and, in each hole column, 3 pieces between and beyond the holes
        for cx in (-a, a):
            for j, (y0, y1) in enumerate(((-L, -b - h), (-b + h, b - h), (b + h, L))):
                add_box(body, f"bracket_c{'n' if cx < 0 else 'p'}{j}", (h, (y1 - y0) / 2, T),
                        (cx, (y0 + y1) / 2, 0), d.contact, grey)
        hx, hy, hz = d.handle_half
        for sign, label in ((1, "py"), (-1, "ny")):
            y = sign * (L - hy)
            add_box(body, f"bracket_handle_{label}", (hx, hy, hz), (0, y, T + hz), d.contact,
                    (0.2, 0.4, 0.85, 1.0))
            body.add_site(name=f"bracket_handle_{label}", pos=[0, y, T + 2 * hz],
                          size=[0.005] * 3, group=4)
        stand = spec.worldbody.add_body(name="stand", mocap=True)
        bx, by, bz = d.base_half
        add_box(stand, "stand_base", (bx, by, bz), (0, 0, bz), d.contact, (0.4, 0.3, 0.25, 1.0))
        shaft = d.pin_height - d.pin_radius
        for i, (px, py) in enumerate(((a, b), (-a, b), (a, -b), (-a, -b))):
            geom = stand.add_geom(name=f"stand_pin{i}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                                  size=[d.pin_radius, shaft / 2, 0],
                                  pos=[px, py, 2 * bz + shaft / 2], rgba=[0.8, 0.7, 0.2, 1])
            d.contact.apply(geom)

    # -------------------------------------------------------------- episodes
    def randomize(self, model, data, rng, T_world_task) -> None:
        d = self.dims

        def draw(y: float) -> pin.SE3:
            xy = rng.uniform(-0.02, 0.02, size=2)
            return yaw_pose(xy[0], y + xy[1], 0.0, rng.uniform(-np.pi / 12, np.pi / 12))

        bracket, stand = T_world_task * draw(d.bracket_y), T_world_task * draw(d.stand_y)
        lift = pin.SE3(np.eye(3), np.array([0.0, 0.0, d.plate_half[2]]))
        T = bracket * lift
        set_free_pose(model, data, "bracket", T.translation, matrix_to_quat(T.rotation))
        mocap = model.body_mocapid[model.body("stand").id]
        data.mocap_pos[mocap] = stand.translation
        data.mocap_quat[mocap] = matrix_to_quat(stand.rotation)

    def bracket(self, model, data) -> pin.SE3:
        return body_pose(model, data, "bracket")

    def stand(self, model, data) -> pin.SE3:
        return body_pose(model, data, "stand")

    def handles(self, model, data) -> dict[str, np.ndarray]:
        return {side: data.site_xpos[model.site(f"bracket_handle_{label}").id].copy()
                for side, label in zip(SIDES, ("py", "ny"), strict=True)}

    def observe(self, model, data) -> dict[str, np.ndarray]:
        bracket, stand, handles = (self.bracket(model, data), self.stand(model, data),
                                   self.handles(model, data))
        return {"bracket_pos": bracket.translation,
                "bracket_quat": matrix_to_quat(bracket.rotation),
                "handle_left_pos": handles["left"], "handle_right_pos": handles["right"],
                "stand_pos": stand.translation, "stand_quat": matrix_to_quat(stand.rotation)}

    def poses(self, model, data) -> dict[str, PoseFeature]:
        bracket = self.bracket(model, data)
        out = {"bracket": PoseFeature(bracket, np.zeros(0)),
               "stand": PoseFeature(self.stand(model, data), np.zeros(0))}
        for side, pos in self.handles(model, data).items():
            out[f"handle_{side}"] = PoseFeature(pin.SE3(bracket.rotation, pos), np.zeros(0))
        return out

    def relative(self, model, data) -> pin.SE3:
        """Bracket pose in the stand frame."""
        return self.stand(model, data).actInv(self.bracket(model, data))

    def success(self, model, data) -> bool:
        d = self.dims
        rel = self.relative(model, data)
        seated = abs(rel.translation[2] - d.seated_z) < 0.003
        aligned = np.abs(rel.translation[:2]).max() < d.clearance / 2 + 0.0005
        tilt = np.linalg.norm(pin.log3(rel.rotation))
        return bool(seated and aligned and tilt < np.deg2rad(3.0))

    def failure(self, model, data) -> str:
        rel = self.relative(model, data)
        offset = np.abs(rel.translation[:2]).max()
        if offset >= self.dims.clearance / 2 + 0.0005:
            return f"pins {1000 * offset:.1f} mm off their holes"
        tilt = np.rad2deg(np.linalg.norm(pin.log3(rel.rotation)))
        if tilt >= 3.0:
            return f"bracket tilted {tilt:.1f} deg"
        return f"bracket {1000 * (rel.translation[2] - self.dims.seated_z):.1f} mm from seated"

    # ------------------------------------------------------------------ expert
    def goal(self, model, data, height: float) -> pin.SE3:
        """Bracket pose ``height`` above its seated pose on the stand."""
        return self.stand(model, data) * pin.SE3(
            np.eye(3), np.array([0.0, 0.0, self.dims.seated_z + height]))

    def bracket_error(self, env: BimanualTask, height: float,
                      below_ok: bool = False) -> tuple[float, float]:
        """(position [m], rotation [rad]) error of the bracket against :meth:`goal`.

        With ``below_ok`` a bracket lower than the goal (already on the pins) counts only
        its horizontal error.
        """
        goal, bracket = self.goal(env.model, env.data, height), self.bracket(env.model, env.data)
        delta = goal.actInv(bracket.translation)
        if below_ok:
            delta[2] = max(delta[2], 0.0)
        return (float(np.linalg.norm(delta)),
                float(np.linalg.norm(pin.log3(goal.rotation @ bracket.rotation.T))))

    def plan(self, env: BimanualTask) -> list[Waypoint]:
        model, data, d = env.model, env.data, self.dims
        bracket = self.bracket(model, data)
        handles = self.handles(model, data)
        grasp = handle_grasps(bracket.rotation, handles, env.tcp_poses(), dz=-0.012)
        at = partial(raised, grasp)

        clear = d.pin_height + 0.05  # bracket bottom above the pin tips while carrying

        def goal(height: float, name: str, below_ok: bool = False, **tol) -> Waypoint:
            """Dynamic: a PI servo on the observed bracket pose (see :class:`BracketServo`);
            its initial value, checked before the episode, assumes the planned grasp."""
            servo = BracketServo(self, height, name, tol, below_ok=below_ok)
            first = servo.targets(env, grasp, self.bracket(model, data))
            return Waypoint(*left_right(first), name=name, update=servo, error=servo.error, **tol)

        return [
            Waypoint(*left_right(at(0.08, -1.0)), name="above handles", pos_tol=0.01,
                     rot_tol=np.deg2rad(5)),
            Waypoint(*left_right(at(0.0, -1.0)), name="at handles", pos_tol=0.003),
            Waypoint(*left_right(at(0.0, 1.0)), name="close grippers", pos_tol=0.01, min_steps=12),
            Waypoint(*left_right(at(0.12, 1.0)), name="lift", pos_tol=0.01, speed=0.3),
            goal(clear, "over the stand", pos_tol=0.004, rot_tol=np.deg2rad(1.0), speed=0.3),
            goal(d.pin_height + 0.003, "onto the pin tips", below_ok=True, pos_tol=0.0006,
                 rot_tol=np.deg2rad(0.3), max_steps=80, speed=0.3),
            goal(-0.01, "insert", pos_tol=0.002, max_steps=80, speed=0.3),
        ]


register_task(QuadInsertTask)
