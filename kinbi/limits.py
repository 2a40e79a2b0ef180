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
MAX_WIDTH = 4_096
"""Upper bound of a policy's transformer width d_emb (the thesis's is 64; at 4 096 and four
layers a policy holds about 10^9 weights)."""
MAX_LAYERS = 64
"""Upper bound of a policy's transformer blocks (the thesis's: 4)."""
MAX_POLICY_STEPS = 10_000
"""Upper bound of a policy's diffusion / flow time grid, ``train_steps`` (the thesis's:
100)."""
MAX_HORIZON = 1_000
"""Upper bound of a policy's observation and prediction horizons T_o, T_p [control steps]
(the thesis's: 4 and 8; a task's episode is at most a few hundred steps)."""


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


TRANSFORM_BOUND = 100.0
"""Largest translation [m] of a global scene transform (the studies move the scene by
under 1 m; beyond this the arms reach nothing and float precision suffers)."""


def check_transform(text: str, values: tuple[float, ...]) -> tuple[float, ...]:
    """``values`` (x, y, z [m], yaw [deg]) if finite with |x|, |y|, |z| <= TRANSFORM_BOUND,
    else ConfigError quoting ``text`` (NaN reached the first rollout step before)."""
    if not all(math.isfinite(v) for v in values) or \
            max(abs(v) for v in values[:3]) > TRANSFORM_BOUND:
        raise ConfigError(f"--transform {text!r}: x y z must be finite and within "
                          f"{TRANSFORM_BOUND:g} m, yaw finite")
    return values


def max_threads() -> int:
    """Threads worth asking for on this machine: its cores (more only oversubscribe)."""
    return os.cpu_count() or 1
