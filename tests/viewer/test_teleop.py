"""Teleoperation without a browser: gizmo poses set through viser's server API drive the arms
through the tracker, and a recorded demo lands in a dataset that `kinbi dataset verify`
replays exactly."""

import numpy as np
import pinocchio as pin
import pytest

from kinbi.cli import main
from kinbi.data.replay import info, verify
from kinbi.robots.rig import SIDES
from kinbi.sim.lie import angle_between, matrix_to_quat, so3_exp
from kinbi.viewer.app import Viewer, ViewerConfig
from kinbi.viewer.server import free_port


@pytest.fixture
def teleop_viewer(tmp_path):
    viewer = Viewer(ViewerConfig(task="lift", source="teleop", port=free_port(),
                                 teleop_out=tmp_path / "teleop.hdf5", video_dir=tmp_path))
    yield viewer
    viewer.close()


def test_gizmo_pose_moves_the_arm_there_and_the_demo_verifies(teleop_viewer, tmp_path, capsys):
    v = teleop_viewer
    assert not v.auto_advance  # a person's episode never moves on by itself
    v.start_recording()
    assert v.recorder.active and v.seed == 0
    start = v.env.tcp_poses()
    goal = {}
    for sign, side in zip((1.0, -1.0), SIDES, strict=True):
        T = start[side]
        goal[side] = pin.SE3(so3_exp(np.array([0.0, 0.0, sign * 0.3])) @ T.rotation,
                             T.translation + np.array([0.03, sign * 0.04, 0.10]))
        handle = v.gizmos.handles[side]  # what a drag in the browser sets
        handle.position = goal[side].translation
        handle.wxyz = matrix_to_quat(goal[side].rotation)
    v.set_gripper("left", 1.0)
    for _ in range(40):  # 2 s
        v.step()
    tcp = v.env.tcp_poses()
    for side in SIDES:
        assert np.linalg.norm(tcp[side].translation - goal[side].translation) < 5e-3
        assert angle_between(tcp[side].rotation, goal[side].rotation) < np.deg2rad(2.0)
    assert v.env.gripper_states()["left"] > 0.5 > v.env.gripper_states()["right"]
    assert v.recorder.steps == 40

    record = v.save_recording()
    assert record.num_samples == 40 and not v.recorder.active
    path = tmp_path / "teleop.hdf5"
    checks = verify(path)
    assert len(checks) == 1 and checks[0].ok() and checks[0].steps == 40
    summary = info(path)
    assert summary["env_args"]["source"] == "teleop" and summary["seeds"] == [0]
    assert main(["dataset", "verify", str(path)]) == 0
    assert "1 of 1 demos replay exactly" in capsys.readouterr().out

    # a second demo goes to the next free seed of the same file
    v.start_recording()
    assert v.seed == 1
    for _ in range(3):
        v.step()
    v.save_recording()
    assert info(path)["seeds"] == [0, 1] and all(c.ok() for c in verify(path))
