"""Numerical checks that Pinocchio and MuJoCo describe the same arm (``kinbi robots check``).

Over random configurations (within joint limits) and random world base poses of both arms:

* forward kinematics: every link's world pose in Pinocchio (BODY frames) against MuJoCo's
  ``xpos``/``xmat``, and the TCP frame against the TCP site;
* Jacobian: Pinocchio's world-aligned TCP Jacobian against central finite differences of
  Pinocchio's forward kinematics (linear: Δp / 2h, angular: Log(R₊ R₋ᵀ) / 2h), and against
  MuJoCo's ``mj_jacSite``;
* gravity: ``pinocchio.computeGeneralizedGravity`` against MuJoCo's ``qfrc_bias`` at zero
  velocity;
* mass matrix: ``pinocchio.crba`` against ``mj_fullM`` (armature included in both).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.limits import check_count
from kinbi.robots.binding import RigBinding
from kinbi.robots.rig import SIDES, ArmMount, BimanualRig
from kinbi.robots.spec import ArmSpec

FK_TOL = 1e-9
JACOBIAN_TOL = 1e-6
GRAVITY_TOL = 1e-6
MASS_TOL = 1e-9


def random_placement(rng: np.random.Generator) -> pin.SE3:
    """A placement for the checks: rotation uniform on SO(3) (a normalised Gaussian wxyz
    quaternion), translation uniform in [-1, 1]^3 m. (Drawn here, not by
    :func:`kinbi.sim.lie.random_pose`, whose floor is above robots.)"""
    w, x, y, z = rng.normal(size=4)
    rotation = pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()
    return pin.SE3(rotation, rng.uniform(-1.0, 1.0, size=3))


@dataclass(frozen=True)
class CheckReport:
    """Worst errors found (absolute, SI units) and the sample counts.

    Attributes:
        arm: the arm checked.
        base_poses: random rig placements tried.
        configurations: random configurations per placement.
        links: links compared per configuration.
        fk_error: worst FK difference over all links, positions [m] and rotation entries.
        jacobian_fd_error: worst |J − J_fd| entry.
        jacobian_mujoco_error: worst |J_pinocchio − J_mujoco| entry.
        gravity_error: worst |g_pinocchio − qfrc_bias| [N m].
        mass_matrix_error: worst |M_pinocchio − M_mujoco| entry.
    """

    arm: str
    base_poses: int
    configurations: int
    links: int
    fk_error: float
    jacobian_fd_error: float
    jacobian_mujoco_error: float
    gravity_error: float
    mass_matrix_error: float

    @property
    def ok(self) -> bool:
        return (self.fk_error <= FK_TOL and self.jacobian_fd_error <= JACOBIAN_TOL
                and self.jacobian_mujoco_error <= FK_TOL * 10 and self.gravity_error <= GRAVITY_TOL
                and self.mass_matrix_error <= MASS_TOL)

    def to_dict(self) -> dict:
        out = {k: (float(v) if isinstance(v, np.floating) else v) for k, v in asdict(self).items()}
        return {**out, "ok": bool(self.ok)}


def random_configuration(model: pin.Model, rng: np.random.Generator) -> np.ndarray:
    """Uniform configuration within the joint limits (unbounded joints within ±π), (nq,)."""
    lo = np.maximum(model.lowerPositionLimit, -np.pi)
    hi = np.minimum(model.upperPositionLimit, np.pi)
    return rng.uniform(lo, hi)


def frame_jacobian_fd(model: pin.Model, q: np.ndarray, frame: int, h: float = 1e-6) -> np.ndarray:
    """Central finite-difference world-aligned frame Jacobian (6, nv) from FK alone."""
    data = model.createData()
    J = np.zeros((6, model.nv))
    for i in range(model.nv):
        dv = np.zeros(model.nv)
        dv[i] = h
        pin.framesForwardKinematics(model, data, pin.integrate(model, q, dv))
        plus = pin.SE3(data.oMf[frame])
        pin.framesForwardKinematics(model, data, pin.integrate(model, q, -dv))
        minus = pin.SE3(data.oMf[frame])
        J[:3, i] = (plus.translation - minus.translation) / (2 * h)
        J[3:, i] = pin.log3(plus.rotation @ minus.rotation.T) / (2 * h)
    return J


def check_arm(spec: ArmSpec, base_poses: int = 4, configurations: int = 10,
              seed: int = 0) -> CheckReport:
    """Run every check for ``spec`` mounted twice at random base poses; see the module doc.
    ``base_poses`` and ``configurations`` in [1, 1000] (each pose compiles a scene)."""
    check_count("--base-poses", base_poses, 1, 1000)
    check_count("--configurations", configurations, 1, 1000)
    rng = np.random.default_rng(seed)
    fk = jac_fd = jac_mj = grav = mass = 0.0
    links = 0
    for _ in range(base_poses):
        rig = BimanualRig(ArmMount(spec, random_placement(rng)),
                          ArmMount(spec, random_placement(rng)), random_placement(rng))
        scene = mujoco.MjSpec()
        scene.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        rig.attach_to(scene)
        model = scene.compile()
        data = mujoco.MjData(model)
        kin = rig.build_kinematics()
        binding = RigBinding(model, kin)
        pm = kin.model
        pd = pm.createData()
        pairs = [(b, pm.getFrameId(model.body(b).name, pin.BODY)) for b in range(1, model.nbody)
                 if pm.existFrame(model.body(b).name, pin.BODY)]
        links = len(pairs)
        for _ in range(configurations):
            q = random_configuration(pm, rng)
            binding.set_q(data, q)
            mujoco.mj_forward(model, data)
            pin.framesForwardKinematics(pm, pd, q)
            for body, frame in pairs:
                oMf = pd.oMf[frame]
                fk = max(fk, np.abs(oMf.translation - data.xpos[body]).max(),
                         np.abs(oMf.rotation - data.xmat[body].reshape(3, 3)).max())
            for side in SIDES:
                frame, site = kin.arms[side].tcp_frame, binding.tcp_site[side]
                oMf = pd.oMf[frame]
                fk = max(fk, np.abs(oMf.translation - data.site_xpos[site]).max(),
                         np.abs(oMf.rotation - data.site_xmat[site].reshape(3, 3)).max())
                J = pin.computeFrameJacobian(pm, pd, q, frame, pin.LOCAL_WORLD_ALIGNED)
                jac_fd = max(jac_fd, np.abs(J - frame_jacobian_fd(pm, q, frame)).max())
                jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
                mujoco.mj_jacSite(model, data, jacp, jacr, site)
                J_mj = np.vstack([jacp, jacr])[:, binding.qvel_idx]
                jac_mj = max(jac_mj, np.abs(J - J_mj).max())
            g = pin.computeGeneralizedGravity(pm, pd, q)
            grav = max(grav, np.abs(g - data.qfrc_bias[binding.qvel_idx]).max())
            M = pin.crba(pm, pd, q)
            M = np.triu(M) + np.triu(M, 1).T
            M_mj = np.zeros((model.nv, model.nv))
            mujoco.mj_fullM(model, data, M_mj)
            mass = max(mass, np.abs(M - M_mj[np.ix_(binding.qvel_idx, binding.qvel_idx)]).max())
    return CheckReport(spec.name, base_poses, configurations, links, fk, jac_fd, jac_mj, grav,
                       mass)
