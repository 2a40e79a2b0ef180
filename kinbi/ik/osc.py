"""Operational-space control of both arms from the Pinocchio model (thesis eq. 2.1 / 4.x).

Per arm, with the TCP Jacobian J (6 × n, world-aligned: linear velocity of the TCP origin,
then angular velocity) and the arm block M of the joint-space mass matrix:

    Δx   = (p_des − p,  Log(R_des Rᵀ))                         pose error (6,)
    Λ    = (J M⁻¹ Jᵀ)⁺                                          task-space inertia (6 × 6)
    τ    = Jᵀ Λ (Kp Δx − Kd ẋ) + Nᵀ M (kp_n (q₀ − q) − kd_n q̇) + b(q, q̇)
    N    = I − J̄ J,  J̄ = M⁻¹ Jᵀ Λ                               dynamically consistent
                                                                 null-space projector
with ẋ = J q̇, Kp = 150, Kd = 2√Kp (critically damped), the desired velocity zero, and
b = C(q, q̇) q̇ + g(q) the Coriolis and gravity torques (Pinocchio's RNEA).

Both arms are computed together: one Pinocchio model holds both, so each Pinocchio call
serves both arms, and the per-arm blocks are stacked block-diagonally (J: 12 × n_a).

Speed. A Python call costs 1-3 µs here, so the 500 Hz path makes as few as possible. Every
``dynamics_period`` substeps (default 25, i.e. once per control step, and always at the first
substep after new targets) the controller evaluates the law above exactly at the current
state (q₀, q̇₀) together with its first-order expansion:

    Δx(q)    ≈ Δx₀ − J (q − q₀)
    b(q, q̇)  ≈ b₀ + ∂b/∂q (q − q₀) + ∂b/∂q̇ (q̇ − q̇₀)              (RNEA derivatives)

with J, M, Λ and N held at q₀. The law is then affine in the state,

    τ = G · (q̇, q, 1),

and one matrix–vector product per substep gives both arms' torques. At the expansion point
the torque is exact, so the steady state (and anything at rest) is exactly the textbook OSC;
with ``dynamics_period=1`` the whole trajectory is. ``tests/ik/test_osc.py`` measures that
the default tracks like ``dynamics_period=1`` (final errors equal, transients within a
fraction of a millimetre) and ``kinbi bench control`` reports the rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError
from kinbi.ik.backend import TrackerBackend
from kinbi.robots.rig import SIDES, RigKinematics

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class OSCConfig:
    """Gains of the operational-space controller.

    Attributes:
        kp: task stiffness for position [N/m] and orientation [N m/rad].
        kd: task damping; ``None`` means critical damping 2√kp.
        null_kp: null-space posture stiffness [1/s²] (scaled by M).
        null_kd: null-space posture damping; ``None`` means 2√null_kp.
        dynamics_period: substeps between exact re-evaluations (1: textbook OSC).
        rcond: eigenvalues of J M⁻¹ Jᵀ below rcond · the largest are cut (singularities).
        coriolis: compensate C(q, q̇) q̇ in addition to gravity.
    """

    kp: float = 150.0
    kd: float | None = None
    null_kp: float = 10.0
    null_kd: float | None = None
    dynamics_period: int = 25
    rcond: float = 1e-4
    coriolis: bool = True

    def __post_init__(self) -> None:
        if self.kp <= 0 or self.null_kp < 0 or self.dynamics_period < 1 or self.rcond <= 0:
            raise ConfigError(f"invalid OSC gains: {self}")

    @property
    def kd_value(self) -> float:
        return 2.0 * np.sqrt(self.kp) if self.kd is None else self.kd

    @property
    def null_kd_value(self) -> float:
        return 2.0 * np.sqrt(self.null_kp) if self.null_kd is None else self.null_kd


class OperationalSpaceController(TrackerBackend):
    """Bimanual OSC; :meth:`torques` maps (q, q̇) to arm joint torques for the set targets.

    Arm torques are ordered left arm joints then right arm joints (``arm_dofs``).

    Attributes:
        J: stacked TCP Jacobians at the last expansion point, (12, n_arm).
        Lambda: task-space inertia, (12, 12) block diagonal.
        null_M: Nᵀ M, (n_arm, n_arm).
        err: pose error Δx₀ at the last expansion point, (12,) = left (p, r), right (p, r).
    """

    name = "osc"

    def __init__(self, kin: RigKinematics, config: OSCConfig = OSCConfig()):
        model = kin.model
        if model.nq != model.nv:
            raise ConfigError("the OSC needs 1-DoF joints (nq == nv)")
        self.config = config
        self.model = model
        self.data = model.createData()
        self.frames = [kin.arms[s].tcp_frame for s in SIDES]
        self.arm_dofs = dofs = np.concatenate([kin.arms[s].arm_v for s in SIDES])
        n_left = len(kin.arms["left"].arm_v)
        self._n = n = len(dofs)
        # column blocks of each arm inside the stacked (12, n) Jacobian
        self._cols = [slice(0, n_left), slice(n_left, n)]
        self._src = [slice(int(kin.arms[s].arm_v[0]), int(kin.arms[s].arm_v[-1]) + 1)
                     for s in SIDES]
        for side, src in zip(SIDES, self._src, strict=True):
            if not np.array_equal(np.arange(src.start, src.stop), kin.arms[side].arm_v):
                raise ConfigError(f"{side} arm joints are not contiguous in the Pinocchio model")
        self.J = np.zeros((12, n))
        self.err = np.zeros(12)
        self.Lambda = np.zeros((12, 12))
        self.null_M = np.zeros((n, n))
        self.p_des = np.zeros((2, 3))
        self.R_des = np.tile(np.eye(3), (2, 1, 1))
        self.posture = np.concatenate([np.asarray(kin.arms[s].spec.home) for s in SIDES])
        nv = model.nv
        # x = (q̇ (nv), q (nq), 1) and τ = G x
        self._x = np.zeros(2 * nv + 1)
        self._x[-1] = 1.0
        self._gain = np.zeros((n, 2 * nv + 1))
        self._zero_a = np.zeros(nv)
        self._ix_arm = np.ix_(dofs, dofs)
        self._lower = np.tril_indices(n, -1)
        self._count = 0
        self._kp, self._kd = config.kp, config.kd_value
        self._nkp, self._nkd = config.null_kp, config.null_kd_value

    def reset(self, q: np.ndarray | None = None) -> None:
        """Re-evaluate the law exactly at the next call."""
        self._count = 0

    def set_targets(self, p_des: np.ndarray, R_des: np.ndarray, q: np.ndarray | None = None,
                    v: np.ndarray | None = None) -> None:
        """TCP targets in the world: positions (2, 3) [m], rotations (2, 3, 3); left, right."""
        self.p_des[:] = p_des
        self.R_des[:] = R_des
        self._count = 0

    def set_posture(self, q_arms: np.ndarray) -> None:
        """Null-space posture q₀ of both arms, shape (n_left + n_right,) [rad]."""
        self.posture[:] = q_arms
        self._count = 0

    def _expand(self, q: np.ndarray, v: np.ndarray) -> None:
        """Exact law and its first-order expansion at (q, v): fills the gain matrix G."""
        model, data, dofs, J, err = self.model, self.data, self.arm_dofs, self.J, self.err
        nv = model.nv
        if self.config.coriolis:
            db_dq, db_dv, M_full = pin.computeRNEADerivatives(model, data, q, v, self._zero_a)
            db_dq, db_dv = db_dq[dofs], db_dv[dofs]  # arm rows (n, nv), copied
            M = M_full[self._ix_arm]
            bias = pin.rnea(model, data, q, v, self._zero_a)[dofs]
        else:
            M = pin.crba(model, data, q)[self._ix_arm]
            db_dq = pin.computeGeneralizedGravityDerivatives(model, data, q)[dofs]
            db_dv = np.zeros((self._n, nv))
            bias = pin.computeGeneralizedGravity(model, data, q)[dofs]
        M[self._lower] = M.T[self._lower]  # crba fills only the upper triangle
        pin.computeJointJacobians(model, data, q)
        for i in (0, 1):
            fid = self.frames[i]
            oMf = pin.updateFramePlacement(model, data, fid)
            err[6 * i:6 * i + 3] = self.p_des[i] - oMf.translation
            err[6 * i + 3:6 * i + 6] = pin.log3(self.R_des[i] @ oMf.rotation.T)
            J[6 * i:6 * i + 6, self._cols[i]] = pin.getFrameJacobian(
                model, data, fid, LWA)[:, self._src[i]]
        M_inv = np.linalg.inv(M)
        w, V = np.linalg.eigh(J @ M_inv @ J.T)
        Lambda = (V * np.where(w > self.config.rcond * w[-1], 1.0 / w, 0.0)) @ V.T
        JtL = J.T @ Lambda
        null_M = (np.eye(self._n) - (M_inv @ JtL) @ J).T @ M
        A = self._kp * JtL
        C = self._nkp * null_M
        q_arm, v_arm = q[dofs], v[dofs]
        gain = self._gain
        gain[:, :nv] = db_dv
        gain[:, nv:2 * nv] = db_dq
        gain[:, dofs] -= self._kd * JtL @ J + self._nkd * null_M
        gain[:, nv + dofs] -= A @ J + C
        # exact torque at the expansion point minus the linear terms evaluated there
        tau0 = A @ err - (self._kd * JtL @ J + self._nkd * null_M) @ v_arm \
            + C @ (self.posture - q_arm) + bias
        gain[:, -1] = tau0 - gain[:, :2 * nv] @ np.concatenate((v, q))
        self.Lambda, self.null_M = Lambda, null_M

    def torques(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Arm joint torques (n_left + n_right,) [N m] for the two-arm state q (nq,), v (nv,)."""
        if self._count % self.config.dynamics_period == 0:
            self._expand(q, v)
        self._count += 1
        x = self._x
        nv = self.model.nv
        x[:nv] = v
        x[nv:2 * nv] = q
        return self._gain @ x

