import mujoco
import numpy as np
import pinocchio as pin
import pytest
from support import assert_no_mujoco_warnings, make_tracked_scene

from kinbi.errors import InvalidTargetError, UnknownNameError
from kinbi.ik.targets import ArmTarget, PoseTargets, delta_to_targets
from kinbi.ik.tracker import PoseTracker
from kinbi.robots.rig import SIDES, BimanualRig
from kinbi.sim.scene import build_scene


def test_unknown_backend_lists_valid_names():
    rig = BimanualRig.make("panda")
    model = build_scene(rig).compile()
    with pytest.raises(UnknownNameError, match="ik, osc"):
        PoseTracker(model, rig.build_kinematics(), "mpc")


def test_invalid_targets_never_reach_the_simulator():
    model, data, tracker = make_tracked_scene()
    before = data.ctrl.copy()
    with pytest.raises(InvalidTargetError):
        tracker.set_targets(PoseTargets.hold({s: pin.SE3(np.eye(3), np.full(3, np.nan))
                                              for s in SIDES}), data)
    with pytest.raises(TypeError):
        tracker.set_targets(np.zeros(14), data)
    assert np.array_equal(data.ctrl, before)


def test_gripper_closes_at_the_rate_limit_and_fingers_follow():
    model, data, tracker = make_tracked_scene("panda")
    hold = tracker.kin.tcp_poses(tracker.binding.q(data))
    closing = PoseTargets(*(ArmTarget(hold[s], 1.0) for s in SIDES))
    commands = [tracker.step(data, closing).gripper_command[0] for _ in range(12)]
    assert commands[:3] == pytest.approx([-0.8, -0.6, -0.4])
    assert commands[-1] == pytest.approx(1.0)
    q = tracker.binding.q(data)
    fingers = q[tracker.kin.arms["left"].gripper_q]
    assert np.all(np.abs(fingers - 0.0) < 2e-3)  # closed, both fingers (mimic)
    assert_no_mujoco_warnings(data)


@pytest.mark.parametrize("arm", ["panda", "z1_tool"])
def test_delta_actions_drive_the_arms(arm):
    model, data, tracker = make_tracked_scene(arm)
    start = tracker.kin.tcp_poses(tracker.binding.q(data))
    action = np.zeros(14)
    action[2] = action[9] = 0.5  # both TCPs 2.5 cm up per step
    for _ in range(4):
        tcp = tracker.kin.tcp_poses(tracker.binding.q(data))
        tracker.step(data, delta_to_targets(action, tcp))
    last = tracker.targets
    for _ in range(20):
        tracker.step(data, last)
    end = tracker.kin.tcp_poses(tracker.binding.q(data))
    for side in SIDES:
        rise = end[side].translation[2] - start[side].translation[2]
        # each delta is taken from the current (lagging) pose, so the arm rises less than
        # 4 x 2.5 cm, but settles on the last target
        assert 0.025 < rise < 0.1, rise
        assert np.linalg.norm(end[side].translation - last[side].T_world_tcp.translation) < 2e-3
    assert_no_mujoco_warnings(data)


def test_mixed_arm_rig_tracks():
    rig = BimanualRig.make("panda", right_arm="z1_tool")
    model = build_scene(rig).compile()
    data = mujoco.MjData(model)
    kin = rig.build_kinematics()
    tracker = PoseTracker(model, kin, "osc")
    tracker.binding.set_q(data, kin.home_q())
    mujoco.mj_forward(model, data)
    tracker.reset(data)
    home = kin.tcp_poses(kin.home_q())
    targets = PoseTargets(*(ArmTarget(pin.SE3(home[s].rotation, home[s].translation + [0, 0, 0.05]))
                            for s in SIDES))
    for _ in range(30):
        result = tracker.step(data, targets)
    assert np.all(result.position_error < 2e-3)
