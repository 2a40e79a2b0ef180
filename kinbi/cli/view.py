"""``kinbi view``: the browser viewer."""

from __future__ import annotations

import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kinbi.cli.base import Terminated
from kinbi.cli.flags import build, flags_of
from kinbi.errors import KinbiError
from kinbi.viewer.app import Viewer, ViewerConfig  # (main set OSMesa up before mujoco)

VIEWER_FLAGS: Any = flags_of(  # Any to mypy: its fields are made at run time
    ViewerConfig, rename={"teleop_out": "out"}, exclude=("source", "token", "auto_advance"),
    help={"task": "task to show (default: the checkpoint's or dataset's)",
          "checkpoint": "drive the episode with a trained policy",
          "dataset": "play back a stored demo (scrub through it in the GUI)",
          "speed": "simulated seconds per wall second (inf: as fast as possible)",
          "host": "interface to listen on; other machines can connect only with an explicit "
                  "--host and --expose"})
"""ViewerConfig's flags; ``teleop_out`` is ``--out``, the source comes from the flags that
choose it, the token from ``--host``."""


@dataclass(frozen=True)
class View(VIEWER_FLAGS):
    """Browser viewer (viser): live scene, targets, waypoints, predicted chunks, teleop."""

    expert: bool = False
    """drive the episode with the waypoint expert (the default source)"""
    teleop: bool = False
    """drive it yourself: a gizmo per end-effector; demos are recorded to --out"""
    expose: bool = False
    """allow a --host beyond loopback (anyone who reaches it can drive the episode and
    write videos and teleoperated demos on this machine)"""
    screenshot: Path | None = None
    """save a headless-Chromium screenshot at step --screenshot-step as PNG and exit"""
    screenshot_step: int = 60
    overwrite: bool = False
    """replace an existing --stats / --screenshot file instead of refusing it"""

    def _check_where_it_writes(self) -> None:
        """Before serving: ``--video-dir`` a directory that can be made and written, and a
        ``--teleop`` ``--out`` that is absent or a kinbi dataset to append to (found when
        used, a bad one would lose the recording)."""
        from kinbi.outputs import OutputError, os_reason

        video = Path(self.video_dir)
        if video.exists() and not video.is_dir():
            raise OutputError(f"{video}: --video-dir exists and is not a directory")
        existing = next(p for p in (video, *video.parents) if p.exists())
        try:  # what creating it would need, without creating it
            os.rmdir(tempfile.mkdtemp(prefix=".kinbi-write-test-", dir=existing))
        except OSError as exc:
            raise OutputError(f"{video}: --video-dir cannot be created or written "
                              f"({existing}: {os_reason(exc)})") from None
        if self.teleop and self.out is not None and Path(self.out).exists():
            from kinbi.data.store import reading

            if Path(self.out).is_dir():
                raise OutputError(f"{self.out}: --out is a directory, not a dataset file")
            with reading(self.out):  # a damaged or foreign file: its one-line error now
                pass

    def run(self) -> int:
        import ipaddress
        import signal

        try:
            loopback = self.host == "localhost" or ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            loopback = False
        if not loopback and not self.expose:
            raise KinbiError(f"--host {self.host} serves the viewer beyond this machine, with "
                             "its recording and teleoperation controls; add --expose to "
                             "mean it")
        self._check_where_it_writes()
        token = None
        if not loopback:  # MP4 recording (and --teleop) write here: a token in the URL
            from kinbi.viewer.server import new_token

            token = new_token()
        # a --dataset can go with another source (then it is one choice of the GUI's)
        chosen = [n for n, on in (("--expert", self.expert), ("--teleop", self.teleop),
                                  ("--checkpoint", self.checkpoint is not None)) if on]
        if len(chosen) > 1:
            raise KinbiError(f"choose one source: {' or '.join(chosen)}")
        source = ("teleop" if self.teleop else "expert" if self.expert
                  else "policy" if self.checkpoint else "dataset" if self.dataset else "expert")
        viewer = Viewer(build(self, ViewerConfig, source=source, token=token))
        if token is not None:  # once the port is bound (a bad --host is its one-line error)
            print(f"kinbi view: warning: listening on {self.host}: whoever has the URL with "
                  "its token can drive episodes and write files here", file=sys.stderr)
        if self.screenshot is not None:
            from kinbi.viewer.snapshot import take_screenshot

            try:
                std = take_screenshot(viewer, self.screenshot, self.screenshot_step)
            except KeyboardInterrupt:
                return 0
            finally:
                viewer.close()
            print(f"{self.screenshot}: screenshot (canvas grey-level std {std:.1f})")
            return 0
        terminated = []

        def on_sigterm(*_) -> None:  # stop the loop; the port is freed, then exit 143
            terminated.append(True)
            viewer.stop()
        signal.signal(signal.SIGTERM, on_sigterm)
        from kinbi.viewer.server import viewer_url

        print(f"kinbi view: {viewer.task} ({viewer.source.kind}, {viewer.backend}) at "
              f"{viewer_url(self.host, self.port, token)}  (Ctrl-C stops)", flush=True)
        if viewer.serve():  # Ctrl-C, once the server is closed: the CLI's 130
            raise KeyboardInterrupt
        if terminated:
            raise Terminated()
        return 0
