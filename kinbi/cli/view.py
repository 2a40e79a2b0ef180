"""``kinbi view``: the browser viewer."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from kinbi.errors import KinbiError


@dataclass(frozen=True)
class View:
    """Browser viewer (viser): live scene, targets, waypoints, predicted chunks, teleop."""

    task: str | None = None
    """task to show (default: the checkpoint's or dataset's)"""
    expert: bool = False
    """drive the episode with the waypoint expert (the default source)"""
    checkpoint: Path | None = None
    """drive it with a trained policy"""
    dataset: Path | None = None
    """play back a stored demo (scrub through it in the GUI)"""
    episode: int = 0
    """dataset episode index"""
    teleop: bool = False
    """drive it yourself: a gizmo per end-effector; demos are recorded to --out"""
    out: Path | None = None
    """dataset that teleoperated demos are appended to (default data/teleop-TASK.hdf5)"""
    seed: int = 0
    backend: str | None = None
    """osc or ik (default: the checkpoint's or dataset's, else osc)"""
    arm: str = "panda"
    host: str = "127.0.0.1"
    """interface to listen on; other machines can connect only with an explicit --host and
    --expose"""
    expose: bool = False
    """allow a --host beyond loopback (anyone who reaches it can drive the episode and
    write videos and teleoperated demos on this machine)"""
    port: int = 8080
    speed: float = 1.0
    """simulated seconds per wall second (inf: as fast as possible)"""
    update_rate: float = 40.0
    """scene updates pushed to the browser per second [Hz]"""
    video_dir: Path = Path("videos")
    stats: Path | None = None
    """write live figures (update rate, real-time factor, memory, scene nodes) as JSON"""
    shadows: bool = True
    """shadows in the browser (--no-shadows: faster software rendering)"""
    screenshot: Path | None = None
    """save a headless-Chromium screenshot at step --screenshot-step as PNG and exit"""
    screenshot_step: int = 60
    overwrite: bool = False
    """replace an existing --stats / --screenshot file instead of refusing it"""
    device: str = "cpu"
    """where a --checkpoint's policy runs: auto (CUDA when available), cpu, cuda, cuda:N,
    mps"""

    def run(self) -> int:
        import ipaddress
        import signal

        from kinbi.sim.render import default_offscreen_gl as ensure_offscreen_gl

        try:
            loopback = self.host == "localhost" or ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            loopback = False
        if not loopback and not self.expose:
            raise KinbiError(f"--host {self.host} serves the viewer beyond this machine, with "
                             "its recording and teleoperation controls; add --expose to "
                             "mean it")
        token = None
        if not loopback:  # MP4 recording (and --teleop) write here: a token in the URL
            from kinbi.viewer.server import new_token

            token = new_token()
            print(f"kinbi view: warning: listening on {self.host}: whoever has the URL with "
                  "its token can drive episodes and write files here", file=sys.stderr)
        ensure_offscreen_gl()  # before mujoco is imported: MP4 recording renders offscreen
        from kinbi.viewer.app import Viewer, ViewerConfig

        # a --dataset can go with another source (then it is one choice of the GUI's)
        chosen = [n for n, on in (("--expert", self.expert), ("--teleop", self.teleop),
                                  ("--checkpoint", self.checkpoint is not None)) if on]
        if len(chosen) > 1:
            raise KinbiError(f"choose one source: {' or '.join(chosen)}")
        source = ("teleop" if self.teleop else "expert" if self.expert
                  else "policy" if self.checkpoint else "dataset" if self.dataset else "expert")
        viewer = Viewer(ViewerConfig(
            task=self.task, source=source, checkpoint=self.checkpoint, dataset=self.dataset,
            episode=self.episode, seed=self.seed, backend=self.backend, arm=self.arm,
            host=self.host, port=self.port, token=token, speed=self.speed,
            update_rate=self.update_rate,
            teleop_out=self.out, video_dir=self.video_dir, stats=self.stats,
            shadows=self.shadows, device=self.device))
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
        signal.signal(signal.SIGTERM, lambda *_: viewer.stop())
        from kinbi.viewer.server import viewer_url

        print(f"kinbi view: {viewer.task} ({viewer.source.kind}, {viewer.backend}) at "
              f"{viewer_url(self.host, self.port, token)}  (Ctrl-C stops)", flush=True)
        viewer.serve()
        return 0
