"""Picking the hammer from the table and handing it over with top grasps.

Shared by the experts of ``handover``, ``pick_place``, ``transport`` and ``hinged_bin``.

Grasps. A *top grasp* holds the handle from above: TCP z (approach) down, y (closing)
horizontal across the handle, x along it. A top grasp may be *tilted* by φ about its
closing axis, which leans the hand body away from a point on the handle,

    z = −cos φ e_z − sin φ u,        u: unit handle direction pointing away from the hand

so two hands holding one handle from above need only finger clearance between their TCPs
instead of the hand width (a Panda hand is ±3.2 cm thick along TCP x).

Grasp points. A gripper holds the hammer by friction alone, and the head makes it heavy at
one end: the two hands grip the handle on either side of the centre of mass, a few cm from
it (:func:`hand_points`), so that neither carries it by a long lever.

Handover. The giving arm lifts the hammer and carries it, handle horizontal, to a point
between the arms, turned (about the vertical only, as little as possible) so that its own
hand is on the giver's side and the other grasp point on the receiver's; the receiver grips
there with a top grasp tilted away from the giver; the giver opens and rises.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.tasks.base import BimanualTask
from kinbi.tasks.expert import ArmWaypoint, Waypoint, left_right
from kinbi.tasks.hammer import HEAD_LENGTH, HammerSpec
from kinbi.tasks.objects import body_pose

E_Z = np.array([0.0, 0.0, 1.0])
HAND_TILT = np.deg2rad(40.0)
"""Tilt of the receiving hand's top grasp away from the giving hand [rad]: enough for hands
5 cm apart on one handle; 9 cm apart need 20°."""
PRE_GRASP = 0.10
"""Distance [m] above (along the approach, backwards) a grasp at which the hand waits."""
SETTLE_SLACK = 0.02
"""Horizontal offset [m] from its goal within which a hammer laid in a box counts as down."""
CARRY_SPEED = 0.5
"""Largest delta action while a hammer is carried (0.5: 2.5 cm and 0.25 rad per step) so
that a hammer held by one end does not swing."""


def horizontal(v: np.ndarray) -> np.ndarray:
    """``v`` projected on the horizontal plane and normalised."""
    h = np.array([v[0], v[1], 0.0])
    return h / np.linalg.norm(h)


def top_grasp(point: np.ndarray, handle_dir: np.ndarray, R_current: np.ndarray,
              tilt: float = 0.0, lean: np.ndarray | None = None) -> pin.SE3:
    """TCP pose gripping the handle at ``point`` from above.

    ``handle_dir``: the handle axis (any sign); ``tilt`` [rad] leans the hand body along
    ``lean`` (a horizontal direction along the handle). Of the two closing directions the
    one whose rotation is closer to ``R_current`` is returned.
    """
    u = horizontal(handle_dir)
    lean = u if lean is None else horizontal(lean)
    z = -np.cos(tilt) * E_Z - np.sin(tilt) * lean
    candidates = []
    for sign in (1.0, -1.0):
        y = sign * np.cross(E_Z, u)
        candidates.append(np.column_stack([np.cross(y, z), y, z]))
    R = min(candidates, key=lambda C: np.linalg.norm(pin.log3(C.T @ R_current)))
    return pin.SE3(R, np.asarray(point, dtype=float).copy())


def wrist_headroom(env: BimanualTask, side: str, R_goal: np.ndarray,
                   p_goal: np.ndarray | None = None) -> float:
    """Predicted distance [rad] of ``side``'s last arm joint from its nearest limit once the
    TCP has turned from where it is to ``R_goal`` (and moved to ``p_goal``), assuming that
    joint takes the turn and also undoes the base joint's swing about the vertical:

        q_last + ω · a − Δφ (a · e_z),   ω = Log(R_goal Rᵀ),

    a: the last joint's axis in the world, Δφ: the change of the TCP's azimuth about the
    base. Of two symmetric goals (a box or a handle turned by 180°) the expert takes the one
    with more headroom, so the wrist does not run into its limit on the way.
    """
    kin = env.kin
    arm = kin.arms[side]
    q = env.binding.q(env.data)
    J = pin.computeFrameJacobian(kin.model, kin.data, q, arm.tcp_frame,
                                 pin.LOCAL_WORLD_ALIGNED)
    axis = J[3:, arm.arm_v[-1]]
    T = kin.tcp_poses(q)[side]
    q_last = q[arm.arm_q[-1]] + pin.log3(R_goal @ T.rotation.T) @ axis
    if p_goal is not None:
        base = env.rig.base_pose(side).translation

        def azimuth(p: np.ndarray) -> float:
            return float(np.arctan2(p[1] - base[1], p[0] - base[0]))
        swing = np.angle(np.exp(1j * (azimuth(p_goal) - azimuth(T.translation))))
        q_last -= swing * (axis @ E_Z)
    lo = kin.model.lowerPositionLimit[arm.arm_q[-1]]
    hi = kin.model.upperPositionLimit[arm.arm_q[-1]]
    return float(min(q_last - lo, hi - q_last))


def backed_off(T: pin.SE3, distance: float) -> pin.SE3:
    """``T`` moved ``distance`` [m] back along its approach axis."""
    return pin.SE3(T.rotation, T.translation - distance * T.rotation[:, 2])


def lifted(T: pin.SE3, dz: float) -> pin.SE3:
    return pin.SE3(T.rotation, T.translation + np.array([0.0, 0.0, dz]))


def nearer_end(H: pin.SE3, hammer: HammerSpec, toward: np.ndarray) -> str:
    """The hammer end ('head' or 'free') whose grasp point is nearer the point ``toward``."""
    d = {end: np.linalg.norm(H.act(hammer.grasp_point(end))[:2] - toward[:2])
         for end in ("head", "free")}
    return min(d, key=d.__getitem__)


def ends_nearest_first(env: BimanualTask, hammer: HammerSpec, side: str = "right",
                       name: str = "hammer") -> tuple[str, str]:
    """The hammer's ends, the one nearer to ``side``'s base first: the order in which the
    experts try to pick it (:meth:`TaskDef.plans` alternatives)."""
    H = body_pose(env.model, env.data, name)
    end = nearer_end(H, hammer, env.rig.base_pose(side).translation)
    return end, other_end(end)


def plans_by_end(env: BimanualTask, hammer: HammerSpec,
                 plan_for: Callable[[BimanualTask, str], list[Waypoint]],
                 name: str = "hammer") -> list[list[Waypoint]]:
    """One plan per hammer end, gripping the end nearer to the right arm first (a task's
    :meth:`~kinbi.tasks.base.TaskDef.plans`); ``plan_for(env, end)`` makes each."""
    return [plan_for(env, end) for end in ends_nearest_first(env, hammer, name=name)]


def other_end(end: str) -> str:
    return "free" if end == "head" else "head"


def end_direction(hammer_R: np.ndarray, end: str) -> np.ndarray:
    """Direction from the handle centre toward ``end``, in the world."""
    return hammer_R[:, 0] * (1.0 if end == "head" else -1.0)


def pick_waypoints(env: BimanualTask, side: str, point: np.ndarray,
                   other: Callable[[BimanualTask], ArmWaypoint], lift: float = 0.15,
                   name: str = "hammer") -> tuple[list[Waypoint], pin.SE3]:
    """Waypoints for arm ``side`` to pick the hammer at ``point`` (on the handle axis, hammer
    frame) with a top grasp, and the hammer's expected pose in that arm's TCP frame once
    held.

    ``other(env)`` gives the other arm's target at every step (e.g. stay where it is).
    Above, down, close, lift.
    """
    H = body_pose(env.model, env.data, name)
    grasp = top_grasp(H.act(point), H.rotation[:, 0],
                      env.tcp_poses()[side].rotation)

    def wp(T: pin.SE3, g: float, **kw) -> Waypoint:
        def update(e: BimanualTask) -> Waypoint:
            arms = {side: ArmWaypoint(T, g), other_side(side): other(e)}
            return Waypoint(*left_right(arms), judged=(side,), update=update, **kw)
        return update(env)

    return [
        wp(lifted(grasp, PRE_GRASP), -1.0, name="above hammer", pos_tol=0.01,
           rot_tol=np.deg2rad(5)),
        wp(grasp, -1.0, name="at hammer", pos_tol=0.005),
        wp(grasp, 1.0, name="grip hammer", pos_tol=0.01, min_steps=10),
        wp(lifted(grasp, lift), 1.0, name="lift hammer", pos_tol=0.02, rot_tol=np.deg2rad(6),
           speed=CARRY_SPEED),
    ], grasp.inverse() * H


def other_side(side: str) -> str:
    return "left" if side == "right" else "right"


def handover_pose(H: pin.SE3, held_end: str, toward: np.ndarray, centre: np.ndarray,
                  cone: float = np.deg2rad(55.0)) -> pin.SE3:
    """Hammer pose for the handover: centre at ``centre``, handle horizontal, the direction
    from the held end to the free part within ``cone`` of ``toward`` (horizontal), turned as
    little as possible about the vertical from ``H``."""
    u = -horizontal(end_direction(H.rotation, held_end))  # held end → the other end
    t = horizontal(toward)
    angle = np.arctan2(np.cross(t, u)[2], t @ u)  # signed angle from t to u
    turn = np.clip(angle, -cone, cone) - angle
    R = pin.utils.rotate("z", turn) @ H.rotation
    x = horizontal(R[:, 0])  # level the handle
    z = E_Z if R[:, 2] @ E_Z >= 0 else -E_Z
    return pin.SE3(np.column_stack([x, np.cross(z, x), z]), np.asarray(centre, float))


def hand_points(model: mujoco.MjModel, hammer: HammerSpec, held_end: str, gap: float,
                inset: float = 0.025, head_inset: float = 0.025,
                name: str = "hammer") -> tuple[np.ndarray, np.ndarray]:
    """Where the giving and the receiving hand grip the handle (hammer frame).

    The two grasps straddle the hammer's centre of mass ``gap`` [m] apart, the giver's on
    the ``held_end`` side, so that neither hand carries the hammer by a long lever (a
    gripper holds a hammer by friction only); both stay ``inset`` [m] inside the free end
    and ``head_inset`` inside the head end (open fingers must clear the wide head).
    """
    x_com = float(model.body_ipos[model.body(name).id][0])
    lo, hi = -hammer.length / 2 + inset, hammer.length / 2 - head_inset
    s = 1.0 if held_end == "head" else -1.0
    giver = float(np.clip(x_com + s * gap / 2, lo, hi))
    taker = float(np.clip(giver - s * gap, lo, hi))
    giver = float(np.clip(taker + s * gap, lo, hi))
    return np.array([giver, 0.0, 0.0]), np.array([taker, 0.0, 0.0])


def handover_waypoints(env: BimanualTask, giver: str, held_end: str, point: np.ndarray,
                       centre: np.ndarray, grip: pin.SE3, name: str = "hammer",
                       rise: float = 0.10, tilt: float = HAND_TILT,
                       start: pin.SE3 | None = None) -> list[Waypoint]:
    """Carry, reach, grip, release, rise: ``giver``, holding the hammer at ``held_end``
    (``grip``: its expected pose in the giver's TCP frame), hands it to the other arm,
    which grips it at ``point`` (hammer frame, see :func:`hand_points`) with a top grasp
    leaning ``tilt`` [rad] away from the giver, and ends holding it at ``centre``.
    ``start``: the giver's planned TCP pose when the carry begins (default: where it is).

    When the carry starts, the giver's target is recomputed from the hammer as observed in
    its hand; the receiver's grasp follows the hammer as observed until it grips.
    """
    taker = other_side(giver)
    toward = env.rig.base_pose(taker).translation - centre
    H0 = (env.tcp_poses()[giver] if start is None else start) * grip
    planned = handover_pose(H0, held_end, toward, centre)
    state = {"giver": planned * grip.inverse(), "goal": planned, "observed": False}

    def taker_grasp(e: BimanualTask, H: pin.SE3) -> pin.SE3:
        return top_grasp(H.act(point), H.rotation[:, 0], e.tcp_poses()[taker].rotation,
                         tilt=tilt, lean=end_direction(H.rotation, other_end(held_end)))

    state["taker"] = taker_grasp(env, planned)

    def carry(e: BimanualTask) -> Waypoint:
        if not state["observed"]:  # first step of the carry: the hammer as it is held
            H = body_pose(e.model, e.data, name)
            goal = handover_pose(H, held_end, toward, centre)
            state.update(giver=goal * (e.tcp_poses()[giver].inverse() * H).inverse(),
                         goal=goal, observed=True, taker=taker_grasp(e, goal))
        return planned_carry()

    def planned_carry() -> Waypoint:
        return Waypoint(*left_right({giver: ArmWaypoint(state["giver"], 1.0),
                                     taker: ArmWaypoint(backed_off(state["taker"], PRE_GRASP),
                                                        -1.0)}),
                        name="carry", pos_tol=0.02, rot_tol=np.deg2rad(4), update=carry,
                        speed=CARRY_SPEED, max_steps=100)

    def follow(label: str, g_taker: float, g_giver: float, giver_rise: float = 0.0,
               aim: bool = False, **kw) -> Waypoint:
        def waypoint() -> Waypoint:
            arms = {giver: ArmWaypoint(lifted(state["giver"], giver_rise), g_giver),
                    taker: ArmWaypoint(state["taker"], g_taker)}
            return Waypoint(*left_right(arms), name=label, update=update, **kw)

        def update(e: BimanualTask) -> Waypoint:
            if aim:  # the receiving grasp follows the hammer as held
                state["taker"] = taker_grasp(e, body_pose(e.model, e.data, name))
            return waypoint()
        return waypoint()

    return [
        planned_carry(),
        follow("reach", -1.0, 1.0, aim=True, pos_tol=0.003, judged=(taker,)),
        follow("grip", 1.0, 1.0, pos_tol=0.03, min_steps=10, judged=(taker,)),
        follow("release", 1.0, -1.0, pos_tol=0.03, min_steps=10, judged=(taker,)),
        follow("rise", 1.0, -1.0, giver_rise=rise, pos_tol=0.01, judged=(giver,)),
    ]


def hammer_points(H: pin.SE3, hammer: HammerSpec) -> np.ndarray:
    """(3, 3) world points that must lie in a container: both handle ends and the head."""
    L = hammer.length / 2
    return np.stack([H.act(np.array([x, 0.0, 0.0])) for x in (-L, L, L + HEAD_LENGTH)])


def resting_in_box(T_box: pin.SE3, hammer: HammerSpec, R_hammer: np.ndarray, head: float,
                   drop: float = 0.004) -> pin.SE3:
    """Hammer pose lying in a box (frame at the floor's centre) along the box's x, head
    toward ``head`` · x (±1), the side that is up now kept up, ``drop`` [m] above the floor,
    the whole hammer (handle and head) centred."""
    x = head * T_box.rotation[:, 0]
    z = E_Z if R_hammer[:, 2] @ E_Z >= 0 else -E_Z
    R = np.column_stack([x, np.cross(z, x), z])
    centre = T_box.translation + np.array([0.0, 0.0, hammer.thickness / 2 + drop])
    return pin.SE3(R, centre - HEAD_LENGTH / 2 * x)


def lay_in_box_waypoints(env: BimanualTask, side: str, hammer: HammerSpec, T_box: pin.SE3,
                         after: Waypoint, above: float = 0.12, name: str = "hammer",
                         other_target: ArmWaypoint | None = None) -> list[Waypoint]:
    """Over the box, down, open, up: arm ``side`` lays the hammer it holds in the box at
    ``T_box``; the other arm goes to ``other_target`` (default: stays at its target in
    ``after``).

    The targets are computed when the move starts, from the hammer as held then (its pose
    in the TCP frame); of the two directions along the box the one leaving the wrist more
    headroom is taken. At plan time that grip is unknown, so these waypoints are not part of
    the pre-episode reachability check.
    """
    other = other_side(side)
    state: dict[str, pin.SE3] = {}
    parked = after.arm(other) if other_target is None else other_target

    def target(e: BimanualTask, dz: float) -> pin.SE3:
        if "grip" not in state:
            H = body_pose(e.model, e.data, name)
            grip = e.tcp_poses()[side].inverse() * H
            goals = [resting_in_box(T_box, hammer, H.rotation, head) for head in (1.0, -1.0)]
            state["grip"] = grip
            state["goal"] = max(goals, key=lambda g: wrist_headroom(
                e, side, (g * grip.inverse()).rotation))
        return lifted(state["goal"] * state["grip"].inverse(), dz)

    def resting_error(e: BimanualTask) -> tuple[float, float]:
        """How far the hammer is from lying in the box: its height above its resting pose,
        and any horizontal offset beyond ``SETTLE_SLACK`` (a loaded arm sags a little and
        the hammer may slide on touching down, so the TCP need not reach its target)."""
        H = body_pose(e.model, e.data, name)
        d = H.translation - state["goal"].translation
        slack = max(0.0, float(np.linalg.norm(d[:2])) - SETTLE_SLACK)
        return (float(np.hypot(d[2], slack)),
                float(np.linalg.norm(pin.log3(state["goal"].rotation.T @ H.rotation))))

    def step(label: str, dz: float, g: float, **kw) -> Waypoint:
        def waypoint(T: pin.SE3) -> Waypoint:
            return Waypoint(*left_right({side: ArmWaypoint(T, g), other: parked}), name=label,
                            update=update, judged=(side,), check=False, **kw)

        def update(e: BimanualTask) -> Waypoint:
            return waypoint(target(e, dz))
        return waypoint(after.arm(side).T_world_tcp)

    return [
        step("over box", above, 1.0, pos_tol=0.015, rot_tol=np.deg2rad(4), speed=CARRY_SPEED),
        step("into box", 0.0, 1.0, pos_tol=0.015, rot_tol=np.deg2rad(6), speed=CARRY_SPEED,
             error=resting_error),
        step("let go", 0.0, -1.0, pos_tol=0.02, min_steps=8),
        step("rise", above, -1.0, pos_tol=0.01),
    ]


def pick_hand_over_and_lay(env: BimanualTask, hammer: HammerSpec, end: str, T_box: pin.SE3,
                           left_wait: ArmWaypoint, gap: float = 0.09,
                           tilt: float = np.deg2rad(20.0),
                           height: float = 0.30) -> list[Waypoint]:
    """The right arm picks the hammer on its ``end`` side and hands it over at ``height``
    [m] above the rig centre; the left arm (waiting at ``left_wait``) grips ``gap`` [m]
    further along with a ``tilt`` lean (20° clears the giving hand 9 cm away, yet lets the
    left wrist lay the hammer down in front of it) and lays it in the box at ``T_box``
    while the right arm parks at its current (home) pose."""
    giver, taker = hand_points(env.model, hammer, end, gap)
    pick, grip = pick_waypoints(env, "right", giver, lambda e: left_wait)
    centre = env.rig.T_world_rig.act(np.array([0.0, 0.0, height]))
    handover = handover_waypoints(env, "right", end, taker, centre, grip, tilt=tilt,
                                  start=pick[-1].right.T_world_tcp)
    home = ArmWaypoint(env.tcp_poses()["right"], -1.0)  # out of the left arm's way
    return pick + handover + lay_in_box_waypoints(env, "left", hammer, T_box, handover[-1],
                                                  other_target=home)
