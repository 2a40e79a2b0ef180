"""What :meth:`BimanualTask.set_state <kinbi.tasks.base.BimanualTask.set_state>` accepts.

A task's state vector is ``[params, physics (MuJoCo mjSTATE_INTEGRATION), tracker, steps]``;
:func:`check_state` refuses, before MuJoCo sees it, one that no real episode produces.
"""

from __future__ import annotations

import mujoco
import numpy as np

from kinbi.errors import InvalidTargetError
from kinbi.ik.actions import as_floats

STATE_BOUND = 1e6
"""Largest magnitude :meth:`BimanualTask.set_state` accepts in any state entry (MuJoCo
itself declares instability at 1e10 and resets the model; a real episode stays below 1e4)."""
POSITION_BOUND = 1e3
"""Largest magnitude of a joint position (``qpos``: metres of a free body, radians of a
hinge, quaternion entries) :meth:`BimanualTask.set_state` accepts (the scene spans ~2 m)."""
VELOCITY_BOUND = 1e4
"""Largest magnitude of a joint velocity (``qvel``: m/s, rad/s) it accepts."""


def physics_slices(model: mujoco.MjModel) -> dict[str, slice]:
    """Where ``qpos`` and ``qvel`` lie in an ``mjSTATE_INTEGRATION`` vector (MuJoCo writes
    the parts in the order of their bits: time, qpos, qvel, ...)."""
    out, start = {}, 0
    for name, bit in (("time", mujoco.mjtState.mjSTATE_TIME),
                      ("qpos", mujoco.mjtState.mjSTATE_QPOS),
                      ("qvel", mujoco.mjtState.mjSTATE_QVEL)):
        n = mujoco.mj_stateSize(model, bit)
        out[name] = slice(start, start + n)
        start += n
    return out


def check_state(state, model: mujoco.MjModel, n_params: int, n_tracker: int) -> np.ndarray:
    """``state`` as a float64 vector of length ``n_params + physics + n_tracker + 1``.

    Refused (InvalidTargetError): a vector of another length, NaN or inf, an entry beyond
    :data:`STATE_BOUND`, joint positions beyond :data:`POSITION_BOUND`, velocities beyond
    :data:`VELOCITY_BOUND`, a step counter that is not a whole number >= 0."""
    state = as_floats(state, "state")
    size = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_INTEGRATION)
    expected = n_params + size + n_tracker + 1
    if state.shape != (expected,) or not np.all(np.isfinite(state)):
        raise InvalidTargetError(
            f"state must be a finite vector of length {expected} for this task, got "
            f"shape {state.shape}")
    worst = float(np.abs(state).max(initial=0.0))
    if worst > STATE_BOUND:
        raise InvalidTargetError(
            f"state holds a value of magnitude {worst:.3g}, beyond {STATE_BOUND:g} (no "
            "position [m], velocity [m/s, rad/s] or force of a real episode is); refused "
            "before MuJoCo sees it")
    parts = physics_slices(model)
    for part, bound, unit in (("qpos", POSITION_BOUND, "m or rad"),
                              ("qvel", VELOCITY_BOUND, "m/s or rad/s")):
        values = state[n_params:n_params + size][parts[part]]
        worst = float(np.abs(values).max(initial=0.0))
        if worst > bound:
            raise InvalidTargetError(
                f"state's joint {'positions' if part == 'qpos' else 'velocities'} "
                f"({part}) hold {worst:.3g} {unit}, beyond {bound:g}; refused before "
                "MuJoCo sees it")
    if state[-1] < 0 or state[-1] != int(state[-1]):
        raise InvalidTargetError(f"state's step counter must be a whole number >= 0, got "
                                 f"{state[-1]}")
    return state
