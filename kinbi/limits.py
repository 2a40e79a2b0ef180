"""Ranges of counts and sizes, checked where a value enters (a Python call or a command)
before any work: a typo such as ``--steps 1e11`` is a one-line :class:`ConfigError`, not a
run that never ends or an allocation that fails half-way.

The bounds are far beyond any real use (each one is stated where it is used) and only
catch values that cannot be meant.
"""

from __future__ import annotations

import math
import os

from kinbi.errors import ConfigError

MAX_COUNT = 10_000_000
"""Upper bound of episode, epoch and repeat counts."""
MAX_BATCH = 65_536
"""Upper bound of a batch of windows (train or chunk batch of a benchmark)."""


def check_count(name: str, value: int, low: int = 1, high: int = MAX_COUNT) -> int:
    """``value`` if it is an integer in [``low``, ``high``], else ConfigError naming the
    option (``name``, e.g. ``--steps``)."""
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ConfigError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
    return value


def check_positive(name: str, value: float, high: float = math.inf) -> float:
    """``value`` if it is a finite number in (0, ``high``], else ConfigError (NaN and inf
    included)."""
    if not (isinstance(value, int | float) and math.isfinite(value) and 0 < value <= high):
        raise ConfigError(f"{name} must be a finite number in (0, {high:g}], got {value!r}")
    return float(value)


def max_threads() -> int:
    """Threads worth asking for on this machine: its cores (more only oversubscribe)."""
    return os.cpu_count() or 1
