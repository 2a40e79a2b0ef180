"""Test helpers shared across test folders (``from support import ...``).

Kept out of ``conftest.py``: several folders have their own conftest, and ``from conftest
import`` would pick whichever of them pytest imported last.
"""

from __future__ import annotations

import mujoco

from kinbi.ik.tracker import PoseTracker
from kinbi.robots.rig import BimanualRig
from kinbi.sim.scene import build_scene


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


def offscreen_rendering_available() -> str | None:
    """None if MuJoCo can render offscreen here, else the reason why not."""
    try:
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
        with mujoco.Renderer(model, 8, 8):
            return None
    except Exception as exc:  # no GL backend
        return f"no offscreen OpenGL ({exc}); install libosmesa6 and set MUJOCO_GL=osmesa"
