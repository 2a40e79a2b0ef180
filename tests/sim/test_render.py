"""The simulation floor's clock and offscreen renderer."""

import mujoco
import numpy as np
import pytest
from support import offscreen_rendering_available

from kinbi.data.store import DatasetError
from kinbi.robots.rig import BimanualRig
from kinbi.sim import render, timing
from kinbi.sim.render import OffscreenRenderer, default_offscreen_gl
from kinbi.sim.scene import build_scene


def test_one_clock():
    assert timing.CONTROL_DT == timing.SUBSTEPS * timing.PHYSICS_DT == 1 / timing.CONTROL_HZ
    model = build_scene(BimanualRig.make("panda")).compile()
    assert model.opt.timestep == timing.PHYSICS_DT


def test_default_gl_keeps_a_chosen_backend(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "egl")
    default_offscreen_gl()
    assert render.os.environ["MUJOCO_GL"] == "egl"


@pytest.mark.skipif(offscreen_rendering_available() is not None,
                    reason=str(offscreen_rendering_available()))
def test_renderer_follows_a_rebuilt_model():
    xml = "<mujoco><worldbody><camera name='overview' pos='0 0 1'/>{}</worldbody></mujoco>"
    first = mujoco.MjModel.from_xml_string(xml.format(""))
    second = mujoco.MjModel.from_xml_string(xml.format("<geom size='0.1'/>"))
    renderer = OffscreenRenderer(24, 32)
    try:
        for model in (first, second, second):
            data = mujoco.MjData(model)
            mujoco.mj_forward(model, data)
            frame = renderer.render(model, data)
            assert frame.shape == (24, 32, 3) and frame.dtype == np.uint8
    finally:
        renderer.close()


def test_renderer_names_the_fix_in_the_callers_error(monkeypatch):
    def broken(*args):
        raise RuntimeError("no GL context")

    monkeypatch.setattr(mujoco, "Renderer", broken)
    model = mujoco.MjModel.from_xml_string("<mujoco/>")
    with pytest.raises(DatasetError, match="no GL context.*MUJOCO_GL=osmesa"):
        OffscreenRenderer(8, 8, error=DatasetError).render(model, mujoco.MjData(model))
