"""Shared fixtures: rigs, compiled scenes and trackers at the home pose."""

from __future__ import annotations

import ctypes.util
import os

# offscreen rendering on CPU: OSMesa when it is installed (set before mujoco is imported;
# without the library MuJoCo's osmesa backend would fail at import)
if "MUJOCO_GL" not in os.environ and ctypes.util.find_library("OSMesa"):
    os.environ["MUJOCO_GL"] = "osmesa"

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)  # small models: one thread is fastest and never oversubscribes

from kinbi.ik.tracker import PoseTracker  # noqa: E402
from kinbi.robots.rig import BimanualRig  # noqa: E402
from kinbi.tasks.scene import build_scene  # noqa: E402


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


def offscreen_rendering_available() -> str | None:
    """None if MuJoCo can render offscreen here, else the reason why not."""
    try:
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
        with mujoco.Renderer(model, 8, 8):
            return None
    except Exception as exc:  # no GL backend
        return f"no offscreen OpenGL ({exc}); install libosmesa6 and set MUJOCO_GL=osmesa"
