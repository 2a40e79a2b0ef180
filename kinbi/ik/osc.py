"""Operational-space control of both arms from the Pinocchio model (thesis eq. 2.1 / 4.x).

Per arm, with the TCP Jacobian J (6 × n, world-aligned: linear velocity of the TCP origin,
then angular velocity) and the arm block M of the joint-space mass matrix:

    Δx   = (p_des − p,  Log(R_des Rᵀ))                         pose error (6,)
    Λ    = (J M⁻¹ Jᵀ)⁻¹                                         task-space inertia (6 × 6)
    τ    = Jᵀ Λ (Kp Δx − Kd ẋ) + Nᵀ M (kp_n (q₀ − q) − kd_n q̇) + b(q, q̇)
    N    = I − J̄ J,  J̄ = M⁻¹ Jᵀ Λ                               dynamically consistent
                                                                 null-space projector
with ẋ = J q̇, Kp = 150, Kd = 2√Kp (critically damped), the desired velocity zero, and
b = C(q, q̇) q̇ + g(q) the Coriolis and gravity torques (``pinocchio.nonLinearEffects``).

Both arms are computed together: one Pinocchio model holds both, so each Pinocchio call
serves both arms, and the per-arm blocks are stacked block-diagonally (J: 12 × n_a).

Speed: a Python call costs 1-3 µs here, so the 500 Hz path makes as few as possible.
Every ``dynamics_period`` substeps (default 25: once per control step, and always at the
first substep after new targets) the controller recomputes, at the current q, the exact
pose error Δx₀, J, M, Λ and N. Between recomputations it uses the first-order pose error
Δx ≈ Δx₀ − J (q − q₀), which makes the control law affine in (q, q̇) plus the bias,

    τ = −(A J + C) q − B q̇ + (A (Δx₀ + J q₀) + C q_posture) + b(q, q̇),
    A = Jᵀ Λ Kp,   B = Kd Jᵀ Λ J + kd_n Nᵀ M,   C = kp_n Nᵀ M,

so one matrix–vector product per substep, with the bias b recomputed by Pinocchio at every
substep, gives both arms' torques. With ``dynamics_period=1`` this is exactly the
textbook OSC above; ``tests/ik/test_osc.py`` and ``kinbi bench control`` measure that the
default tracks the same (final errors equal, transients within a fraction of a mm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError
from kinbi.ik.tracker import TrackerBackend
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
        dynamics_period: substeps between recomputations of M, Λ and the null-space term.
        rcond: relative singular-value cut-off of the pseudo-inverse that gives Λ.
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
    """

    name = "osc"

    def __init__(self, kin: RigKinematics, config: OSCConfig = OSCConfig()):
        if kin.model.nq != kin.model.nv:
            raise ConfigError("the OSC needs 1-DoF joints (nq == nv)")
        self.config = config
        self.model = kin.model
        self.data = kin.model.createData()
        self.frames = [kin.arms[s].tcp_frame for s in SIDES]
        self.arm_dofs = np.concatenate([kin.arms[s].arm_v for s in SIDES])
        n_left = len(kin.arms["left"].arm_v)
        self._n = n = len(self.arm_dofs)
        # column blocks of each arm inside the stacked (12, n) Jacobian
        self._cols = [slice(0, n_left), slice(n_left, n)]
        self._src = [slice(int(kin.arms[s].arm_v[0]), int(kin.arms[s].arm_v[-1]) + 1) for s in SIDES]
        for side, src in zip(SIDES, self._src, strict=True):
            if not np.array_equal(np.arange(src.start, src.stop), kin.arms[side].arm_v):
                raise ConfigError(f"{side} arm joints are not contiguous in the Pinocchio model")
        self.J = np.zeros((12, n))
        self.err = np.zeros(12)
        self.p_des = np.zeros((2, 3))
        self.R_des = np.tile(np.eye(3), (2, 1, 1))
        self.posture = np.concatenate([np.asarray(kin.arms[s].spec.home) for s in SIDES])
        self.Lambda = np.zeros((12, 12))
        self.null_M = np.zeros((n, n))
        nv, nq = self.model.nv, self.model.nq
        # x = (q̇ (nv), q (nq), b (nv), 1); G = [G_v, G_q, S, c] with S selecting arm joints
        self._x_v = slice(0, nv)
        self._x_q = slice(nv, nv + nq)
        self._x_b = slice(nv + nq, 2 * nv + nq)
        self._x = np.zeros(2 * nv + nq + 1)
        self._x[-1] = 1.0
        self._gain = np.zeros((n, 2 * nv + nq + 1))
        self._gain[np.arange(n), self._x_b.start + self.arm_dofs] = 1.0
        self._ix_arm = np.ix_(self.arm_dofs, self.arm_dofs)
        self._lower = np.tril_indices(n, -1)
        self._count = 0
        self._kp, self._kd = config.kp, config.kd_value
        self._nkp, self._nkd = config.null_kp, config.null_kd_value

    def reset(self, q: np.ndarray | None = None) -> None:
        """Force M, Λ and the null-space term to be recomputed at the next call."""
        self._count = 0

    def set_targets(self, p_des: np.ndarray, R_des: np.ndarray, q: np.ndarray | None = None,
                    v: np.ndarray | None = None) -> None:
        """TCP targets in the world: positions (2, 3) [m], rotations (2, 3, 3); left, right."""
        self.p_des[:] = p_des
        self.R_des[:] = R_des
        self._count = 0  # re-linearise at the next substep

    def set_posture(self, q_arms: np.ndarray) -> None:
        """Null-space posture q₀ of both arms, shape (n_left + n_right,) [rad]."""
        self.posture[:] = q_arms
        self._count = 0

    def _linearise(self, q: np.ndarray) -> None:
        """Exact Δx₀, J, M, Λ, N at q (nq,) and the gain matrix G of :meth:`torques`."""
        model, data, dofs, J, err = self.model, self.data, self.arm_dofs, self.J, self.err
        pin.computeJointJacobians(model, data, q)
        for i in (0, 1):
            fid = self.frames[i]
            oMf = pin.updateFramePlacement(model, data, fid)
            err[6 * i:6 * i + 3] = self.p_des[i] - oMf.translation
            err[6 * i + 3:6 * i + 6] = pin.log3(self.R_des[i] @ oMf.rotation.T)
            J[6 * i:6 * i + 6, self._cols[i]] = pin.getFrameJacobian(
                model, data, fid, LWA)[:, self._src[i]]
        M = pin.crba(model, data, q)[self._ix_arm]  # upper triangle filled by Pinocchio
        M[self._lower] = M.T[self._lower]
        M_inv = np.linalg.inv(M)
        # Λ = (J M⁻¹ Jᵀ)⁺, eigenvalues below rcond · max cut (singular directions get no force)
        w, V = np.linalg.eigh(J @ M_inv @ J.T)
        Lambda = (V * np.where(w > self.config.rcond * w[-1], 1.0 / w, 0.0)) @ V.T
        JtL = J.T @ Lambda
        null_M = (np.eye(self._n) - (M_inv @ JtL) @ J).T @ M
        A = self._kp * JtL
        C = self._nkp * null_M
        gain = self._gain
        gain[:, self._x_v.start + dofs] = -(self._kd * JtL @ J + self._nkd * null_M)
        gain[:, self._x_q.start + dofs] = -(A @ J + C)
        gain[:, -1] = A @ (err + J @ q[dofs]) + C @ self.posture
        self.Lambda, self.null_M = Lambda, null_M

    def torques(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Arm joint torques (n_left + n_right,) [N m] for the two-arm state q (nq,), v (nv,).

        Evaluates τ = G x with x = (q̇ (nv), q (nq), b (nv), 1), b from Pinocchio.
        """
        if self._count % self.config.dynamics_period == 0:
            self._linearise(q)
        self._count += 1
        x = self._x
        x[self._x_v] = v
        x[self._x_q] = q
        if self.config.coriolis:
            x[self._x_b] = pin.nonLinearEffects(self.model, self.data, q, v)
        else:
            x[self._x_b] = pin.computeGeneralizedGravity(self.model, self.data, q)
        return self._gain @ x


OSCBackend = OperationalSpaceController
