"""Operational-space control: reaching, exact compensation at rest, the fast law's fidelity."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from support import assert_no_mujoco_warnings, make_tracked_scene

from kinbi.ik.osc import OperationalSpaceController, OSCConfig
from kinbi.ik.targets import ArmTarget, PoseTargets
from kinbi.ik.tracker import PoseTracker
from kinbi.ik.trajectories import figure_eight
from kinbi.robots.rig import SIDES


def _step_targets(tracker, offset, rotate):
    home = tracker.kin.tcp_poses(tracker.kin.home_q())
    return PoseTargets(*(ArmTarget(pin.SE3(rotate(home[s].rotation), home[s].translation + offset))
                         for s in SIDES))


@pytest.mark.parametrize("arm, rotate", [
    ("panda", lambda R: pin.utils.rotate("x", np.deg2rad(30)) @ R),   # world axis
    ("panda", lambda R: R @ pin.utils.rotate("y", np.deg2rad(30))),   # tool axis
    ("z1_tool", lambda R: R @ pin.utils.rotate("z", np.deg2rad(30))),  # 6-DoF arm: tool roll
])
def test_reaches_10cm_30deg_within_2mm_1deg_in_2s(arm, rotate):
    model, data, tracker = make_tracked_scene(arm, "osc")
    targets = _step_targets(tracker, np.array([0.0, 0.0, 0.1]), rotate)
    first = tracker.result(data)
    assert first.position_error == pytest.approx([0.0, 0.0], abs=1e-9)
    for _ in range(40):  # 40 control steps = 2 s
        result = tracker.step(data, targets)
    assert np.all(result.position_error < 2e-3), result.position_error
    assert np.all(np.rad2deg(result.rotation_error) < 1.0), np.rad2deg(result.rotation_error)
    assert_no_mujoco_warnings(data)


def test_zero_error_at_rest_gives_exactly_the_compensation_torque():
    model, data, tracker = make_tracked_scene("panda", "osc")
    osc = tracker.backend
    q, v = tracker.binding.q(data), tracker.binding.v(data)
    tau = osc.torques(q, v)  # targets = current poses, q = posture, v = 0
    g = pin.computeGeneralizedGravity(tracker.kin.model, tracker.kin.model.createData(), q)
    assert np.abs(tau - g[osc.arm_dofs]).max() < 1e-9
    mujoco.mj_forward(model, data)
    assert np.abs(tau - data.qfrc_bias[tracker.binding.qvel_idx][osc.arm_dofs]).max() < 1e-9


def test_posture_torque_stays_in_the_null_space():
    """Away from the posture, at zero pose error, τ − g produces no TCP acceleration."""
    model, data, tracker = make_tracked_scene("panda", "osc")
    kin, binding = tracker.kin, tracker.binding
    q = kin.home_q()
    q[kin.arms["left"].arm_q] += 0.2
    binding.set_q(data, q)
    mujoco.mj_forward(model, data)
    tracker.reset(data)
    osc = tracker.backend
    tau = osc.torques(q, np.zeros(kin.model.nv))
    g = pin.computeGeneralizedGravity(kin.model, kin.model.createData(), q)[osc.arm_dofs]
    assert np.abs(tau - g).max() > 0.01  # the posture term is active ...
    M = pin.crba(kin.model, kin.model.createData(), q)
    M = (np.triu(M) + np.triu(M, 1).T)[np.ix_(osc.arm_dofs, osc.arm_dofs)]
    xdd = osc.J @ np.linalg.solve(M, tau - g)
    assert np.abs(xdd).max() < 1e-9  # ... and invisible at the TCP
    unprojected = osc.J @ (10.0 * (osc.posture - q[osc.arm_dofs]))
    assert np.abs(unprojected).max() > 0.1  # which a plain joint PD would not be


def _trajectory(period: int, radius: float, cycle: float,
                steps: int = 60) -> tuple[np.ndarray, np.ndarray]:
    from kinbi.robots.rig import BimanualRig
    from kinbi.sim.scene import build_scene

    rig = BimanualRig.make("panda")
    model = build_scene(rig).compile()
    data = mujoco.MjData(model)
    kin = rig.build_kinematics()
    tracker = PoseTracker(model, kin, OperationalSpaceController(kin, OSCConfig(
        dynamics_period=period)))
    tracker.binding.set_q(data, kin.home_q())
    mujoco.mj_forward(model, data)
    tracker.reset(data)
    home = kin.tcp_poses(kin.home_q())
    path, errors = [], []
    for i in range(steps):
        t = 0.05 * i
        targets = PoseTargets(*(ArmTarget(figure_eight(home[s], t, radius=radius, period=cycle))
                                for s in SIDES))
        result = tracker.step(data, targets)
        tcp = kin.tcp_poses(tracker.binding.q(data))
        path.append(np.concatenate([tcp[s].translation for s in SIDES]))
        errors.append(result.position_error)
    for _ in range(40):  # hold the last target: settle
        result = tracker.step(data, targets)
    return np.array(path), result.position_error


@pytest.mark.parametrize("radius, cycle, max_dev, mean_dev", [
    (0.05, 4.0, 0.5e-3, 0.1e-3),  # the benchmark's figure eight, up to 8 cm/s
    (0.08, 2.0, 2.0e-3, 0.5e-3),  # a fast one, up to 25 cm/s
])
def test_once_per_step_expansion_tracks_like_the_textbook_osc(radius, cycle, max_dev, mean_dev):
    path_fast, final_fast = _trajectory(25, radius, cycle)
    path_exact, final_exact = _trajectory(1, radius, cycle)
    deviation = np.abs(path_fast - path_exact)
    travel = np.abs(path_exact - path_exact[0]).max()
    assert travel > radius * 0.9  # the targets really move
    assert deviation.max() < max_dev and deviation.mean() < mean_dev, deviation.max()
    assert np.all(final_fast < 1e-4) and np.all(final_exact < 1e-4)
    assert np.abs(final_fast - final_exact).max() < 1e-5
