"""Live figures of a viewer: scene update rate, real-time factor, memory.

Rates are measured over a sliding window of wall time (default 2 s): the update rate counts
scene pushes to the browser per second, the real-time factor is simulated time over wall
time while the episode plays (1.0: real time). Memory is the process's resident set size
from ``/proc/self/status`` (current and peak).
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable


def rss_mb() -> tuple[float, float]:
    """(current, peak) resident set size of this process [MB], from /proc (0 if absent)."""
    current = peak = 0.0
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    current = int(line.split()[1]) / 1024.0
                elif line.startswith("VmHWM:"):
                    peak = int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return current, peak


class RateMeter:
    """Events (or amounts, e.g. simulated seconds) per wall second over a sliding window."""

    def __init__(self, window: float = 2.0,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.window = window
        self.clock = clock
        self._events: collections.deque[tuple[float, float]] = collections.deque()
        self.total = 0.0

    def add(self, amount: float = 1.0, now: float | None = None) -> None:
        now = self.clock() if now is None else now
        self._events.append((now, amount))
        self.total += amount
        self._trim(now)

    def _trim(self, now: float) -> None:
        while self._events and self._events[0][0] < now - self.window:
            self._events.popleft()

    def rate(self, now: float | None = None) -> float:
        """Amount per second over the window (0 with fewer than two events)."""
        now = self.clock() if now is None else now
        self._trim(now)
        if len(self._events) < 2:
            return 0.0
        span = now - self._events[0][0]
        # the first event opens the window; the amounts after it happened within it
        return sum(a for _, a in list(self._events)[1:]) / span if span > 0 else 0.0
