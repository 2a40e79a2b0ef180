"""Viewer: one task environment, one source driving it, mirrored live to a browser.

The control loop (:meth:`Viewer.run`, the calling thread) owns the environment. It steps
the episode on a wall-clock schedule (one 20 Hz control step every ``0.05 / speed``
seconds, or back to back at ``max`` speed) and, independently, pushes the scene to the
browser ``update_rate`` times per second: the body poses of the last two control steps
are interpolated to the push time (the display trails the simulation by one control step),
so motion is smooth at any update rate while each push costs one batch of pose messages.
GUI events from viser's threads are queued and run by the loop between steps
(:meth:`Viewer.submit`).

Bad input fails before the server starts: an unknown task or backend, a missing or
corrupt checkpoint, a dataset episode out of range (:class:`ConfigError` and the errors
of the modules that load them); a port already in use raises
:class:`~kinbi.viewer.server.PortInUseError`.
"""

from __future__ import annotations

import json
import math
import os
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kinbi.errors import ConfigError, KinbiError, UnknownNameError
from kinbi.ik.tracker import BACKENDS
from kinbi.robots.rig import SIDES
from kinbi.sim.lie import matrix_to_quat
from kinbi.sim.timing import CONTROL_DT
from kinbi.tasks import list_tasks, make_task
from kinbi.tasks.base import BimanualTask
from kinbi.viewer.mirror import BodyPoses, SceneMirror
from kinbi.viewer.server import (
    DEFAULT_HOST,
    DEFAULT_PORT,
    PortInUseError,
    port_is_free,
    start_server,
)
from kinbi.viewer.sources import (
    SOURCES,
    DatasetSource,
    ExpertSource,
    Outcome,
    PolicySource,
    Source,
    TeleopSource,
)
from kinbi.viewer.stats import RateMeter, rss_mb

ADVANCE_AFTER = 1.5
"""Simulated seconds an ended episode stays on screen before the next seed starts (wall
seconds at real time; none at ``max`` speed)."""
STATS_EVERY = 0.5
"""Wall seconds between two writes of the stats file."""
CAMERA_POSITION = (0.85, -0.78, 0.68)
CAMERA_LOOK_AT = (0.0, 0.0, 0.12)
"""Initial browser camera [m], world frame (the rig stands around the origin)."""


@dataclass(frozen=True)
class ViewerConfig:
    """What ``kinbi view`` opens.

    Attributes:
        task: registered task (default: the checkpoint's or dataset's task).
        source: what drives the episode first: ``expert``, ``policy`` (needs
            ``checkpoint``), ``dataset`` (needs ``dataset``) or ``teleop``.
        checkpoint: a policy checkpoint directory (``kinbi train`` output).
        dataset: a dataset file to play back (``kinbi collect`` layout).
        episode: index of the dataset episode shown first (0 … episodes − 1).
        seed: the first episode seed.
        backend: PoseTracker backend (default: the dataset's / checkpoint's, else ``osc``).
        arm: arm type of both arms (a dataset's own arm always wins).
        host, port: where the viser server listens (loopback by default).
        token: websockets must carry ``?token=`` this (None: no check; ``kinbi view``
            sets one beyond loopback, see :mod:`kinbi.viewer.server`).
        speed: simulated seconds per wall second (``math.inf``: as fast as possible).
        update_rate: scene pushes to the browser per wall second [Hz].
        teleop_out: the dataset teleoperated demos are appended to
            (default ``data/teleop-<task>.hdf5``).
        video_dir: where MP4 recordings are written.
        auto_advance: start the next episode when one ends (the next seed, or the
            dataset's next demo; never while teleoperating).
        stats: a JSON file rewritten twice a second with live figures (update rate,
            real-time factor, memory, scene nodes, clients).
        shadows: the browser's lights cast shadows (off: cheaper software rendering).
        device: where the checkpoint's policy runs (``auto``, ``cpu``, ``cuda[:N]``,
            ``mps``).
    """

    task: str | None = None
    source: str = "expert"
    checkpoint: Path | None = None
    dataset: Path | None = None
    episode: int = 0
    seed: int = 0
    backend: str | None = None
    arm: str = "panda"
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    token: str | None = None
    speed: float = 1.0
    update_rate: float = 40.0
    teleop_out: Path | None = None
    video_dir: Path = Path("videos")
    auto_advance: bool = True
    stats: Path | None = None
    shadows: bool = True
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise UnknownNameError("viewer source", self.source, SOURCES)
        if self.backend is not None and self.backend not in BACKENDS:
            raise UnknownNameError("tracker backend", self.backend, BACKENDS)
        if not self.speed > 0:
            raise ConfigError(f"--speed must be > 0 (a multiple of real time), got {self.speed}")
        if not 1.0 <= self.update_rate <= 240.0:
            raise ConfigError(f"--update-rate must be in [1, 240] Hz, got {self.update_rate}")
        if self.seed < 0 or self.episode < 0:
            raise ConfigError("--seed and --episode must be >= 0")
        if not 1 <= self.port <= 65535:
            raise ConfigError(f"--port must be in [1, 65535], got {self.port}")
        if self.source == "policy" and self.checkpoint is None:
            raise ConfigError("the policy source needs --checkpoint DIR")
        if self.source == "dataset" and self.dataset is None:
            raise ConfigError("the dataset source needs --dataset FILE")


class Viewer:
    """A live browser view of one episode at a time (see the module docstring).

    Attributes:
        env: the environment being shown.
        source: the active source; ``sources`` maps each available kind to its source.
        server: the ``viser.ViserServer``.
        mirror, overlays, gizmos, panel: the scene mirror, overlay nodes, teleoperation
            gizmos and GUI panel.
        playing: whether the loop steps the episode.
        done: the episode has ended; ``outcome`` says how.
    """

    def __init__(self, config: ViewerConfig):
        self.config = config
        # ---- everything that can fail on bad input, before the server starts
        if not port_is_free(config.host, config.port):  # again at the bind (start_server)
            raise PortInUseError(config.host, config.port)
        self.policy = PolicySource(config.checkpoint, device=config.device) \
            if config.checkpoint else None
        self.dataset = DatasetSource(config.dataset, config.episode) if config.dataset \
            else None
        task = config.task
        if task is None:
            bound = self.dataset if config.source == "dataset" else self.policy or self.dataset
            task = bound.task if bound is not None else None
        if task is None:
            raise ConfigError("give --task NAME (or a --checkpoint / --dataset that names it)")
        if task not in list_tasks():
            raise UnknownNameError("task", task, list_tasks())
        if self.dataset is not None and self.dataset.task not in list_tasks():
            raise KinbiError(f"{config.dataset}: made with task {self.dataset.task!r}, which "
                             f"kinbi does not know")
        if config.source == "dataset" and config.task not in (None, self.dataset.task):
            raise ConfigError(f"{config.dataset} holds {self.dataset.task!r} demos, not "
                              f"{config.task!r}")
        self.task = task
        default_backend = (self.dataset.env_args["backend"] if config.source == "dataset"
                           else self.policy.bundle.env_args["backend"] if self.policy
                           else "osc")
        self.backend = config.backend or default_backend
        self.arm = config.arm
        self.seed = config.seed
        self.speed = config.speed
        self.auto_advance = config.auto_advance and config.source != "teleop"
        self.video_dir = Path(config.video_dir)
        self.teleop_path = Path(config.teleop_out or f"data/teleop-{task}.hdf5")
        self._envs: dict[tuple, BimanualTask] = {}
        self.sources: dict[str, Source] = {"expert": ExpertSource()}
        if self.policy is not None:
            self.sources["policy"] = self.policy
        if self.dataset is not None:
            self.sources["dataset"] = self.dataset
        self.sources["teleop"] = TeleopSource(self._gizmo_targets)
        self.source = self.sources[config.source]
        if config.source == "dataset":
            self.backend = self.dataset.env_args["backend"]
            self.arm = self.dataset.env_args["arm"]
            self.seed = self.dataset.seed
        self.env = self._env_for(self.source)

        # ---- the server and what it shows
        from kinbi.viewer.gui import Panel
        from kinbi.viewer.overlays import Overlays
        from kinbi.viewer.teleop import Gizmos, TeleopRecorder

        self.server = start_server(config.host, config.port, token=config.token)
        try:
            self.server.scene.set_up_direction("+z")
            self.server.scene.configure_default_lights(cast_shadow=config.shadows)
            self.server.initial_camera.position = CAMERA_POSITION
            self.server.initial_camera.look_at = CAMERA_LOOK_AT
            self.mirror = SceneMirror(self.server)
            self.overlays = Overlays(self.server)
            self.gizmos = Gizmos(self.server)
            self.recorder = TeleopRecorder(self.teleop_path)
            self.video = None
            self.playing = True
            self.done = False
            self.outcome: Outcome | None = None
            self._commands: queue.Queue = queue.Queue()
            self._stop = threading.Event()
            self._prev = self._cur = None
            self._tcp_prev = self._tcp_cur = None
            self._dirty = True
            self.status = "paused"
            self._t_cur = 0.0
            self._done_at = 0.0
            self.episodes = 0
            self.steps = 0
            self.updates = RateMeter()
            self.sim = RateMeter()
            self.active = RateMeter()  # wall seconds spent playing (not paused, not ended)
            self.step_seconds = RateMeter()
            self.panel = Panel(self.server, self)
            self._status_note = ""
            self.reset()
        except BaseException:
            self.server.stop()
            raise

    # ------------------------------------------------------------ envs
    def _env_for(self, source: Source) -> BimanualTask:
        """The env for ``source`` with the current task, backend and arm (cached)."""
        task, backend, arm = self.task, self.backend, self.arm
        if source.kind == "dataset":
            task, backend, arm = (source.task, source.env_args["backend"],
                                  source.env_args["arm"])
        key = (task, backend, arm, source.action_mode, source.pose_limits)
        if key not in self._envs:
            self._envs.clear()  # one env at a time: models are large
            self._envs[key] = make_task(task, backend=backend, arm=arm,
                                        action_mode=source.action_mode,
                                        pose_limits=source.pose_limits)
        return self._envs[key]

    def _gizmo_targets(self):
        return self.gizmos.targets()

    # -------------------------------------------------------- commands
    def submit(self, fn, *args) -> None:
        """Run ``fn(*args)`` on the control loop between two steps (thread-safe)."""
        self._commands.put((fn, args))

    def _drain(self) -> None:
        while True:
            try:
                fn, args = self._commands.get_nowait()
            except queue.Empty:
                return
            try:
                fn(*args)
            except KinbiError as exc:
                self.notify("Cannot do that", str(exc), color="red")

    def notify(self, title: str, body: str, color: str | None = None) -> None:
        """A notification in every connected browser (and the status line)."""
        self._status_note = f"{title}: {body}"
        for client in self.server.get_clients().values():
            client.add_notification(title, body, auto_close_seconds=8.0, color=color)

    def reset(self, seed: int | None = None) -> None:
        """Start episode ``seed`` (default: the current seed) from its initial state."""
        if seed is not None:
            self.seed = int(seed)
        if self.recorder.active:
            self.recorder.discard()
            self.notify("Recording discarded", "the episode was reset")
        self._stop_video()
        self.source.start(self.env, self.seed)
        self.done, self.outcome = False, None
        self.episodes += 1
        if self.source.kind == "teleop":
            self.gizmos.place(self.env.tcp_poses(), self.env.task.initial_grippers())
        self.gizmos.show(self.source.kind == "teleop")
        self._state_changed(jump=True)
        self.panel.sync()

    def advance(self) -> None:
        """The next episode: the next seed, or a dataset's next demo (after the last: the
        first)."""
        if self.source is self.dataset:
            self.set_episode((self.dataset.episode + 1) % self.dataset.episodes)
        else:
            self.reset(self.seed + 1)

    def toggle_play(self) -> None:
        self.playing = not self.playing
        self._t_cur = time.perf_counter() - CONTROL_DT  # no interpolation across a pause
        self._dirty = True
        self.panel.sync()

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
        self.panel.sync()

    def set_task(self, task: str) -> None:
        if task not in list_tasks():
            raise UnknownNameError("task", task, list_tasks())
        if self.source.kind == "dataset":
            raise ConfigError("a dataset's task is fixed; choose another source first")
        self.task = task
        self.env = self._env_for(self.source)
        self.reset()

    def set_backend(self, backend: str) -> None:
        if backend not in BACKENDS:
            raise UnknownNameError("tracker backend", backend, BACKENDS)
        if self.source.kind == "dataset":
            raise ConfigError("a dataset replays with the backend it was recorded with")
        self.backend = backend
        self.env = self._env_for(self.source)
        self.reset()

    def set_source(self, kind: str) -> None:
        if kind not in self.sources:
            raise UnknownNameError("source", kind, self.sources)
        self.source = self.sources[kind]
        self.env = self._env_for(self.source)
        if self.source is self.dataset:
            self.task, self.seed = self.dataset.task, self.dataset.seed
            self.backend = self.dataset.env_args["backend"]
        self.auto_advance = self.config.auto_advance and kind != "teleop"
        self.panel.advance.value = self.auto_advance
        self.reset()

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
        self.gizmos.gripper[side] = float(command)

    def snap_gizmos(self) -> None:
        self.gizmos.place(self.env.tcp_poses())

    def start_recording(self) -> None:
        """Reset to the first seed >= the current one that the demo dataset does not hold,
        and record every step from there."""
        if self.source.kind != "teleop":
            self.set_source("teleop")
        seed = self.recorder.free_seed(self.seed)
        self.reset(seed)
        self.recorder.begin(self.env, seed)
        self.set_playing(True)
        self.panel.sync()

    def save_recording(self):
        """Append the recorded demo to the teleop dataset; returns the EpisodeRecord."""
        from kinbi.viewer.teleop import teleop_env_args

        if not self.recorder.active:
            raise ConfigError("not recording: press Record first")
        record = self.recorder.save(teleop_env_args(self.env, self.task))
        self.panel.teleop_status.content = (
            f"Saved seed {record.seed} ({record.num_samples} steps, "
            f"{'success' if record.success else 'no success'}) to `{self.teleop_path}`")
        self.notify("Demo saved", f"{self.teleop_path}: seed {record.seed}")
        self.panel.sync()
        return record

    def discard_recording(self) -> None:
        self.recorder.discard()
        self.panel.teleop_status.content = "Recording discarded"
        self.panel.sync()

    # --------------------------------------------------------------- video
    def toggle_video(self) -> None:
        """Start recording the episode to MP4, or stop and write the file."""
        if self.video is not None:
            self._stop_video()
            return
        from kinbi.viewer.video import VideoRecorder

        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.video = VideoRecorder(self.video_dir / f"{self.task}-seed{self.seed}-{stamp}.mp4")
        self.video.add(self.env.model, self.env.data)
        self.panel.video_status.content = f"Recording `{self.video.path}` …"
        self.panel.sync()

    def _stop_video(self) -> None:
        video, self.video = self.video, None
        if video is None:
            return
        self.panel.video_status.content = f"Writing `{video.path}` ({video.frames} frames) …"
        self.panel.sync()

        def finish() -> None:
            try:
                path = video.close()
            except KinbiError as exc:
                self.panel.video_status.content = f"MP4 failed: {exc}"
                return
            self.panel.video_status.content = f"Wrote `{path}` ({video.frames} frames)"
            self.notify("MP4 written", str(path))
            if path.stat().st_size < 50e6:
                self.server.send_file_download(path.name, path.read_bytes())

        threading.Thread(target=finish, name="kinbi-video-close", daemon=True).start()

    # ----------------------------------------------------------- stepping
    def step(self) -> Outcome | None:
        """One control step of the episode (no pacing); None if it had ended."""
        if self.done:
            return None
        start = time.perf_counter()
        env = self.env
        recording = self.recorder.active and self.source.kind == "teleop"
        if recording:
            self.recorder.before(env)
        outcome = self.source.step(env)
        if outcome.stepped:
            self.steps += 1
            if recording:
                self.recorder.after(env, self.source.last_action, outcome.success)
            if self.video is not None:
                self.video.add(env.model, env.data)
            self.sim.add(CONTROL_DT)
            self._state_changed(jump=False)
        self.step_seconds.add(time.perf_counter() - start)
        if outcome.done:
            self.done, self.outcome = True, outcome
            self._done_at = time.perf_counter()
            self._stop_video()
            if recording:
                self.panel.teleop_status.content = (
                    f"Episode over ({'success' if outcome.success else outcome.reason}): "
                    f"save or discard the {self.recorder.steps} recorded steps")
            self._dirty = True
        return outcome

    def _state_changed(self, jump: bool) -> None:
        """After a step or a jump (reset, seek): new keyframe, overlays, banner."""
        env = self.env
        if self.mirror.model is not env.model:  # first call, or the scene was rebuilt
            self.mirror.build(env.model)
            jump = True
        cur = self.mirror.capture(env.data)
        tcp = env.tcp_poses()
        tcp_cur = BodyPoses(np.array([tcp[s].translation for s in SIDES]),
                            np.array([matrix_to_quat(tcp[s].rotation) for s in SIDES]))
        if jump or self._cur is None:
            self._prev, self._tcp_prev = cur, tcp_cur
        else:
            self._prev, self._tcp_prev = self._cur, self._tcp_cur
        self._cur, self._tcp_cur = cur, tcp_cur
        self._t_cur = time.perf_counter() - (CONTROL_DT if jump else 0.0)
        self._dirty = True  # overlays and banner follow at the next push

    def _show_overlays(self) -> None:
        src, env = self.source, self.env
        self.overlays.show_targets(src.targets(env))
        self.overlays.show_plan(src.plan if src.kind == "expert" else None, self.episodes,
                                src.waypoint)
        self.overlays.show_chunk(src.chunk if src.kind == "policy" else None, src.predictions)
        if src is self.dataset:
            self.panel.show_frame(self.dataset.frame)
        self._banner()
        self._dirty = False

    def _banner(self) -> None:
        from kinbi.viewer.overlays import banner_html

        env, src = self.env, self.source
        where = f"{self.task} · {src.kind} · seed {self.seed}"
        if src.kind == "dataset":
            where = (f"{src.task} · demo {src.episode} of {src.episodes} (seed {src.seed}) · "
                     f"frame {src.frame}/{src.length}")
        step = f"step {env.steps}/{env.horizon}"
        if self.done and self.outcome is not None:
            status = "success" if self.outcome.success else "failure"
            detail = "" if self.outcome.success else f" ({self.outcome.reason})"
            text = f"{where} · {step}{detail}"
        elif self.recorder.active:
            status, text = "recording", f"{where} · {step} · {self.recorder.steps} recorded"
        else:
            status = "running" if self.playing else "paused"
            text = f"{where} · {step}"
        html = banner_html(status, text)
        if html != self.panel.banner.content:
            self.panel.banner.content = html
            self.overlays.show_banner(f"{status.upper()} · seed {self.seed} · {step}")
        self.status = status

    # ---------------------------------------------------------- publishing
    def publish(self, now: float | None = None) -> int:
        """Push the scene for wall time ``now``, as one atomic batch: body poses and TCP
        frames interpolated between the last two control steps, and, if a step happened
        since the last push, the overlays (targets, waypoints, predicted chunk) and the
        banner. Returns the bodies sent."""
        now = time.perf_counter() if now is None else now
        period = CONTROL_DT / self.speed
        alpha = 1.0 if (not self.playing or period <= 0 or self.done) else \
            float(np.clip((now - self._t_cur) / period, 0.0, 1.0))
        bodies = self._prev.interpolate(self._cur, alpha)
        tcp = self._tcp_prev.interpolate(self._tcp_cur, alpha)
        with self.server.atomic():
            sent = self.mirror.show(bodies)
            self.overlays.show_tcp(tcp.position, tcp.wxyz)
            if self._dirty:
                self._show_overlays()
        self.updates.add(1.0, now)
        return sent

    # ----------------------------------------------------------------- loop
    def run(self, duration: float | None = None, stop: threading.Event | None = None) -> None:
        """The control loop: steps on the wall-clock schedule, pushes ``update_rate`` times
        a second, runs queued GUI commands; until ``stop`` is set, ``duration`` wall
        seconds pass, or :meth:`stop` is called."""
        stop = stop or self._stop
        push_period = 1.0 / self.config.update_rate
        begin = now = time.perf_counter()
        next_step = next_push = next_stats = last = now
        while not stop.is_set() and not self._stop.is_set():
            if duration is not None and now - begin >= duration:
                break
            self._drain()
            now = time.perf_counter()
            if self.playing and not self.done:
                self.active.add(now - last, now)
            last = now
            period = CONTROL_DT / self.speed
            if self.playing and not self.done and now >= next_step:
                self.step()
                # keep to the schedule; after a stall skip ahead instead of racing
                next_step = max(next_step + period, time.perf_counter() - 2 * period)
            elif (self.done and self.auto_advance
                  and now - self._done_at >= ADVANCE_AFTER / self.speed):
                self.advance()
            elif not self.playing or self.done:
                next_step = now
            now = time.perf_counter()
            if now >= next_push:
                self.publish(now)
                next_push = max(next_push + push_period, now)
            if now >= next_stats:
                self._write_stats(now)
                next_stats = now + STATS_EVERY
            wake = next_push
            if self.playing and not self.done:
                wake = min(wake, next_step)
            delay = wake - time.perf_counter()
            if delay > 0:
                time.sleep(min(delay, 0.05))

    def stop(self) -> None:
        """Ask :meth:`run` to return (thread-safe)."""
        self._stop.set()

    def serve(self) -> None:
        """:meth:`run` until Ctrl-C or :meth:`stop`, then :meth:`close` (the port is free)."""
        try:
            self.run()
        except KeyboardInterrupt:
            pass
        finally:
            self.close()

    def close(self) -> None:
        """Stop the loop, finish a video, stop the server (its port is free afterwards)."""
        self._stop.set()
        video, self.video = self.video, None
        if video is not None:
            video.close(timeout=30.0)
        self.server.stop()

    # ---------------------------------------------------------------- stats
    def stats(self, now: float | None = None) -> dict:
        """Live figures (see :class:`ViewerConfig`'s ``stats``)."""
        now = time.perf_counter() if now is None else now
        rss, peak = rss_mb()
        scene = self.server.scene
        nodes = [n for n in self.mirror.node_names if scene.get_handle_by_name(n) is not None]
        steps_per_s = self.sim.rate(now) / CONTROL_DT
        busy = self.step_seconds.rate(now)  # wall seconds spent stepping per wall second
        return {
            "host": self.server.get_host(), "port": self.server.get_port(),
            "pid": os.getpid(), "clients": len(self.server.get_clients()),
            "task": self.task, "source": self.source.kind, "backend": self.backend,
            "seed": self.seed, "step": self.env.steps, "status": getattr(self, "status", ""),
            "episodes": self.episodes, "steps": self.steps,
            "updates_per_second": self.updates.rate(now),
            "real_time_factor": self.real_time_factor(now),
            "step_ms": 1e3 * busy / steps_per_s if steps_per_s else 0.0,
            "speed": self.speed if math.isfinite(self.speed) else "max",
            "rss_mb": rss, "peak_rss_mb": peak,
            "scene_nodes": nodes, "pose_messages": self.mirror.messages,
            "predictions": self.source.predictions,
        }

    def real_time_factor(self, now: float | None = None) -> float:
        """Simulated seconds per wall second while the episode plays (recent window)."""
        active = self.active.rate(now)
        return self.sim.rate(now) / active if active > 0 else 0.0

    def _write_stats(self, now: float) -> None:
        s = self.stats(now)
        rtf = s["real_time_factor"]
        pace = f"{rtf:.2f}x real time" if self.playing and not self.done else "not stepping"
        self.panel.stats.content = (
            f"{s['updates_per_second']:.0f} scene updates/s · {pace} · "
            f"RSS {s['rss_mb']:.0f} MB" + (f"  \n{self._status_note}" if self._status_note
                                           else ""))
        path = self.config.stats
        if path is None:
            return
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(s, indent=1))
        os.replace(tmp, path)
