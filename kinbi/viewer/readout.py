"""What a viewer session shows and reports about itself: the panel's state, the banner's
status and text, the live figures of ``--stats`` (:meth:`~kinbi.viewer.app.Viewer.stats`)
and the panel's stats line.

Read from the :class:`~kinbi.viewer.app.Viewer` (its env, source, episode and meters); it
changes nothing there.
"""

from __future__ import annotations

import math
import os
import time

from kinbi.sim.timing import CONTROL_DT
from kinbi.viewer.interface import DatasetView, PanelState


def panel_state(viewer, banner: str, stats: str, settings: int) -> PanelState:
    """What the panel shows now: the viewer's settings, dataset, recording and video state,
    with the session's ``banner`` (HTML), ``stats`` line and ``settings`` count (how often
    the loop changed a setting itself)."""
    d, recorder = viewer.dataset, viewer.recorder
    return PanelState(
        task=viewer.task, source=viewer.source.kind, sources=tuple(viewer.sources),
        backend=viewer.backend, seed=viewer.seed, speed=viewer.speed, playing=viewer.playing,
        auto_advance=viewer.auto_advance, fixed=frozenset(viewer.source.fixed),
        dataset=DatasetView(d.episode, d.episodes, d.length, d.frame) if d else None,
        playing_dataset=viewer.source is d, teleoperated=viewer.source.teleoperated,
        recording=recorder.active, recorded=recorder.steps, video=viewer.mp4.active,
        banner=banner, teleop_note=viewer.teleop.note, video_note=viewer.mp4.note,
        stats=stats, settings=settings)


def banner(viewer) -> tuple[str, str]:
    """(status, text) of the banner over the scene: ``success`` / ``failure`` (why) once
    the episode ended, ``recording`` (the steps recorded so far), else ``running`` or
    ``paused``; the text names the source, task, seed and step."""
    env = viewer.env
    where = viewer.source.describe(viewer.task, viewer.seed)
    step = f"step {env.steps}/{env.horizon}"
    if viewer.done and viewer.outcome is not None:
        status = "success" if viewer.outcome.success else "failure"
        detail = "" if viewer.outcome.success else f" ({viewer.outcome.reason})"
        return status, f"{where} · {step}{detail}"
    if viewer.recorder.active:
        return "recording", f"{where} · {step} · {viewer.recorder.steps} recorded"
    return ("running" if viewer.playing else "paused"), f"{where} · {step}"


def real_time_factor(viewer, now: float | None = None) -> float:
    """Simulated seconds per wall second while the episode plays (recent window)."""
    active = viewer.active.rate(now)
    return viewer.sim.rate(now) / active if active > 0 else 0.0


def live_stats(viewer, now: float | None = None) -> dict:
    """The live figures (see :class:`~kinbi.viewer.config.ViewerConfig`'s ``stats``)."""
    from kinbi.viewer.stats import rss_mb

    now = time.perf_counter() if now is None else now
    rss, peak = rss_mb()
    server, mirror = viewer.server, viewer.mirror
    nodes = [n for n in mirror.node_names if server.scene.get_handle_by_name(n) is not None]
    steps_per_s = viewer.sim.rate(now) / CONTROL_DT
    busy = viewer.step_seconds.rate(now)  # wall seconds spent stepping per wall second
    return {
        "host": server.get_host(), "port": server.get_port(),
        "pid": os.getpid(), "clients": len(server.get_clients()),
        "task": viewer.task, "source": viewer.source.kind, "backend": viewer.backend,
        "seed": viewer.seed, "step": viewer.env.steps, "status": viewer.status,
        "episodes": viewer.episodes, "steps": viewer.steps,
        "updates_per_second": viewer.updates.rate(now),
        "real_time_factor": real_time_factor(viewer, now),
        "step_ms": 1e3 * busy / steps_per_s if steps_per_s else 0.0,
        "speed": viewer.speed if math.isfinite(viewer.speed) else "max",
        "rss_mb": rss, "peak_rss_mb": peak,
        "scene_nodes": nodes, "pose_messages": mirror.messages,
        "predictions": viewer.source.predictions,
    }


def stats_line(stats: dict, stepping: bool, note: str) -> str:
    """The panel's stats line of ``stats`` (:func:`live_stats`), the last notification
    ``note`` below it."""
    pace = f"{stats['real_time_factor']:.2f}x real time" if stepping else "not stepping"
    return (f"{stats['updates_per_second']:.0f} scene updates/s · {pace} · "
            f"RSS {stats['rss_mb']:.0f} MB" + (f"  \n{note}" if note else ""))
