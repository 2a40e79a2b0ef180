import numpy as np
import pinocchio as pin
import pytest

from kinbi.errors import InvalidTargetError
from kinbi.sim.lie import (
    angle_between,
    check_pose,
    check_rotation,
    matrix_to_quat,
    pose,
    pose_to_vec,
    quat_to_matrix,
    random_rotation,
    rotation_error,
    so3_exp,
    so3_log,
)


def test_quaternions_are_wxyz_and_agree_with_pinocchio(rng):
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = quat_to_matrix(q)
        ref = pin.Quaternion(q[0], q[1], q[2], q[3]).toRotationMatrix()  # (w, x, y, z) ctor
        assert np.allclose(R, ref, atol=1e-14)
        back = matrix_to_quat(R)
        assert back[0] >= 0
        assert np.allclose(back, q if q[0] >= 0 else -q, atol=1e-12)
    # 90 deg about z: w = cos 45, z = sin 45
    assert np.allclose(matrix_to_quat(pin.utils.rotate("z", np.pi / 2)),
                       [np.sqrt(0.5), 0, 0, np.sqrt(0.5)])


def test_exp_log_round_trip(rng):
    for _ in range(50):
        w = rng.normal(size=3)
        w *= rng.uniform(0, np.pi - 1e-3) / np.linalg.norm(w)
        assert np.allclose(so3_log(so3_exp(w)), w, atol=1e-10)
        R = random_rotation(rng)
        assert np.allclose(so3_exp(so3_log(R)), R, atol=1e-10)


def test_rotation_error_is_world_frame_axis_angle(rng):
    R = random_rotation(rng)
    w = np.array([0.1, -0.2, 0.3])
    assert np.allclose(rotation_error(so3_exp(w) @ R, R), w, atol=1e-12)
    assert np.isclose(angle_between(R, so3_exp(w) @ R), np.linalg.norm(w))


def test_pose_vector_round_trip(rng):
    T = pin.SE3(random_rotation(rng), rng.normal(size=3))
    vec = pose_to_vec(T)
    assert vec.shape == (7,)
    assert np.allclose(pose(vec[:3], vec[3:]).homogeneous, T.homogeneous, atol=1e-12)


@pytest.mark.parametrize("bad", [
    np.eye(3) * 2, np.diag([1.0, 1.0, -1.0]), np.full((3, 3), np.nan), np.eye(4),
])
def test_non_rotations_are_rejected(bad):
    with pytest.raises(InvalidTargetError):
        check_rotation(bad)


def test_bad_poses_and_quaternions_are_rejected():
    with pytest.raises(InvalidTargetError):
        quat_to_matrix(np.zeros(4))
    with pytest.raises(InvalidTargetError):
        quat_to_matrix([1.0, np.inf, 0, 0])
    with pytest.raises(InvalidTargetError):
        pose([0, 0, np.nan], [1, 0, 0, 0])
    with pytest.raises(InvalidTargetError):
        check_pose("not a pose")
