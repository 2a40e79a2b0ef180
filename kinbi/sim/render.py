"""Offscreen rendering: the OSMesa default and one renderer that follows a rebuilt model.

On a machine without a display MuJoCo renders through OSMesa (``MUJOCO_GL=osmesa``), which
must be chosen before ``mujoco`` is imported: :func:`default_offscreen_gl` does so when no
GL backend is configured, there is no display and OSMesa is installed (the ``kinbi``
command and the demos call it first). :class:`OffscreenRenderer` renders a scene camera of
whatever model it is given, building MuJoCo's renderer again when a task rebuilds its model
(new geometry), and reports a missing OpenGL with the fix.
"""

from __future__ import annotations

import ctypes.util
import os
import sys
from typing import TYPE_CHECKING

import numpy as np

from kinbi.errors import ConfigError, KinbiError

if TYPE_CHECKING:
    import mujoco

CAMERA = "overview"
"""The camera every kinbi scene has (both arms, the table and the task objects)."""

NO_GL_FIX = "on a machine without a display install libosmesa6 and set MUJOCO_GL=osmesa"


def default_offscreen_gl() -> None:
    """``MUJOCO_GL=osmesa`` when no GL backend is chosen, there is no display and OSMesa is
    installed (before ``mujoco`` is imported; afterwards it would have no effect)."""
    if "MUJOCO_GL" in os.environ or "mujoco" in sys.modules:
        return
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return
    if ctypes.util.find_library("OSMesa"):
        os.environ["MUJOCO_GL"] = "osmesa"


class OffscreenRenderer:
    """RGB frames (height, width, 3) uint8 of ``camera``, from MuJoCo's offscreen renderer.

    The renderer is built on the first :meth:`render` of a model (growing the model's
    offscreen buffer to the frame size if needed) and rebuilt when a different model comes;
    a failure to build it raises ``error`` (a :class:`KinbiError` type) with ``what``, the
    cause and the fix.
    """

    def __init__(self, height: int, width: int, camera: str = CAMERA,
                 error: type[KinbiError] = ConfigError, what: str = "offscreen rendering"):
        self.height, self.width, self.camera = int(height), int(width), camera
        self._error, self._what = error, what
        self._renderer: mujoco.Renderer | None = None
        self._model: mujoco.MjModel | None = None

    def ensure(self, model: mujoco.MjModel) -> None:
        """Have a renderer for ``model`` (built now if the model is new)."""
        import mujoco

        if self._model is model:
            return
        self.close()
        vis = model.vis.global_
        if vis.offwidth < self.width or vis.offheight < self.height:
            vis.offwidth = max(vis.offwidth, self.width)
            vis.offheight = max(vis.offheight, self.height)
        try:
            self._renderer = mujoco.Renderer(model, self.height, self.width)
        except Exception as exc:  # no OpenGL: name the fix
            raise self._error(f"{self._what} is unavailable ({exc}); {NO_GL_FIX}") from None
        self._model = model

    def render(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
        """The frame of ``data``'s current state (its kinematics computed), (H, W, 3)."""
        self.ensure(model)
        assert self._renderer is not None
        self._renderer.update_scene(data, camera=self.camera)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = None
        self._model = None
