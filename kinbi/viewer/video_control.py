"""The viewer's *Record MP4* button: one recording at a time, its status line, its download.

A recording starts at the current state (:meth:`VideoControl.start`), takes one frame per
control step (:meth:`VideoControl.add`) and stops at the next click or the episode's end
(:meth:`VideoControl.stop`): a background thread then waits for
:class:`~kinbi.viewer.video.VideoRecorder` to finish the file, sets the status line and
offers the file to the browsers (below 50 MB), so the control loop never waits for ffmpeg.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from kinbi.errors import KinbiError
from kinbi.tasks.base import BimanualTask

if TYPE_CHECKING:
    from kinbi.viewer.video import VideoRecorder

MAX_DOWNLOAD = 50e6
"""Largest MP4 [bytes] offered to the browsers as a download."""


class VideoControl:
    """Records the viewed episode to ``video_dir`` (see the module docstring).

    Attributes:
        recorder: the :class:`~kinbi.viewer.video.VideoRecorder` of the recording in
            progress, or None.
        note: the status line (Markdown) the panel shows.
    """

    def __init__(self, video_dir: Path, notify: Callable[[str, str], None],
                 send_file: Callable[[str, bytes], None]) -> None:
        self.video_dir = Path(video_dir)
        self.notify, self.send_file = notify, send_file
        self.recorder: VideoRecorder | None = None
        self.note = f"MP4 files go to `{self.video_dir}/`"

    @property
    def active(self) -> bool:
        return self.recorder is not None

    def start(self, env: BimanualTask, name: str) -> None:
        """Record from the current state of ``env`` to ``<video_dir>/<name>-<time>.mp4``."""
        from kinbi.viewer.video import VideoRecorder

        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.recorder = VideoRecorder(self.video_dir / f"{name}-{stamp}.mp4")
        self.recorder.add(env.model, env.data)
        self.note = f"Recording `{self.recorder.path}` …"

    def add(self, env: BimanualTask) -> None:
        """The state after a control step, as the next frame (nothing if not recording)."""
        if self.recorder is not None:
            self.recorder.add(env.model, env.data)

    def stop(self) -> None:
        """Stop recording; the file is finished in a background thread."""
        video, self.recorder = self.recorder, None
        if video is None:
            return
        self.note = f"Writing `{video.path}` ({video.frames} frames) …"

        def finish() -> None:
            try:
                path = video.close()
            except KinbiError as exc:
                self.note = f"MP4 failed: {exc}"
                return
            self.note = f"Wrote `{path}` ({video.frames} frames)"
            self.notify("MP4 written", str(path))
            if path.stat().st_size < MAX_DOWNLOAD:
                self.send_file(path.name, path.read_bytes())

        threading.Thread(target=finish, name="kinbi-video-close", daemon=True).start()

    def close(self, timeout: float = 30.0) -> None:
        """Finish a recording in progress here, waiting up to ``timeout`` seconds."""
        video, self.recorder = self.recorder, None
        if video is not None:
            video.close(timeout=timeout)
