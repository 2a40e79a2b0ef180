"""The viewer's pacing loop: control steps on a wall-clock schedule, scene pushes on another.

One control step every ``CONTROL_DT / speed`` wall seconds (back to back at ``max`` speed;
after a stall the schedule skips ahead instead of racing: it never falls more than two
periods behind), one push of the scene every ``1 / update_rate`` seconds whatever the
stepping does, the stats every :data:`STATS_EVERY` seconds, queued GUI commands between any
two of these; an ended episode moves on after :data:`ADVANCE_AFTER` simulated seconds when
auto-advance is on. Between events the loop sleeps until the next one is due (at most
50 ms, so that commands and a stop are seen promptly).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from typing import Protocol

from kinbi.sim.timing import CONTROL_DT
from kinbi.viewer.stats import RateMeter

ADVANCE_AFTER = 1.5
"""Simulated seconds an ended episode stays on screen before the next seed starts (wall
seconds at real time; none at ``max`` speed)."""
STATS_EVERY = 0.5
"""Wall seconds between two writes of the stats."""
MAX_SLEEP = 0.05
"""Longest sleep between two looks at the command queue and the stop events [s]."""


class Paced(Protocol):
    """What the loop drives (the :class:`~kinbi.viewer.app.Viewer`).

    Attributes:
        playing, done: the episode is to be stepped; it has ended.
        auto_advance: an ended episode moves on by itself.
        speed: simulated seconds per wall second (``inf``: max).
        done_at: wall time (``clock``) the episode ended.
        active: wall seconds spent stepping (playing, not ended), for the real-time factor.
    """

    playing: bool
    done: bool
    auto_advance: bool
    speed: float
    done_at: float
    active: RateMeter

    def drain(self) -> None:
        """Run the queued commands."""

    def step(self) -> object:
        """One control step."""

    def advance(self) -> None:
        """Start the next episode."""

    def publish(self, now: float) -> object:
        """Push the scene for wall time ``now``."""

    def write_stats(self, now: float) -> None:
        """Refresh the live figures."""


def run(paced: Paced, update_rate: float, stops: Iterable[threading.Event],
        duration: float | None = None, clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep) -> None:
    """Drive ``paced`` (see the module docstring) until one of ``stops`` is set or
    ``duration`` wall seconds have passed; ``update_rate`` pushes per wall second [Hz]."""
    stops = tuple(stops)
    push_period = 1.0 / update_rate
    begin = now = clock()
    next_step = next_push = next_stats = last = now
    while not any(stop.is_set() for stop in stops):
        if duration is not None and now - begin >= duration:
            break
        paced.drain()
        now = clock()
        if paced.playing and not paced.done:
            paced.active.add(now - last, now)
        last = now
        period = CONTROL_DT / paced.speed
        if paced.playing and not paced.done and now >= next_step:
            paced.step()
            # keep to the schedule; after a stall skip ahead instead of racing
            next_step = max(next_step + period, clock() - 2 * period)
        elif (paced.done and paced.auto_advance
              and now - paced.done_at >= ADVANCE_AFTER / paced.speed):
            paced.advance()
        elif not paced.playing or paced.done:
            next_step = now
        now = clock()
        if now >= next_push:
            paced.publish(now)
            next_push = max(next_push + push_period, now)
        if now >= next_stats:
            paced.write_stats(now)
            next_stats = now + STATS_EVERY
        wake = next_push
        if paced.playing and not paced.done:
            wake = min(wake, next_step)
        delay = wake - clock()
        if delay > 0:
            sleep(min(delay, MAX_SLEEP))
