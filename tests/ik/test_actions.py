"""The action modes: layouts, checks, clipping, limits, and the way to PoseTargets."""

import numpy as np
import pinocchio as pin
import pytest

from kinbi.errors import InvalidTargetError, UnknownNameError
from kinbi.ik.actions import (
    GRIPPER_ENTRIES,
    POSE_ENTRIES,
    DeltaAction,
    PoseAction,
    make_action_mode,
)
from kinbi.ik.targets import ArmTarget, PoseTargets, delta_to_targets, limit_targets
from kinbi.sim.lie import random_pose


@pytest.fixture
def tcp(rng):
    return {"left": random_pose(rng), "right": random_pose(rng)}


def test_the_delta_layouts():
    assert GRIPPER_ENTRIES == (6, 13)
    assert sorted([*POSE_ENTRIES, *GRIPPER_ENTRIES]) == list(range(14))
    assert DeltaAction().dim == 14 and DeltaAction(grippers=False).dim == 12
    assert DeltaAction.of_width(12) == DeltaAction(False)
    with pytest.raises(InvalidTargetError, match="got 13"):
        DeltaAction.of_width(13)
    tools = DeltaAction(grippers=False)
    a = np.arange(12.0)
    full = tools.full(a)
    assert full.shape == (14,) and np.all(full[list(GRIPPER_ENTRIES)] == 1.0)
    assert np.array_equal(full[POSE_ENTRIES], a) and np.array_equal(tools.reduce(full), a)
    grip = np.arange(14.0)
    assert DeltaAction().full(grip) is grip and DeltaAction().reduce(grip) is grip
    low, high = tools.bounds
    assert np.array_equal(low, -np.ones(12)) and np.array_equal(high, np.ones(12))


def test_delta_targets_clip_and_count(tcp):
    a = np.zeros(14)
    a[0], a[8], a[6] = 3.0, -2.0, 0.5
    targets, clipped = DeltaAction().targets(a, tcp)
    assert clipped == 2
    expected = delta_to_targets(np.clip(a, -1, 1), tcp)
    for side in ("left", "right"):
        assert np.array_equal(targets[side].T_world_tcp.homogeneous,
                              expected[side].T_world_tcp.homogeneous)
    assert targets.left.gripper == 0.5
    tools, _ = DeltaAction(False).targets(np.zeros(12), tcp)
    assert tools.left.gripper == tools.right.gripper == 1.0  # fingers stay closed


@pytest.mark.parametrize("action, message", [
    (np.zeros(13), r"shape \(14,\)"), (np.full(14, np.nan), "NaN"), ("left", "numbers"),
    ([[0.0], [0.0, 1.0]], "numbers")])
def test_bad_delta_actions_are_typed_errors(action, message, tcp):
    with pytest.raises(InvalidTargetError, match=message):
        DeltaAction().targets(action, tcp)


def test_chained_deltas_apply_each_to_the_previous_targets(tcp, rng):
    chunk = rng.uniform(-1, 1, (3, 12))
    out = DeltaAction(False).chained(chunk, tcp)
    now = tcp
    for a, targets in zip(chunk, out, strict=True):
        step = delta_to_targets(np.insert(a, [6, 12], 1.0), now)
        assert np.array_equal(step.left.T_world_tcp.homogeneous,
                              targets.left.T_world_tcp.homogeneous)
        now = {s: step[s].T_world_tcp for s in ("left", "right")}
    moved = np.linalg.norm(out[-1].left.T_world_tcp.translation - tcp["left"].translation)
    assert moved > 0.0


def test_pose_actions_limits_and_bounds(tcp):
    with pytest.raises(UnknownNameError, match="pose limits 'loose'"):
        PoseAction("loose")
    low, high = PoseAction().bounds
    assert low.shape == (2, 8) and np.array_equal(high, -low) and high[0, 0] == 2.0
    far = PoseTargets(*(ArmTarget(pin.SE3(T.rotation, T.translation + [0.2, 0, 0]), 0.3)
                        for T in (tcp["left"], tcp["right"])))
    kept, n = PoseAction().targets(far.to_array(), tcp)
    assert n == 0 and np.allclose(kept.left.T_world_tcp.translation,
                                  far.left.T_world_tcp.translation)
    limited, n = PoseAction("thesis").targets(far, tcp)
    expected, m = limit_targets(far, tcp)
    assert n == m == 2
    assert np.array_equal(limited.left.T_world_tcp.homogeneous,
                          expected.left.T_world_tcp.homogeneous)
    with pytest.raises(InvalidTargetError, match=r"shape \(2, 8\)"):
        PoseAction().targets(np.zeros(14), tcp)


def test_make_action_mode():
    assert make_action_mode("delta", grippers=False) == DeltaAction(False)
    assert make_action_mode("pose", pose_limits="thesis") == PoseAction("thesis")
    with pytest.raises(UnknownNameError, match="action mode 'joint'; valid: delta, pose"):
        make_action_mode("joint")
