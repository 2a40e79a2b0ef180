"""Viewer: one task environment, one source driving it, mirrored live to a browser.

The control loop (:meth:`Viewer.run`, the calling thread; paced by
:mod:`kinbi.viewer.pacing`) owns the environment. It steps the episode on a wall-clock
schedule (one 20 Hz control step every ``0.05 / speed`` seconds, or back to back at ``max``
speed) and, independently, pushes the scene to the browser ``update_rate`` times per
second: the body poses of the last two control steps are interpolated to the push time
(:mod:`kinbi.viewer.keyframes`), so motion is smooth at any update rate while each push
costs one batch of pose messages. The panel (:mod:`kinbi.viewer.gui`) redraws from a
:class:`~kinbi.viewer.interface.PanelState` at each push and sends commands
(:class:`~kinbi.viewer.interface.Command`) from viser's threads; they are queued and run by
the loop between steps (:meth:`Viewer.submit_command`). Teleoperation and MP4 recording are
:mod:`kinbi.viewer.teleop_control` and :mod:`kinbi.viewer.video_control`; each source
draws its own overlays (:meth:`~kinbi.viewer.sources.Source.draw`).

Bad input fails before the server starts (:func:`kinbi.viewer.config.resolve`).
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from kinbi.errors import ConfigError, KinbiError, UnknownNameError
from kinbi.ik.tracker import BACKENDS
from kinbi.outputs import write_text_atomic
from kinbi.sim.timing import CONTROL_DT
from kinbi.tasks import list_tasks, make_task
from kinbi.tasks.base import BimanualTask
from kinbi.viewer import pacing, readout
from kinbi.viewer.config import ViewerConfig, resolve
from kinbi.viewer.interface import Command, PanelState
from kinbi.viewer.keyframes import Keyframes
from kinbi.viewer.mirror import SceneMirror
from kinbi.viewer.server import start_server
from kinbi.viewer.sources import ExpertSource, Outcome, Source, TeleopSource
from kinbi.viewer.stats import RateMeter

if TYPE_CHECKING:
    from viser._gui_api import LiteralColor  # the colour names viser's notifications take

    from kinbi.data.records import EpisodeRecord
    from kinbi.viewer.teleop import Gizmos, TeleopRecorder
    from kinbi.viewer.video import VideoRecorder

__all__ = ["CAMERA_LOOK_AT", "CAMERA_POSITION", "Viewer", "ViewerConfig"]

CAMERA_POSITION = (0.85, -0.78, 0.68)
CAMERA_LOOK_AT = (0.0, 0.0, 0.12)
"""Initial browser camera [m], world frame (the rig stands around the origin)."""


class Viewer:
    """A live browser view of one episode at a time (see the module docstring).

    Attributes:
        env: the environment being shown.
        source: the active source; ``sources`` maps each available kind to its source.
        server: the ``viser.ViserServer``.
        mirror, overlays, panel: the scene mirror, overlay nodes and GUI panel.
        teleop, mp4: the teleoperation and MP4 controllers (``gizmos``, ``recorder``,
            ``video``: theirs).
        playing: whether the loop steps the episode.
        done: the episode has ended; ``outcome`` says how.
    """

    def __init__(self, config: ViewerConfig):
        self.config = config
        first = resolve(config)  # everything that can fail on bad input, before the server
        self.policy, self.dataset = first.policy, first.dataset
        self.task, self.backend, self.arm, self.seed = (first.task, first.backend, first.arm,
                                                        first.seed)
        self.speed = config.speed
        self.video_dir = Path(config.video_dir)
        self.teleop_path = first.teleop_path
        self._envs: dict[tuple, BimanualTask] = {}
        self.sources: dict[str, Source] = {"expert": ExpertSource()}
        if self.policy is not None:
            self.sources["policy"] = self.policy
        if self.dataset is not None:
            self.sources["dataset"] = self.dataset
        self.sources["teleop"] = TeleopSource(lambda: self.teleop.targets())
        self.source = self.sources[config.source]
        self.auto_advance = config.auto_advance and not self.source.teleoperated
        self.env = self._env_for(self.source)

        # ---- the server and what it shows
        from kinbi.viewer.gui import Panel
        from kinbi.viewer.overlays import Overlays, banner_html
        from kinbi.viewer.teleop_control import TeleopControl
        from kinbi.viewer.video_control import VideoControl

        self.server = start_server(config.host, config.port, token=config.token)
        try:
            self.server.scene.set_up_direction("+z")
            self.server.scene.configure_default_lights(cast_shadow=config.shadows)
            self.server.initial_camera.position = CAMERA_POSITION
            self.server.initial_camera.look_at = CAMERA_LOOK_AT
            self.mirror = SceneMirror(self.server)
            self.overlays = Overlays(self.server)
            self.teleop = TeleopControl(self.server, self.teleop_path, self.notify)
            self.mp4 = VideoControl(self.video_dir, self.notify, self.server.send_file_download)
            self.playing = True
            self.done = False
            self.outcome: Outcome | None = None
            self._commands: queue.Queue = queue.Queue()
            self._stop = threading.Event()
            self.keyframes = Keyframes()
            self._dirty = True
            self.status = "paused"
            self._banner_html = banner_html("paused", "starting")
            self._stats_text = ""
            self._settings = 0
            self.done_at = 0.0
            self.episodes = 0
            self.steps = 0
            self.updates = RateMeter()
            self.sim = RateMeter()
            self.active = RateMeter()  # wall seconds spent playing (not paused, not ended)
            self.step_seconds = RateMeter()
            self._status_note = ""
            self.panel = Panel(self.server, self.panel_state(), self.submit_command)
            self.reset()
        except BaseException:
            self.server.stop()
            raise

    # ------------------------------------------------- the controllers' parts
    @property
    def gizmos(self) -> Gizmos:
        """The teleoperation gizmos (:class:`~kinbi.viewer.teleop.Gizmos`)."""
        return self.teleop.gizmos

    @property
    def recorder(self) -> TeleopRecorder:
        """The demo recorder (:class:`~kinbi.viewer.teleop.TeleopRecorder`)."""
        return self.teleop.recorder

    @property
    def video(self) -> VideoRecorder | None:
        """The MP4 recording in progress (:class:`~kinbi.viewer.video.VideoRecorder`) or
        None."""
        return self.mp4.recorder

    # ------------------------------------------------------------ envs
    def _env_for(self, source: Source) -> BimanualTask:
        """The env for ``source`` with the current task, backend and arm (cached)."""
        task, backend, arm = source.env_settings(self.task, self.backend, self.arm)
        key = (task, backend, arm, source.action_mode, source.pose_limits)
        if key not in self._envs:
            self._envs.clear()  # one env at a time: models are large
            self._envs[key] = make_task(task, backend=backend, arm=arm,
                                        action_mode=source.action_mode,
                                        pose_limits=source.pose_limits)
        return self._envs[key]

    # -------------------------------------------------------- commands
    def submit(self, fn: Callable[..., object], *args: object) -> None:
        """Run ``fn(*args)`` on the control loop between two steps (thread-safe)."""
        self._commands.put((fn, args))

    def submit_command(self, command: Command) -> None:
        """Run the panel's ``command`` (a method of this viewer) on the control loop."""
        command.check()
        self.submit(getattr(self, command.name), *command.args)

    def drain(self) -> None:
        """Run the queued commands (a :class:`KinbiError` becomes a notification)."""
        while True:
            try:
                fn, args = self._commands.get_nowait()
            except queue.Empty:
                return
            try:
                fn(*args)
            except KinbiError as exc:
                self.notify("Cannot do that", str(exc), color="red")

    def notify(self, title: str, body: str, color: LiteralColor | None = None) -> None:
        """A notification in every connected browser (and the status line)."""
        self._status_note = f"{title}: {body}"
        for client in self.server.get_clients().values():
            client.add_notification(title, body, auto_close_seconds=8.0, color=color)

    def _settings_changed(self) -> None:
        """The loop changed a setting itself: the panel shows all of them anew."""
        self._settings += 1

    # ------------------------------------------------------------ episodes
    def reset(self, seed: int | None = None) -> None:
        """Start episode ``seed`` (default: the current seed) from its initial state."""
        if seed is not None:
            self.seed = int(seed)
        self.teleop.discard_on_reset()
        self.mp4.stop()
        self.source.start(self.env, self.seed)
        self.done, self.outcome = False, None
        self.episodes += 1
        self.teleop.started(self.env, self.source)
        self._state_changed(jump=True)
        self._settings_changed()

    def advance(self) -> None:
        """The next episode: the next seed, or a dataset's next demo (after the last: the
        first)."""
        if self.source is self.dataset:
            self.set_episode((self.dataset.episode + 1) % self.dataset.episodes)
        else:
            self.reset(self.seed + 1)

    def toggle_play(self) -> None:
        self.playing = not self.playing
        self.keyframes.hold()  # no interpolation across a pause
        self._dirty = True
        self._settings_changed()

    def set_playing(self, playing: bool) -> None:
        if playing != self.playing:
            self.toggle_play()

    def step_once(self) -> None:
        """One control step (pauses the loop first)."""
        self.set_playing(False)
        self.step()

    def set_speed(self, speed: float) -> None:
        if not speed > 0:
            raise ConfigError(f"speed must be > 0, got {speed}")
        self.speed = speed
        self._settings_changed()

    def set_auto_advance(self, on: bool) -> None:
        self.auto_advance = bool(on)

    def _check_free(self, setting: str) -> None:
        if setting in self.source.fixed:
            raise ConfigError(self.source.fixed[setting])

    def set_task(self, task: str) -> None:
        if task not in list_tasks():
            raise UnknownNameError("task", task, list_tasks())
        self._check_free("task")
        self.task = task
        self.env = self._env_for(self.source)
        self.reset()

    def set_backend(self, backend: str) -> None:
        if backend not in BACKENDS:
            raise UnknownNameError("tracker backend", backend, BACKENDS)
        self._check_free("backend")
        self.backend = backend
        self.env = self._env_for(self.source)
        self.reset()

    def set_source(self, kind: str) -> None:
        if kind not in self.sources:
            raise UnknownNameError("source", kind, self.sources)
        self.source = self.sources[kind]
        self.env = self._env_for(self.source)
        if self.source is self.dataset:
            assert self.dataset.task is not None  # resolve() refused a dataset of no known task
            self.task, self.seed = self.dataset.task, self.dataset.seed
            self.backend = self.dataset.env_args["backend"]
        self.auto_advance = self.config.auto_advance and not self.source.teleoperated
        self.reset()

    def set_overlay(self, layer: str, visible: bool) -> None:
        """Show or hide one overlay layer (``tcp``, ``targets``, ``waypoints``, ``chunk``)."""
        self.overlays.set_visible(layer, bool(visible))

    # ---------------------------------------------------- dataset playback
    def set_episode(self, episode: int) -> None:
        """Show dataset episode ``episode`` from its first frame."""
        if self.dataset is None:
            raise ConfigError("no --dataset was given")
        self.dataset.load(episode)
        if self.source is self.dataset:
            self.seed = self.dataset.seed
            self.reset()

    def seek(self, frame: int) -> None:
        """Show frame ``frame`` of the dataset episode (the time scrubber)."""
        if self.source is not self.dataset:
            return
        self.dataset.seek(self.env, frame)
        self.done = self.dataset.frame >= self.dataset.length
        self._state_changed(jump=True)

    # ------------------------------------------------------ teleoperation
    def set_gripper(self, side: str, command: float) -> None:
        self.teleop.set_gripper(side, command)

    def snap_gizmos(self) -> None:
        self.teleop.snap(self.env)

    def start_recording(self) -> None:
        """Reset to the first seed >= the current one that the demo dataset does not hold,
        and record every step from there."""
        if not self.source.teleoperated:
            self.set_source(TeleopSource.kind)
        seed = self.recorder.free_seed(self.seed)
        self.reset(seed)
        self.teleop.begin(self.env, seed)
        self.set_playing(True)
        self._settings_changed()

    def save_recording(self) -> EpisodeRecord:
        """Append the recorded demo to the teleop dataset; returns the EpisodeRecord."""
        record = self.teleop.save(self.env, self.task)
        self._settings_changed()
        return record

    def discard_recording(self) -> None:
        self.teleop.discard()
        self._settings_changed()

    # --------------------------------------------------------------- video
    def toggle_video(self) -> None:
        """Start recording the episode to MP4, or stop and write the file."""
        if self.mp4.active:
            self.mp4.stop()
        else:
            self.mp4.start(self.env, f"{self.task}-seed{self.seed}")
        self._settings_changed()

    # ----------------------------------------------------------- stepping
    def step(self) -> Outcome | None:
        """One control step of the episode (no pacing); None if it had ended."""
        if self.done:
            return None
        start = time.perf_counter()
        env = self.env
        recording = self.teleop.records(self.source)
        if recording:
            self.teleop.before(env)
        outcome = self.source.step(env)
        if outcome.stepped:
            self.steps += 1
            if recording:  # records() only while the teleop source drives: its step's action
                source = self.source
                assert isinstance(source, TeleopSource) and source.last_action is not None
                self.teleop.after(env, source.last_action, outcome.success)
            self.mp4.add(env)
            self.sim.add(CONTROL_DT)
            self._state_changed(jump=False)
        self.step_seconds.add(time.perf_counter() - start)
        if outcome.done:
            self.done, self.outcome = True, outcome
            self.done_at = time.perf_counter()
            self.mp4.stop()
            if recording:
                self.teleop.ended(outcome)
            self._dirty = True
        return outcome

    def _state_changed(self, jump: bool) -> None:
        """After a step or a jump (reset, seek): new keyframe; overlays and banner follow
        at the next push."""
        if self.mirror.model is not self.env.model:  # first call, or the scene was rebuilt
            self.mirror.build(self.env.model)
            jump = True
        self.keyframes.capture(self.mirror, self.env, jump)
        self._dirty = True

    def _show_overlays(self) -> None:
        self.source.draw(self.overlays, self.env, self.episodes)
        self._banner()
        self._dirty = False

    def _banner(self) -> None:
        from kinbi.viewer.overlays import banner_html

        status, text = readout.banner(self)
        html = banner_html(status, text)
        if html != self._banner_html:
            self._banner_html = html
            step = f"step {self.env.steps}/{self.env.horizon}"
            self.overlays.show_banner(f"{status.upper()} · seed {self.seed} · {step}")
        self.status = status

    # ---------------------------------------------------------- publishing
    def panel_state(self) -> PanelState:
        """What the panel shows now (:func:`kinbi.viewer.readout.panel_state`)."""
        return readout.panel_state(self, self._banner_html, self._stats_text, self._settings)

    def publish(self, now: float | None = None) -> int:
        """Push the scene for wall time ``now``, as one atomic batch: body poses and TCP
        frames interpolated between the last two control steps, and, if a step happened
        since the last push, the overlays (targets, waypoints, predicted chunk) and the
        banner; then the panel. Returns the bodies sent."""
        now = time.perf_counter() if now is None else now
        period = CONTROL_DT / self.speed
        alpha = 1.0 if not self.playing or self.done else self.keyframes.alpha(now, period)
        bodies, tcp = self.keyframes.at(alpha)
        with self.server.atomic():
            sent = self.mirror.show(bodies)
            self.overlays.show_tcp(tcp.position, tcp.wxyz)
            if self._dirty:
                self._show_overlays()
            self.panel.redraw(self.panel_state())
        self.updates.add(1.0, now)
        return sent

    # ----------------------------------------------------------------- loop
    def run(self, duration: float | None = None, stop: threading.Event | None = None) -> None:
        """The control loop (:func:`kinbi.viewer.pacing.run`): steps on the wall-clock
        schedule, pushes ``update_rate`` times a second, runs queued GUI commands; until
        ``stop`` is set, ``duration`` wall seconds pass, or :meth:`stop` is called."""
        pacing.run(self, self.config.update_rate, (stop or self._stop, self._stop), duration)

    def stop(self) -> None:
        """Ask :meth:`run` to return (thread-safe)."""
        self._stop.set()

    def serve(self) -> bool:
        """:meth:`run` until Ctrl-C or :meth:`stop`, then :meth:`close` (the port is free);
        returns whether a Ctrl-C ended it (the CLI then exits 130)."""
        try:
            self.run()
        except KeyboardInterrupt:
            return True
        finally:
            self.close()
        return False

    def close(self) -> None:
        """Stop the loop, finish a video, stop the server (its port is free afterwards)."""
        self._stop.set()
        self.mp4.close(timeout=30.0)
        self.server.stop()

    # ---------------------------------------------------------------- stats
    def stats(self, now: float | None = None) -> dict:
        """Live figures (see :class:`ViewerConfig`'s ``stats``; :mod:`kinbi.viewer.readout`)."""
        return readout.live_stats(self, now)

    def real_time_factor(self, now: float | None = None) -> float:
        """Simulated seconds per wall second while the episode plays (recent window)."""
        return readout.real_time_factor(self, now)

    def write_stats(self, now: float) -> None:
        """The panel's stats line (shown at the next push) and the ``--stats`` file."""
        s = self.stats(now)
        self._stats_text = readout.stats_line(s, self.playing and not self.done,
                                              self._status_note)
        if self.config.stats is not None:
            write_text_atomic(Path(self.config.stats), json.dumps(s, indent=1))
