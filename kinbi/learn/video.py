"""Episode videos: MuJoCo's offscreen renderer into an mp4 (imageio with imageio-ffmpeg).

:class:`EpisodeVideo` renders the scene's ``overview`` camera (both arms, the table and the
task objects) once after ``reset`` and once after every control step, so an episode of
``n`` steps gives ``n + 1`` frames, played at the control rate (20 frames/s: real time).
Frames are streamed to ffmpeg (an episode is never held in memory) under a temporary name
that the atomic writer (:class:`kinbi.outputs.StagedFile`) flushes and renames at the end;
a failed episode leaves no partial file. A write that fails (a
full disk: ffmpeg stops and its pipe breaks, or it finishes a file cut short, which
:func:`kinbi.outputs.check_mp4` finds) raises :class:`VideoWriteError` with one line saying
why, the partial file removed; ffmpeg itself prints nothing.

On a machine without a display MuJoCo renders through OSMesa (``MUJOCO_GL=osmesa``, set
before ``mujoco`` is imported); :func:`kinbi.sim.render.default_offscreen_gl` chooses it when
nothing else is configured, and the ``kinbi`` command calls it first.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from kinbi.errors import ConfigError, KinbiError
from kinbi.sim.render import CAMERA, OffscreenRenderer

if TYPE_CHECKING:
    from imageio.core.format import Format

DEFAULT_SIZE = (640, 480)
"""Frame width and height [px]."""

PART_SUFFIX = ".part.mp4"
"""The ending of a video's temporary while it is written (ffmpeg reads the container from
the name)."""


class VideoWriteError(KinbiError):
    """The mp4 could not be written (a full disk, ffmpeg stopped); nothing is left of it."""


def write_failure_reason(exc: OSError, directory: Path) -> str:
    """Why a video write failed, on one line. ffmpeg, silenced, only breaks its pipe
    (EPIPE) when it cannot write; then the free space of ``directory`` says whether the
    disk was full."""
    import errno

    from kinbi.outputs import disk_nearly_full, errno_of, os_reason

    if errno_of(exc) == errno.EPIPE:
        if disk_nearly_full(directory):
            return os.strerror(errno.ENOSPC)
        return "the ffmpeg writer stopped (broken pipe)"
    return os_reason(exc)


class EpisodeVideo:
    """An mp4 of one episode of ``env`` (see the module docstring).

    Call :meth:`frame` after ``env.reset`` and after every ``env.step``, then :meth:`close`
    (writes the file) or :meth:`discard`. Creating it checks that rendering and the ffmpeg
    writer work, so a missing library is reported before any rollout.
    """

    def __init__(self, path: str | Path, env, fps: float, size: tuple[int, int] = DEFAULT_SIZE,
                 camera: str = CAMERA):
        self.path = Path(path)
        if self.path.suffix.lower() != ".mp4":
            raise ConfigError(f"--video {self.path}: give an .mp4 file name")
        width, height = (int(v) for v in size)
        if width < 16 or height < 16 or width % 2 or height % 2:
            raise ConfigError(f"video size {width}x{height}: width and height must be even "
                              "and >= 16 (H.264)")
        self.size, self.camera, self.fps = (width, height), camera, float(fps)
        cameras = [env.model.camera(i).name for i in range(env.model.ncam)]
        if camera not in cameras:
            from kinbi.errors import UnknownNameError

            raise UnknownNameError("camera", camera, cameras)
        try:
            import imageio.v2 as imageio
            import imageio_ffmpeg  # noqa: F401  (the writer's ffmpeg binary)
        except ImportError:
            raise ConfigError("--video needs imageio-ffmpeg (pip install imageio-ffmpeg)") \
                from None
        self._renderer = OffscreenRenderer(height, width, camera, ConfigError,
                                           "--video: offscreen rendering")
        self._renderer.ensure(env.model)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # the atomic writer's unique temporary beside it, ending in .part.mp4 (ffmpeg takes
        # the container from the suffix): no user's file of any name is touched, two
        # recordings never share one
        from kinbi.outputs import StagedFile

        self._staged = StagedFile(self.path, suffix=PART_SUFFIX)
        self._tmp = self._staged.tmp
        self._writer: Format.Writer | None = imageio.get_writer(
            self._tmp, format="FFMPEG", mode="I", fps=self.fps, codec="libx264",
            macro_block_size=1, ffmpeg_log_level="quiet")
        self.frames = 0

    def frame(self, env) -> None:
        """Render the current state of ``env`` and append it; a failed write discards the
        video and raises :class:`VideoWriteError`."""
        if self._writer is None:
            raise ConfigError(f"--video {self.path}: frame() after close() or discard()")
        image = self._renderer.render(env.model, env.data)
        try:
            self._writer.append_data(image)
        except OSError as exc:
            self._fail(exc)
        self.frames += 1

    def _fail(self, exc: OSError):
        reason = write_failure_reason(exc, self.path.parent)
        try:
            self.discard()
        except OSError:  # ffmpeg already gone: closing its pipe fails the same way
            self._staged.discard()
        raise VideoWriteError(f"--video {self.path}: not written ({reason})") from None

    def _release(self) -> None:
        self._renderer.close()
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.close()

    def close(self) -> Path:
        """Finish the file; returns its path (a failed write: :class:`VideoWriteError`)."""
        from kinbi.outputs import check_mp4

        try:
            self._release()
            check_mp4(self._tmp, self.frames)  # ffmpeg may have cut it short silently
            self._staged.commit()
        except OSError as exc:
            self._fail(exc)
        return self.path

    def discard(self) -> None:
        """Stop without writing (e.g. after an error)."""
        self._release()
        self._staged.discard()
