"""Waypoint experts (thesis section 6.1, algorithm 6.1, eq. 6.1).

A plan is a list of :class:`Waypoint`, each giving both arms a TCP pose and a gripper state
(-1 open, +1 closed). The expert turns the current waypoint into a delta action with a
P-controller clipped to the action range,

    a = ( clip((p_wp − p) / 0.05),  clip(Log(R_wp Rᵀ) / 0.5),  g_wp ),

the gripper applied at once; a waypoint counts as reached when both TCPs are within its
tolerances (and it has been held for ``min_steps``). A waypoint with an ``update`` is
recomputed from the current state at every step (precise insertions). Before an episode
runs, :class:`PlanChecker` solves every waypoint with mink (joint limits, arm–arm collision
avoidance) so that an infeasible plan is reported instead of executed.

The closed-loop toolkit builds waypoints whose targets follow the scene: a :class:`Follow`
target is recomputed at every step (with the value the reachability check solves),
:class:`Retreat` and :class:`Parking` move an arm away from where it actually is, and
:func:`stage` joins two targets, fixed or following, into one waypoint.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Generator, Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import pinocchio as pin

from kinbi.errors import KinbiError
from kinbi.ik.actions import POSE_ENTRIES
from kinbi.ik.targets import ArmTarget, PoseTargets, targets_to_delta
from kinbi.robots.rig import SIDES
from kinbi.sim.lie import pose_error
from kinbi.sim.scene import build_scene

if TYPE_CHECKING:
    from kinbi.tasks.base import BimanualTask


class InfeasiblePlanError(KinbiError):
    """A waypoint cannot be reached within joint limits without arm–arm collision."""


ArmWaypoint = ArmTarget
"""One arm's part of a waypoint: TCP pose in the world and gripper state (-1 or +1); the
same validated pair as a PoseTargets entry."""


@dataclass(frozen=True)
class Waypoint:
    """A joint waypoint of both arms.

    Attributes:
        left, right: the arms' targets.
        name: shown in failure reasons.
        pos_tol, rot_tol: reached when both TCPs are this close [m], [rad].
        min_steps: control steps to stay at least (e.g. while a gripper closes).
        max_steps: control steps after which the waypoint counts as failed.
        update: recomputes the waypoint from the environment at every step.
        error: if given, (position [m], rotation [rad]) error that decides "reached" instead
            of the TCP distances (e.g. an object's pose error while the arms carry it).
        speed: largest |action| of the pose entries, in (0, 1]; both arms are scaled by the
            same factor so that a jointly carried object moves rigidly.
        check: include in the pre-episode reachability check (False for targets that are
            meant to be pressed against, e.g. inside an object being squeezed).
        judged: the arms whose TCP distances decide "reached" (e.g. only the arm that
            reaches while the other holds a load and sags by a few mm).
    """

    left: ArmWaypoint
    right: ArmWaypoint
    name: str = ""
    pos_tol: float = 0.005
    rot_tol: float = np.deg2rad(3.0)
    min_steps: int = 0
    max_steps: int = 80
    speed: float = 1.0
    check: bool = True
    judged: tuple[str, ...] = SIDES
    update: Callable[[BimanualTask], Waypoint] | None = field(default=None, compare=False)
    error: Callable[[BimanualTask], tuple[float, float]] | None = field(default=None,
                                                                        compare=False)

    def arm(self, side: str) -> ArmWaypoint:
        return self.left if side == "left" else self.right


def left_right(arms: Mapping[str, ArmWaypoint]) -> tuple[ArmWaypoint, ArmWaypoint]:
    """``(arms["left"], arms["right"])``: a :class:`Waypoint`'s first two fields from per-arm
    targets, as in ``Waypoint(*left_right(targets), name=...)``."""
    return arms["left"], arms["right"]


def expert_action(waypoint: Waypoint, tcp: dict[str, pin.SE3]) -> np.ndarray:
    """Delta action (14,) of eq. 6.1 toward ``waypoint`` from the current TCP poses: the
    waypoint's :func:`~kinbi.ik.targets.targets_to_delta`, clipped to [-1, 1].

    Both arms' pose entries are scaled down together if any exceeds ``waypoint.speed``.
    """
    action = np.clip(targets_to_delta(PoseTargets(waypoint.left, waypoint.right), tcp),
                     -1.0, 1.0)
    largest = np.abs(action[POSE_ENTRIES]).max()
    if largest > waypoint.speed:
        action[POSE_ENTRIES] *= waypoint.speed / largest
    return action


def judged_error(waypoint: Waypoint, tcp: dict[str, pin.SE3]) -> tuple[float, float]:
    """The largest position [m] and rotation [rad] error of the waypoint's judged arms
    (zero if none is judged)."""
    pos = rot = 0.0
    for side in waypoint.judged:
        p, r = pose_error(waypoint.arm(side).T_world_tcp, tcp[side])
        pos, rot = max(pos, p), max(rot, r)
    return pos, rot


def reached(waypoint: Waypoint, env: BimanualTask) -> bool:
    """Both TCPs (or the waypoint's own ``error``) within the waypoint's tolerances."""
    if waypoint.error is not None:
        pos, rot = waypoint.error(env)
    else:
        pos, rot = judged_error(waypoint, env.tcp_poses())
    return pos <= waypoint.pos_tol and rot <= waypoint.rot_tol


LIMIT_MARGIN = 0.1
"""Distance [rad] the plan check keeps arm joints from their limits: a plan solved at a limit
is often not reached by a tracker that takes another path to it."""


class PlanChecker:
    """Solves waypoints with mink on the rig and table alone (no task objects).

    Each waypoint is solved from the previous one's solution (the home configuration for the
    first) with joint limits (narrowed by ``limit_margin``) and arm–arm/arm–table collision
    avoidance; a residual above 1 mm / 1° after the iterations marks the plan infeasible.
    """

    def __init__(self, env: BimanualTask, iterations: int = 60,
                 limit_margin: float = LIMIT_MARGIN):
        from kinbi.ik.diffik import DiffIKBackend, DiffIKConfig

        scene = build_scene(env.rig, env.task.table).compile()
        for side in SIDES:  # arm joints only: open fingers sit at their limit
            for name in env.kin.arms[side].spec.arm_joints:
                j = scene.joint(f"{side}/{name}").id
                if scene.jnt_limited[j]:
                    scene.jnt_range[j] += np.array([limit_margin, -limit_margin])
        self.backend = DiffIKBackend(env.kin, DiffIKConfig(
            iterations=iterations, velocity_scale=50.0, tolerance_rotation=np.deg2rad(1.0)),
            scene=scene)
        self.kin = env.kin

    def check(self, plan: list[Waypoint], q: np.ndarray) -> None:
        """Raise :class:`InfeasiblePlanError` naming the first unreachable waypoint."""
        v = np.zeros(self.kin.model.nv)
        self.backend.reset(q)
        for i, waypoint in enumerate(plan):
            if not waypoint.check:
                continue
            p = np.stack([waypoint.arm(s).T_world_tcp.translation for s in SIDES])
            R = np.stack([waypoint.arm(s).T_world_tcp.rotation for s in SIDES])
            residual = self.backend.set_targets(p, R, self.backend.q_des, v)
            if not residual.reached.all():
                arm = SIDES[int(np.argmin(residual.reached))]
                raise InfeasiblePlanError(
                    f"waypoint {i} ({waypoint.name or 'unnamed'}) is out of reach for the "
                    f"{arm} arm: residual {1e3 * residual.position.max():.1f} mm, "
                    f"{np.rad2deg(residual.rotation.max()):.1f} deg")


# ----------------------------------------------------------- closed-loop toolkit
class Follow:
    """An arm target recomputed at every step: ``fn(env)`` → ArmWaypoint, with the value
    ``planned`` that the pre-episode reachability check solves."""

    def __init__(self, fn: Callable[[BimanualTask], ArmWaypoint], planned: ArmWaypoint):
        self.fn, self.planned = fn, planned

    def __call__(self, env: BimanualTask) -> ArmWaypoint:
        return self.fn(env)


class Retreat:
    """Targets of an arm (gripper open) moving away from where it was when its first target
    is computed (``planned_start`` before that)."""

    def __init__(self, side: str, planned_start: pin.SE3):
        self.side, self.start, self.measured = side, planned_start, False

    def _to(self, offset: Callable[[pin.SE3], np.ndarray]) -> Follow:
        def pose() -> pin.SE3:
            return pin.SE3(self.start.rotation, self.start.translation + offset(self.start))

        def fn(env: BimanualTask) -> ArmWaypoint:
            if not self.measured:
                self.start, self.measured = env.tcp_poses()[self.side], True
            return ArmWaypoint(pose(), -1.0)
        return Follow(fn, ArmWaypoint(pose(), -1.0))

    def up(self, dz: float) -> Follow:
        """Straight up by ``dz`` [m]."""
        return self._to(lambda T: np.array([0.0, 0.0, dz]))

    def back(self, distance: float) -> Follow:
        """Back along the approach axis (out of the fingers' way)."""
        return self._to(lambda T: -distance * T.rotation[:, 2])


class Parking(Follow):
    """An arm's TCP at ``point`` (gripper open), keeping the orientation it has when the
    target is first computed (``R_planned`` before that)."""

    def __init__(self, side: str, point: np.ndarray, R_planned: np.ndarray):
        self.side, self.point, self.R = side, point, None

        def fn(env: BimanualTask) -> ArmWaypoint:
            if self.R is None:
                self.R = env.tcp_poses()[self.side].rotation
            return ArmWaypoint(pin.SE3(self.R, self.point), -1.0)
        super().__init__(fn, ArmWaypoint(pin.SE3(R_planned, point), -1.0))


def stage(name: str, left: ArmWaypoint | Follow, right: ArmWaypoint | Follow,
          done: Callable[[BimanualTask], bool] | None = None, *,
          pos_tol: float = Waypoint.pos_tol, rot_tol: float = Waypoint.rot_tol,
          min_steps: int = Waypoint.min_steps, max_steps: int = Waypoint.max_steps,
          speed: float = Waypoint.speed, check: bool = Waypoint.check,
          judged: tuple[str, ...] = Waypoint.judged) -> Waypoint:
    """A waypoint of two targets (fixed or :class:`Follow`), reached when the judged arms are
    within the tolerances and ``done(env)`` (if given) holds; the other arguments are the
    :class:`Waypoint`'s."""
    current: dict[str, Waypoint] = {}

    def build(left_wp: ArmWaypoint, right_wp: ArmWaypoint) -> Waypoint:
        current["wp"] = Waypoint(left=left_wp, right=right_wp, name=name, pos_tol=pos_tol,
                                 rot_tol=rot_tol, min_steps=min_steps, max_steps=max_steps,
                                 speed=speed, check=check, judged=judged, update=update,
                                 error=error)
        return current["wp"]

    def error(env: BimanualTask) -> tuple[float, float]:
        pos, rot = judged_error(current["wp"], env.tcp_poses())
        if done is not None and not done(env):
            pos = np.inf
        return pos, rot

    def update(env: BimanualTask) -> Waypoint:
        return build(*(a(env) if isinstance(a, Follow) else a for a in (left, right)))

    return build(*(a.planned if isinstance(a, Follow) else a for a in (left, right)))


class ExpertEpisode(NamedTuple):
    """One expert rollout.

    Attributes:
        success: the task's success criterion held.
        length: control steps taken.
        seconds: wall time [s].
        reason: why it failed ('' on success).
        actions: (length, A) the delta actions the env consumed, if recorded.
        states: (length + 1, n) env states before each action and at the end, if recorded.
        observations: key → (length, ...) observations before each action, if recorded.
        action_poses: (length, 2, 8) the PoseTargets each action mapped to, if recorded.
        rewards: (length,) rewards, if recorded.
    """

    success: bool
    length: int
    seconds: float
    reason: str
    actions: np.ndarray | None
    states: np.ndarray | None
    observations: dict[str, np.ndarray] | None = None
    action_poses: np.ndarray | None = None
    rewards: np.ndarray | None = None


@dataclass(frozen=True)
class ExpertStep:
    """One control step of an expert episode, as :meth:`WaypointExpert.steps` yields it.

    Attributes:
        index: index of the waypoint in ``plan`` the action steered to.
        waypoint: that waypoint as used at this step (recomputed if it has an ``update``).
        plan: the plan that runs (the first that passed the reachability check).
        action: the delta action the env consumed, (14,) or (12,) without grippers.
        terminated: the task succeeded at this step.
        truncated: the episode reached its horizon.
    """

    index: int
    waypoint: Waypoint
    plan: list[Waypoint]
    action: np.ndarray
    terminated: bool
    truncated: bool


class WaypointExpert:
    """Runs a task's waypoint plan (algorithm 6.1) on a :class:`BimanualTask`."""

    def __init__(self, env: BimanualTask, check_plan: bool = True):
        if env.config.action_mode != "delta":
            raise KinbiError("the waypoint expert drives delta actions; use action_mode='delta'")
        self.env = env
        self.checker = PlanChecker(env) if check_plan else None

    def rollout(self, seed: int, record: bool = False) -> ExpertEpisode:
        """Run episode ``seed`` to its end (success, horizon or a failed waypoint)."""
        steps = self.steps(seed, record)
        while True:
            try:
                next(steps)
            except StopIteration as stop:
                return stop.value

    def steps(self, seed: int, record: bool = False) -> Generator[ExpertStep, None,
                                                                    ExpertEpisode]:
        """Episode ``seed`` one control step at a time: yields an :class:`ExpertStep` after
        every ``env.step`` and returns the :class:`ExpertEpisode` (e.g. for a viewer that
        draws each step; :meth:`rollout` runs it through)."""
        env = self.env
        start = time.perf_counter()
        env.reset(seed=seed)
        actions: list[np.ndarray] = []
        states: list[np.ndarray] = [env.get_state()] if record else []
        observations: list[dict[str, np.ndarray]] = []
        poses: list[np.ndarray] = []
        rewards: list[float] = []
        candidates = env.task.plans(env)

        def done(success: bool, reason: str) -> ExpertEpisode:
            if not record:
                return ExpertEpisode(success, env.steps, time.perf_counter() - start, reason,
                                     None, None)
            obs = {k: np.stack([o[k] for o in observations]) for k in observations[0]} \
                if observations else {}
            return ExpertEpisode(success, env.steps, time.perf_counter() - start, reason,
                                 np.array(actions), np.array(states), obs, np.array(poses),
                                 np.array(rewards))

        plan = candidates[0]
        if self.checker is not None:
            first_error: InfeasiblePlanError | None = None
            for candidate in candidates:
                try:
                    self.checker.check(candidate, env.binding.q(env.data))
                except InfeasiblePlanError as exc:
                    first_error = first_error or exc
                    continue
                plan, first_error = candidate, None
                break
            if first_error is not None:
                return done(False, f"infeasible plan: {first_error}")
        last = len(plan) - 1
        for index, waypoint in enumerate(plan):
            held = 0
            while True:
                if waypoint.update is not None:
                    waypoint = waypoint.update(env)
                if index == last:  # hold the last waypoint until success or the horizon
                    waypoint = replace(waypoint, max_steps=env.horizon, min_steps=env.horizon)
                action = env.delta_action(expert_action(waypoint, env.tcp_poses()))
                if record:
                    observations.append(env.observe())
                _, reward, terminated, truncated, _ = env.step(action)
                held += 1
                if record:
                    actions.append(action)
                    states.append(env.get_state())
                    assert env.last_targets is not None  # every step sets it
                    poses.append(env.last_targets.to_array())
                    rewards.append(reward)
                yield ExpertStep(index, waypoint, plan, action, terminated, truncated)
                if terminated:
                    return done(True, "")
                if truncated:
                    return done(False, f"horizon reached at waypoint {index} ({waypoint.name})")
                if held >= waypoint.min_steps and reached(waypoint, env):
                    break
                if held >= waypoint.max_steps:
                    return done(False, f"waypoint {index} ({waypoint.name}) not reached "
                                       f"in {waypoint.max_steps} steps")
        return done(False, "plan finished without success")  # pragma: no cover
