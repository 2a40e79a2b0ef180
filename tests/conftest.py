"""Shared fixtures: rigs, compiled scenes and trackers at the home pose."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from kinbi.ik.tracker import PoseTracker
from kinbi.robots.rig import BimanualRig
from kinbi.tasks.scene import build_scene


def make_tracked_scene(arm: str = "panda", backend="osc", layout: str = "opposed"):
    """(model, data, tracker) with both arms at home, the tracker reset."""
    rig = BimanualRig.make(arm, layout=layout)
    model = build_scene(rig).compile()
    data = mujoco.MjData(model)
    kin = rig.build_kinematics()
    tracker = PoseTracker(model, kin, backend)
    tracker.binding.set_q(data, kin.home_q())
    mujoco.mj_forward(model, data)
    tracker.reset(data)
    return model, data, tracker


def assert_no_mujoco_warnings(data: mujoco.MjData) -> None:
    counts = {mujoco.mjtWarning(i).name: w.number for i, w in enumerate(data.warning) if w.number}
    assert not counts, f"MuJoCo warnings: {counts}"


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
