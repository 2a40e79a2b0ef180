import numpy as np
import pinocchio as pin
import pytest

from kinbi.errors import InvalidTargetError
from kinbi.ik.targets import (
    ACTION_DIM,
    DELTA_POS_SCALE,
    DELTA_ROT_SCALE,
    ArmTarget,
    PoseTargets,
    delta_to_targets,
    limit_targets,
    targets_to_delta,
)
from kinbi.sim.lie import random_pose


@pytest.fixture
def tcp(rng):
    return {"left": random_pose(rng), "right": random_pose(rng)}


def test_delta_action_round_trip(rng, tcp):
    for _ in range(50):
        a = rng.uniform(-1, 1, size=ACTION_DIM)
        # rotation vectors beyond pi are not unique: keep |Δr| < pi
        assert DELTA_ROT_SCALE * np.sqrt(3) < np.pi
        targets = delta_to_targets(a, tcp)
        assert np.allclose(targets_to_delta(targets, tcp), a, atol=1e-10)


def test_delta_action_scales(tcp):
    a = np.zeros(ACTION_DIM)
    a[0], a[5], a[6] = 1.0, -1.0, 0.5
    targets = delta_to_targets(a, tcp)
    left = targets.left.T_world_tcp
    assert np.allclose(left.translation - tcp["left"].translation, [DELTA_POS_SCALE, 0, 0])
    assert np.allclose(pin.log3(left.rotation @ tcp["left"].rotation.T), [0, 0, -DELTA_ROT_SCALE])
    assert targets.left.gripper == 0.5 and targets.right.gripper == 0.0
    assert np.allclose(targets.right.T_world_tcp.homogeneous, tcp["right"].homogeneous)


def test_targets_to_delta_does_not_clip(tcp):
    far = PoseTargets.hold({s: pin.SE3(T.rotation, T.translation + [0.1, 0, 0])
                            for s, T in tcp.items()})
    a = targets_to_delta(far, tcp)
    assert np.isclose(a[0], 2.0) and np.isclose(a[7], 2.0)


def test_pose_target_array_round_trip(rng, tcp):
    targets = PoseTargets(ArmTarget(tcp["left"], 0.3), ArmTarget(tcp["right"], -0.7))
    array = targets.to_array()
    assert array.shape == (2, 8)
    back = PoseTargets.from_array(array)
    for side in ("left", "right"):
        assert np.allclose(back[side].T_world_tcp.homogeneous,
                           targets[side].T_world_tcp.homogeneous)
        assert back[side].gripper == targets[side].gripper


@pytest.mark.parametrize("action", [
    np.zeros(13), np.zeros((2, 7)), np.full(14, np.nan), np.full(14, 1.5),
])
def test_bad_delta_actions(action, tcp):
    with pytest.raises(InvalidTargetError):
        delta_to_targets(action, tcp)


def test_bad_targets_fail_before_the_simulator():
    with pytest.raises(InvalidTargetError, match="NaN"):
        ArmTarget(pin.SE3(np.eye(3), np.array([0.0, np.nan, 0.0])))
    shear = np.eye(3)
    shear[0, 1] = 0.5
    bad = pin.SE3.Identity()
    bad.rotation = shear
    with pytest.raises(InvalidTargetError, match="not a rotation"):
        ArmTarget(bad)
    with pytest.raises(InvalidTargetError, match="gripper"):
        ArmTarget(pin.SE3.Identity(), 1.5)
    with pytest.raises(InvalidTargetError, match="gripper"):
        ArmTarget(pin.SE3.Identity(), float("nan"))
    with pytest.raises(InvalidTargetError, match="shape"):
        PoseTargets.from_array(np.zeros((2, 7)))


def test_limit_targets_keeps_near_targets_and_moves_far_ones_onto_the_range(tcp, rng):
    near = delta_to_targets(rng.uniform(-0.9, 0.9, ACTION_DIM), tcp)
    kept, clipped = limit_targets(near, tcp)
    assert clipped == 0 and kept is not near
    for side in ("left", "right"):  # untouched, bit for bit
        assert np.array_equal(kept[side].T_world_tcp.homogeneous,
                              near[side].T_world_tcp.homogeneous)
    far_delta = np.zeros(ACTION_DIM)
    far_delta[:6] = [4.0, -1.0, 0.5, 0.0, 0.3, -0.1]  # left: 20 cm in x; rotation in range
    far_delta[7:13] = [0.2, 0.0, 0.0, 1.5, 0.0, -3.0]  # right: 1.5 rad about z (rotvec)
    far_delta[[6, 13]] = [0.5, -1.0]
    far = PoseTargets(
        ArmTarget(pin.SE3(pin.exp3(DELTA_ROT_SCALE * far_delta[3:6]) @ tcp["left"].rotation,
                          tcp["left"].translation + DELTA_POS_SCALE * far_delta[:3]), 0.5),
        ArmTarget(pin.SE3(pin.exp3(DELTA_ROT_SCALE * far_delta[10:13]) @ tcp["right"].rotation,
                          tcp["right"].translation + DELTA_POS_SCALE * far_delta[7:10]), -1.0))
    limited, clipped = limit_targets(far, tcp)
    assert clipped == 3  # left x, right ry, right rz
    got = targets_to_delta(limited, tcp)
    # left position scaled along its direction until the largest entry is 1
    assert np.allclose(got[:3], far_delta[:3] / 4.0, atol=1e-12)
    assert np.allclose(got[3:6], far_delta[3:6], atol=1e-9)
    # right rotation along the geodesic: same axis, largest component on the bound
    assert np.allclose(got[10:13], far_delta[10:13] / 3.0, atol=1e-9)
    assert np.allclose(got[7:10], far_delta[7:10], atol=1e-12)
    assert (limited["left"].gripper, limited["right"].gripper) == (0.5, -1.0)
    assert np.abs(got[:6]).max() <= 1.0 + 1e-12 and np.abs(got[7:13]).max() <= 1.0 + 1e-9


@pytest.mark.parametrize("yaw_deg, commutes", [(90.0, True), (-90.0, True), (45.0, False)])
def test_thesis_limits_are_a_box_in_world_axes(tcp, rng, yaw_deg, commutes):
    """The thesis's range is ±5 cm / ±0.5 rad per world axis, a box: limiting commutes with a
    global turn that maps the axes onto themselves (quarter turns about z) and not with a
    45° one (so a limited pose policy is equivariant only under the former)."""
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    G = pin.SE3(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.array([0.1, -0.3, 0.0]))
    far = np.zeros(ACTION_DIM)
    far[:6] = [3.0, 1.5, -0.4, 0.2, -2.5, 0.8]  # out of range in position and rotation
    far[7:13] = [-2.0, 0.7, 0.3, 1.8, 0.4, -0.6]
    targets = PoseTargets(*(ArmTarget(pin.SE3(pin.exp3(DELTA_ROT_SCALE * far[i + 3:i + 6])
                                              @ tcp[side].rotation,
                                              tcp[side].translation
                                              + DELTA_POS_SCALE * far[i:i + 3]), 0.0)
                            for i, side in ((0, "left"), (7, "right"))))
    moved_tcp = {side: G * T for side, T in tcp.items()}
    moved = PoseTargets(*(ArmTarget(G * targets[side].T_world_tcp, 0.0)
                          for side in ("left", "right")))
    limited, n = limit_targets(targets, tcp)
    limited_moved, n_moved = limit_targets(moved, moved_tcp)
    err = max(np.abs((G * limited[side].T_world_tcp).homogeneous
                     - limited_moved[side].T_world_tcp.homogeneous).max()
              for side in ("left", "right"))
    if commutes:
        assert n_moved == n and err <= 1e-12
    else:
        assert err > 1e-3
