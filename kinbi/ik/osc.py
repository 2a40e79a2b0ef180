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

Speed: the pose error Δx and the bias b are recomputed at every physics substep from a
fresh forward kinematics. J, M, Λ and N change slowly with q and are recomputed every
``dynamics_period`` substeps (default 25: once per control step). Between recomputations the
control law is affine in the fresh quantities,

    τ = A Δx − B q̇ − C q + c + b,   A = Jᵀ Λ Kp,   B = Kd Jᵀ Λ J + kd_n Nᵀ M,
                                    C = kp_n Nᵀ M,  c = C q₀,

and one (n × (12 + nv + nq)) product evaluates it for both arms. At rest the result is the
exact OSC (the steady state has zero pose error: J̄ᵀ annihilates the null-space term);
``tests/ik/test_osc.py`` checks that the transient matches ``dynamics_period=1``, the
textbook every-substep OSC.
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
        self._gain = np.zeros((n, 12 + self.model.nv + self.model.nq))
        self._offset = np.zeros(n)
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

    def set_posture(self, q_arms: np.ndarray) -> None:
        """Null-space posture q₀ of both arms, shape (n_left + n_right,) [rad]."""
        self.posture[:] = q_arms
        self._offset = self._nkp * self.null_M @ self.posture

    def _update_dynamics(self, q: np.ndarray) -> None:
        """Recompute J, M, Λ, N and the gain matrix [A, −B, −C] and offset c at q (nq,)."""
        model, data, dofs, J = self.model, self.data, self.arm_dofs, self.J
        pin.computeJointJacobians(model, data, q)
        for i in (0, 1):
            J[6 * i:6 * i + 6, self._cols[i]] = pin.getFrameJacobian(
                model, data, self.frames[i], LWA)[:, self._src[i]]
        M_full = pin.crba(model, data, q)
        M = np.triu(M_full)[np.ix_(dofs, dofs)]
        M = M + np.triu(M, 1).T
        M_inv = np.linalg.inv(M)
        Lambda = np.linalg.pinv(J @ M_inv @ J.T, rcond=self.config.rcond, hermitian=True)
        JtL = J.T @ Lambda
        null_M = (np.eye(self._n) - (M_inv @ JtL) @ J).T @ M
        nv, nq = model.nv, model.nq
        gain = self._gain
        gain[:, :12] = self._kp * JtL
        gain[:, 12:] = 0.0
        gain[:, 12 + dofs] = -(self._kd * JtL @ J + self._nkd * null_M)
        gain[:, 12 + nv + dofs] = -self._nkp * null_M
        assert gain.shape[1] == 12 + nv + nq
        self._offset = self._nkp * null_M @ self.posture
        self.Lambda, self.null_M = Lambda, null_M

    def torques(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Arm joint torques (n_left + n_right,) [N m] for the two-arm state q (nq,), v (nv,)."""
        if self._count % self.config.dynamics_period == 0:
            self._update_dynamics(q)
        self._count += 1
        model, data, err = self.model, self.data, self.err
        if self.config.coriolis:
            bias = pin.nonLinearEffects(model, data, q, v)
        else:
            bias = pin.computeGeneralizedGravity(model, data, q)
        pin.forwardKinematics(model, data, q)
        for i in (0, 1):
            oMf = pin.updateFramePlacement(model, data, self.frames[i])
            err[6 * i:6 * i + 3] = self.p_des[i] - oMf.translation
            err[6 * i + 3:6 * i + 6] = pin.log3(self.R_des[i] @ oMf.rotation.T)
        return self._gain @ np.concatenate((err, v, q)) + self._offset + bias[self.arm_dofs]


OSCBackend = OperationalSpaceController
