"""Pinocchio and MuJoCo are the same robot: FK, Jacobians, gravity, mass matrix."""

import numpy as np
import pinocchio as pin
import pytest

from kinbi.robots.check import check_arm, frame_jacobian_fd, random_configuration
from kinbi.robots.loader import spec_from_urdf
from kinbi.robots.rig import BimanualRig
from kinbi.robots.spec import get_arm
from kinbi.robots.urdf import robots_dir


@pytest.mark.parametrize("arm", ["panda", "z1"])
def test_engines_agree_at_random_base_poses(arm):
    report = check_arm(get_arm(arm), base_poses=3, configurations=5, seed=7)
    assert report.links >= 16  # every link of both arms is compared
    assert report.fk_error <= 1e-9
    assert report.jacobian_fd_error <= 1e-6
    assert report.jacobian_mujoco_error <= 1e-9
    assert report.gravity_error <= 1e-6
    assert report.mass_matrix_error <= 1e-9
    assert report.ok


def test_generic_loader_on_another_example_robot_data_arm():
    spec = spec_from_urdf(robots_dir() / "ur_description/urdf/ur5_robot.urdf", "tool0")
    report = check_arm(spec, base_poses=1, configurations=3, seed=1)
    assert report.ok, report


def test_finite_difference_jacobian_detects_a_wrong_jacobian(rng):
    """The FD reference is sensitive: a Jacobian in the wrong frame is rejected."""
    kin = BimanualRig.make("panda").build_kinematics()
    q = random_configuration(kin.model, rng)
    frame = kin.arms["left"].tcp_frame
    data = kin.model.createData()
    J_fd = frame_jacobian_fd(kin.model, q, frame)
    J_lwa = pin.computeFrameJacobian(kin.model, data, q, frame, pin.LOCAL_WORLD_ALIGNED)
    J_local = pin.computeFrameJacobian(kin.model, data, q, frame, pin.LOCAL)
    assert np.abs(J_lwa - J_fd).max() < 1e-6
    assert np.abs(J_local - J_fd).max() > 1e-2
