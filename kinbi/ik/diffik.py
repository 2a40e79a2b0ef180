"""Differential-IK backend: one mink QP for both arms, tracked by a joint-space PD.

Once per control step the backend runs up to ``iterations`` QP solves (mink, through
qpsolvers with ``osqp`` or ``daqp``) on its own MuJoCo model of the rig and the table:

    min_Δq  Σ_arms ‖J_tcp Δq − e_tcp‖² + w_p ‖Δq − (q₀ − q)‖² + λ ‖Δq‖²
    s.t.    joint limits, |Δq| ≤ q̇_max · dt, arm–arm and arm–table distances ≥ d_min

with ``dt = control_dt / iterations``, so the reference q_des moves at most q̇_max per second.
At every substep the reference is tracked by an inverse-dynamics joint PD,

    τ = M (kp (q_des − q) + kd (q̇_des − q̇)) + b(q, q̇),

with M the arm block of the mass matrix (refreshed once per control step) and b the Coriolis
and gravity torques. After the iterations the IK solution's TCP residual is returned in an
:class:`~kinbi.ik.backend.IKResidual`; a residual above tolerance marks the target as not
reached, so an unreachable target is reported rather than silently ignored.
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.ik.backend import IKResidual, TrackerBackend
from kinbi.robots.binding import RigBinding
from kinbi.robots.rig import SIDES, RigKinematics
from kinbi.robots.spec import TCP_FRAME
from kinbi.sim.lie import angle_between
from kinbi.sim.scene import build_scene
from kinbi.sim.timing import CONTROL_DT

SOLVERS = ("daqp", "osqp")


@dataclass(frozen=True)
class DiffIKConfig:
    """Settings of the differential-IK backend.

    Attributes:
        solver: QP solver, ``daqp`` or ``osqp`` (``daqp`` is the default by measurement:
            see docs/benchmarks.md).
        iterations: QP solves per control step (stops early once within tolerance).
        position_cost, orientation_cost: frame-task weights [1/m], [1/rad].
        posture_cost: weight of the posture task toward the home pose.
        damping: Levenberg–Marquardt damping of the QP.
        collision_avoidance: add arm–arm and arm–table distance constraints.
        min_distance: smallest allowed distance between checked geoms [m].
        collision_gain: fraction of the gap to ``min_distance`` one iteration may close.
        detection_distance: distance below which a pair enters the QP [m].
        velocity_scale: fraction of the URDF joint velocity limits used.
        tolerance_position, tolerance_rotation: residual under which a target counts as
            reached [m], [rad].
        kp, kd: joint PD gains [1/s²], [1/s] (``kd=None``: 2√kp). Measured on
            quad_insert: with kp = 400 or 150 two arms holding one rigid bracket fight each
            other and tear the grasp (0-96 % expert success); kp = 60 keeps the static
            accuracy (gravity is compensated exactly) and gives the grasp room.
        from_measured: start each control step's IK from the measured configuration
            (closed-loop IK: a blocked arm cannot wind the reference up) rather than from
            the previous reference.
    """

    solver: str = "daqp"
    iterations: int = 4
    position_cost: float = 1.0
    orientation_cost: float = 0.3
    posture_cost: float = 1e-3
    damping: float = 1e-5
    collision_avoidance: bool = True
    min_distance: float = 0.03
    collision_gain: float = 0.5
    detection_distance: float = 0.15
    velocity_scale: float = 1.0
    tolerance_position: float = 1e-3
    tolerance_rotation: float = np.deg2rad(0.5)
    kp: float = 60.0
    kd: float | None = None
    from_measured: bool = False

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise UnknownNameError("QP solver", self.solver, SOLVERS)
        if self.iterations < 1 or self.kp <= 0 or self.min_distance < 0:
            raise ConfigError(f"invalid diff-IK settings: {self}")
        if self.detection_distance <= self.min_distance:
            raise ConfigError("detection_distance must exceed min_distance")

    @property
    def kd_value(self) -> float:
        return 2.0 * np.sqrt(self.kp) if self.kd is None else self.kd


def _arm_geoms(model: mujoco.MjModel, side: str, skip_bodies: int,
               skip: frozenset[int] = frozenset()) -> list[int]:
    """Collision geoms of one arm, skipping its first ``skip_bodies`` bodies (base links)
    and the bodies in ``skip``."""
    prefix = f"{side}/"
    bodies = [b for b in range(model.nbody) if model.body(b).name.startswith(prefix)]
    keep = set(bodies[skip_bodies:]) - skip
    return [g for g in range(model.ngeom)
            if model.geom_bodyid[g] in keep
            and (model.geom_contype[g] or model.geom_conaffinity[g])]


class DiffIKBackend(TrackerBackend):
    """mink differential IK for both arms plus a joint PD (see the module docstring)."""

    name = "ik"

    def __init__(self, kin: RigKinematics, config: DiffIKConfig = DiffIKConfig(),
                 scene: mujoco.MjModel | None = None):
        if scene is None:
            scene = build_scene(kin.rig).compile()
        self.config = config
        self.kin = kin
        self.ik_model = scene
        self.ik_binding = RigBinding(scene, kin)
        self.configuration = mink.Configuration(scene)
        self.frame_tasks = [
            mink.FrameTask(f"{s}/{TCP_FRAME}", "site", position_cost=config.position_cost,
                           orientation_cost=config.orientation_cost, lm_damping=1e-6)
            for s in SIDES]
        self.posture_task = mink.PostureTask(scene, cost=config.posture_cost)
        home = scene.qpos0.copy()
        home[self.ik_binding.qpos_idx] = kin.home_q()
        self.posture_task.set_target(home)
        self.tasks = [*self.frame_tasks, self.posture_task]
        velocities = {}
        pm = kin.model
        for side in SIDES:
            for name in kin.arms[side].spec.arm_joints:
                j = pm.joints[pm.getJointId(f"{side}/{name}")]
                limit = float(pm.velocityLimit[j.idx_v])
                velocities[f"{side}/{name}"] = config.velocity_scale * limit
        self._dt = CONTROL_DT / config.iterations
        self.limits: list = [mink.ConfigurationLimit(scene), mink.VelocityLimit(scene, velocities)]
        if config.collision_avoidance:
            left, right = _arm_geoms(scene, "left", 2), _arm_geoms(scene, "right", 2)
            pairs = [(left, right)]
            table = mujoco.mj_name2id(scene, mujoco.mjtObj.mjOBJ_GEOM, "table")
            if table >= 0:  # fingers may come close to the table: objects lie on it
                fingers = frozenset(
                    int(scene.jnt_bodyid[scene.joint(f"{s}/{name}").id])
                    for s in SIDES for name in kin.arms[s].spec.gripper_joints)
                pairs.append((_arm_geoms(scene, "left", 3, fingers)
                              + _arm_geoms(scene, "right", 3, fingers), [table]))
            # mink's damper bound reads G Δq <= gain (d - d_min) / dt while Δq is a
            # displacement; passing gain · dt makes each iteration close at most
            # ``collision_gain`` of the gap, as the velocity-damper formulation intends.
            self.limits.append(mink.CollisionAvoidanceLimit(
                scene, pairs, gain=config.collision_gain * self._dt,
                minimum_distance_from_collisions=config.min_distance,
                collision_detection_distance=config.detection_distance))
        # controller state
        self.pin_data = pm.createData()
        self.arm_dofs = np.concatenate([kin.arms[s].arm_v for s in SIDES])
        self.q_des = kin.home_q()
        self.v_des = np.zeros(pm.nv)
        self.M = np.eye(len(self.arm_dofs))
        self._kp, self._kd = config.kp, config.kd_value

    def reset(self, q: np.ndarray) -> None:
        self.q_des = np.array(q, dtype=float)
        self.v_des[:] = 0.0

    def get_state(self) -> np.ndarray:
        """The joint reference and its velocity, (2 nq,)."""
        return np.concatenate([self.q_des, self.v_des])

    def set_state(self, state: np.ndarray) -> None:
        n = len(self.q_des)
        self.q_des = np.array(state[:n])
        self.v_des = np.array(state[n:2 * n])

    def _set_ik_q(self, q: np.ndarray) -> None:
        full = self.configuration.q.copy()
        full[self.ik_binding.qpos_idx] = q
        self.configuration.update(full)

    def _residual(self, targets: list[mink.SE3]) -> IKResidual:
        pos, rot = np.zeros(2), np.zeros(2)
        for i, side in enumerate(SIDES):
            T = self.configuration.get_transform_frame_to_world(f"{side}/{TCP_FRAME}", "site")
            pos[i] = np.linalg.norm(targets[i].translation() - T.translation())
            rot[i] = angle_between(targets[i].rotation().as_matrix(), T.rotation().as_matrix())
        reached = (pos <= self.config.tolerance_position) & (rot <= self.config.tolerance_rotation)
        return IKResidual(pos, rot, reached)

    def set_targets(self, p_des: np.ndarray, R_des: np.ndarray, q: np.ndarray,
                    v: np.ndarray) -> IKResidual:
        targets = []
        for i, task in enumerate(self.frame_tasks):
            quat = pin.Quaternion(R_des[i]).coeffs()  # xyzw
            T = mink.SE3(np.concatenate([[quat[3], quat[0], quat[1], quat[2]], p_des[i]]))
            task.set_target(T)
            targets.append(T)
        q_start = np.array(q, dtype=float) if self.config.from_measured else self.q_des.copy()
        self._set_ik_q(q_start)
        residual = self._residual(targets)
        for _ in range(self.config.iterations):
            if residual.reached.all():
                break
            velocity = mink.solve_ik(self.configuration, self.tasks, self._dt, self.config.solver,
                                     damping=self.config.damping, limits=self.limits)
            self.configuration.integrate_inplace(velocity, self._dt)
            residual = self._residual(targets)
        self.q_des = self.configuration.q[self.ik_binding.qpos_idx].copy()
        self.v_des = (self.q_des - q_start) / CONTROL_DT
        dofs = self.arm_dofs
        M = pin.crba(self.kin.model, self.pin_data, q)
        M = np.triu(M)[np.ix_(dofs, dofs)]
        self.M = M + np.triu(M, 1).T
        return residual

    def torques(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        dofs = self.arm_dofs
        bias = pin.nonLinearEffects(self.kin.model, self.pin_data, q, v)
        acc = self._kp * (self.q_des[dofs] - q[dofs]) + self._kd * (self.v_des[dofs] - v[dofs])
        return self.M @ acc + bias[dofs]
