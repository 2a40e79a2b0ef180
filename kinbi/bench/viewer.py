"""Viewer figures: scene update rate, real-time factor with the viewer off and on, memory.

    python -m kinbi.bench.viewer [--task lift] [--wall-seconds 20] [--sim-seconds 600]
                                 [--browser] [--json FILE]

1. *Soak*: the viewer at ``max`` speed (episodes back to back, pushes still every 1/40 s of
   wall time) until ``sim_seconds`` of simulated episodes; the real-time factor with the
   viewer on and the resident memory at the start and every simulated minute.
2. *Real time*: the viewer at speed 1 for ``wall_seconds``: scene updates per second pushed
   to the browser, the real-time factor, the time one push takes.
3. *On vs off*: ``rounds`` alternating rounds of ``round_seconds`` simulated, expert episodes
   back to back without a viewer, then in the viewer at ``max`` speed (no browser), so that
   the load of a shared machine drifts out of the ratio; per-round figures and the median.

With ``--browser`` a headless Chromium stays connected during 1 and 2 (what a user's open
tab costs; here it renders in software on the same cores); the memory measured is the
viewer process's alone.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from kinbi.sim.timing import CONTROL_DT

if TYPE_CHECKING:
    from kinbi.viewer.app import Viewer
    from kinbi.viewer.browser import Browser


def _viewer(task: str, speed: float) -> tuple[Viewer, list[float]]:
    """A viewer of ``task`` at ``speed`` and the list it appends the seconds of each push
    to (the cost of one push, on the control loop)."""
    from kinbi.viewer.app import Viewer, ViewerConfig
    from kinbi.viewer.server import free_port

    pushes: list[float] = []

    class TimedViewer(Viewer):
        def publish(self, now: float | None = None) -> int:
            t = time.perf_counter()
            out = super().publish(now)
            pushes.append(time.perf_counter() - t)
            return out

    return TimedViewer(ViewerConfig(task=task, port=free_port(), speed=speed)), pushes


class _Tab:
    """A headless Chromium showing the viewer for the duration of a ``with`` block (or
    nothing, if not ``enabled``)."""

    def __init__(self, viewer: Viewer, enabled: bool) -> None:
        self.viewer, self.enabled = viewer, enabled
        self.browser: Browser | None = None

    def __enter__(self) -> _Tab:
        if self.enabled:
            from kinbi.viewer.browser import Browser

            self.browser = browser = Browser((800, 450), timeout=120).__enter__()
            try:
                browser.open(f"http://127.0.0.1:{self.viewer.server.get_port()}/")
                browser.wait_for_scene(timeout=120)
            except BaseException:
                browser.close()
                raise
        return self

    def __exit__(self, *exc: object) -> None:
        if self.browser is not None:
            self.browser.close()


def real_time_run(task: str, wall_seconds: float, browser: bool) -> dict:
    """The viewer at speed 1: update rate and real-time factor over ``wall_seconds``."""
    from kinbi.viewer.stats import rss_mb

    viewer, pushes = _viewer(task, 1.0)
    try:
        with _Tab(viewer, browser):
            steps0, updates0, active0 = viewer.steps, viewer.updates.total, viewer.active.total
            pushes.clear()
            start = time.perf_counter()
            viewer.run(duration=wall_seconds)
            wall = time.perf_counter() - start
            clients = len(viewer.server.get_clients())
            steps = viewer.steps - steps0
            active = viewer.active.total - active0
            return {"wall_seconds": wall, "clients": clients,
                    "updates_per_second": (viewer.updates.total - updates0) / wall,
                    "real_time_factor_while_playing": steps * CONTROL_DT / active,
                    "push_ms_mean": 1e3 * sum(pushes) / max(len(pushes), 1),
                    "push_ms_max": 1e3 * max(pushes, default=0.0),
                    "rss_mb": rss_mb()[0]}
    finally:
        viewer.close()


def soak(task: str, sim_seconds: float, browser: bool, sample_every: float = 60.0) -> dict:
    """The viewer at max speed until ``sim_seconds`` simulated: RTF on, memory samples."""
    from kinbi.viewer.stats import rss_mb

    viewer, pushes = _viewer(task, float("inf"))
    samples = []
    try:
        with _Tab(viewer, browser):
            loop = threading.Thread(target=viewer.run, daemon=True)
            pushes.clear()
            start = time.perf_counter()
            sim0 = viewer.sim.total
            samples.append({"sim_seconds": 0.0, "wall_seconds": 0.0,
                            "rss_mb": rss_mb()[0], "peak_rss_mb": rss_mb()[1]})
            loop.start()
            next_sample = sample_every
            while (sim := viewer.sim.total - sim0) < sim_seconds:
                if sim >= next_sample:
                    rss, peak = rss_mb()
                    samples.append({"sim_seconds": sim,
                                    "wall_seconds": time.perf_counter() - start,
                                    "rss_mb": rss, "peak_rss_mb": peak})
                    next_sample += sample_every
                time.sleep(0.2)
            viewer.stop()
            loop.join()
            wall = time.perf_counter() - start
            rss, peak = rss_mb()
            samples.append({"sim_seconds": viewer.sim.total - sim0, "wall_seconds": wall,
                            "rss_mb": rss, "peak_rss_mb": peak})
            clients = len(viewer.server.get_clients())
        return {"sim_seconds": viewer.sim.total - sim0, "wall_seconds": wall,
                "episodes": viewer.episodes, "clients": clients,
                "real_time_factor": (viewer.sim.total - sim0) / wall,
                "updates_per_second": len(pushes) / wall,
                "push_ms_mean": 1e3 * sum(pushes) / max(len(pushes), 1),
                "memory": samples}
    finally:
        viewer.close()


def compare(task: str, rounds: int, round_seconds: float) -> dict:
    """Alternating rounds without and with the viewer (max speed): real-time factors."""
    import statistics

    from kinbi.tasks import make_task
    from kinbi.tasks.expert import WaypointExpert

    env = make_task(task)
    expert = WaypointExpert(env)
    viewer, _ = _viewer(task, float("inf"))
    off, on = [], []
    seed = 0
    try:
        for _ in range(rounds):
            steps, start = 0, time.perf_counter()
            while steps * CONTROL_DT < round_seconds:
                steps += expert.rollout(seed).length
                seed += 1
            off.append(steps * CONTROL_DT / (time.perf_counter() - start))
            stop = threading.Event()
            loop = threading.Thread(target=viewer.run, kwargs={"stop": stop}, daemon=True)
            sim0, start = viewer.sim.total, time.perf_counter()
            loop.start()
            while viewer.sim.total - sim0 < round_seconds:
                time.sleep(0.05)
            stop.set()
            loop.join()
            on.append((viewer.sim.total - sim0) / (time.perf_counter() - start))
    finally:
        viewer.close()
    ratios = [b / a for a, b in zip(off, on, strict=True)]
    return {"round_seconds": round_seconds, "off": off, "on": on, "on_over_off": ratios,
            "median_off": statistics.median(off), "median_on": statistics.median(on),
            "median_on_over_off": statistics.median(ratios)}


@dataclass(frozen=True)
class Args:
    task: str = "lift"
    wall_seconds: float = 20.0
    """length of the real-time run [s]"""
    sim_seconds: float = 600.0
    """simulated time of the soak (and of the run without viewer) [s]"""
    browser: bool = False
    """keep a headless Chromium connected (soak, real time)"""
    rounds: int = 5
    round_seconds: float = 30.0
    """simulated seconds per round of the on/off comparison"""
    json: Path | None = None


def main(args: Args) -> int:
    result: dict[str, Any] = {"task": args.task, "browser": args.browser}
    # the soak first: its memory at the start is that of a freshly started viewer
    result["soak"] = soak(args.task, args.sim_seconds, args.browser)
    s = result["soak"]
    m = s["memory"]
    print(f"viewer on, max speed: {s['real_time_factor']:.2f}x real time, "
          f"{s['updates_per_second']:.1f} updates/s, {s['episodes']} episodes; RSS "
          f"{m[0]['rss_mb']:.0f} MB at start, {m[-1]['rss_mb']:.0f} MB after "
          f"{s['sim_seconds']:.0f} s simulated (peak {m[-1]['peak_rss_mb']:.0f} MB)", flush=True)
    result["real_time"] = real_time_run(args.task, args.wall_seconds, args.browser)
    r = result["real_time"]
    print(f"viewer on, speed 1: {r['updates_per_second']:.1f} updates/s, "
          f"{r['real_time_factor_while_playing']:.3f}x real time, push "
          f"{r['push_ms_mean']:.2f} ms (max {r['push_ms_max']:.1f})", flush=True)
    result["compare"] = c = compare(args.task, args.rounds, args.round_seconds)
    print(f"max speed, {args.rounds} alternating rounds of {args.round_seconds:.0f} s "
          f"simulated: viewer off {c['median_off']:.2f}x, on {c['median_on']:.2f}x real time "
          f"(median ratio {c['median_on_over_off']:.2f})", flush=True)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    from kinbi.scripts import run_script

    run_script(main, Args)
