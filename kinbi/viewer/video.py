"""Recording the viewed episode to MP4 with MuJoCo's offscreen renderer.

The control loop only copies the kinematic state of each control step (``qpos``, mocap
poses: a few hundred floats) into a queue; a writer thread restores it into its own
``MjData``, renders it with ``mujoco.Renderer`` from the scene's ``overview`` camera and
appends the frame to an H.264 MP4 through imageio (imageio-ffmpeg), one frame per control
step (20 fps: the video plays at real time). Rendering therefore never slows the control
loop; on CPU-only machines MuJoCo renders through OSMesa
(:func:`kinbi.sim.render.default_offscreen_gl`).
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from kinbi.errors import KinbiError
from kinbi.sim.render import OffscreenRenderer

if TYPE_CHECKING:
    import mujoco

FPS = 20
"""Frames per second of a recording: one per 20 Hz control step (real time)."""


class VideoError(KinbiError):
    """An MP4 cannot be recorded here (no offscreen OpenGL, no ffmpeg)."""


_Frame = tuple["mujoco.MjModel", np.ndarray, np.ndarray, np.ndarray]
"""One queued frame: the model and the state's ``qpos``, ``mocap_pos``, ``mocap_quat``."""


class VideoRecorder:
    """Writes the frames of one recording to ``path`` from a background thread.

    Attributes:
        path: the MP4 file.
        frames: frames queued so far.
        error: the error that stopped the writer thread, if any (or, for a file cut short,
            the OS's reason as one line).
    """

    def __init__(self, path: Path, height: int = 480, width: int = 640,
                 camera: str = "overview") -> None:
        self.path = Path(path)
        self.height, self.width, self.camera = height, width, camera
        self.frames = 0
        self.error: Exception | str | None = None
        self._queue: queue.Queue[_Frame | None] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="kinbi-video", daemon=True)
        self._started = False

    def add(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Queue the current state of ``data`` (of ``model``) as the next frame."""
        if self.error is not None:
            raise VideoError(f"{self.path}: recording failed ({self.error})")
        if not self._started:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._thread.start()
            self._started = True
        self._queue.put((model, data.qpos.copy(), data.mocap_pos.copy(),
                         data.mocap_quat.copy()))
        self.frames += 1

    def close(self, timeout: float | None = None) -> Path:
        """Finish writing (waits for the queued frames); returns the file."""
        if self._started:
            self._queue.put(None)
            self._thread.join(timeout)
            if self.error is None and not self._thread.is_alive():
                from kinbi.outputs import check_mp4, os_reason

                try:  # ffmpeg cuts the file short on a full disk without an error
                    check_mp4(self.path, self.frames)
                except OSError as exc:
                    self.error = os_reason(exc)
                    self.path.unlink(missing_ok=True)
        if self.error is not None:
            raise VideoError(f"{self.path}: recording failed ({self.error})")
        return self.path

    def _run(self) -> None:
        import imageio.v2 as imageio
        import mujoco

        writer = None
        renderer = OffscreenRenderer(self.height, self.width, self.camera, VideoError)
        model_now: mujoco.MjModel | None = None
        data: mujoco.MjData | None = None
        try:
            writer = imageio.get_writer(self.path, fps=FPS, codec="libx264", quality=7,
                                        macro_block_size=16)
            while (item := self._queue.get()) is not None:
                model, qpos, mocap_pos, mocap_quat = item
                if model is not model_now:  # the scene was rebuilt (new geometry)
                    data, model_now = mujoco.MjData(model), model
                assert data is not None  # made for the first frame's model just above
                data.qpos[:] = qpos
                data.mocap_pos[:] = mocap_pos
                data.mocap_quat[:] = mocap_quat
                mujoco.mj_kinematics(model, data)
                mujoco.mj_camlight(model, data)
                writer.append_data(np.asarray(renderer.render(model, data)))
        except Exception as exc:  # reported by add()/close()
            self.error = exc
            while self._queue.get() is not None:  # drain so close() returns
                pass
        finally:
            if writer is not None:
                writer.close()
            renderer.close()
