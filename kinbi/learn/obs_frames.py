"""Observations in each TCP's frame: derived keys of the vector form.

A vector policy with ``obs_frames="tcp"`` (:class:`~kinbi.learn.policies.config.PolicyConfig`)
observes, beside the world-frame keys, every object pose in the frame of each TCP and the
other TCP's pose in it. For a TCP at (R_tcp, p_tcp) (``<side>_pos``, ``<side>_quat``) and
an observed pose (R, p) (``X_pos``, ``X_quat``):

    p_rel = R_tcpᵀ (p − p_tcp),   R_rel = R_tcpᵀ R,

i.e. (R_tcp, p_tcp)⁻¹ ∘ (R, p). They are named keys, ``X_pos@left``, ``X_quat@right``,
``right_pos@left``, ..., that :func:`derived_value` computes from their base keys on demand
(``X_pos@left``: ``X_pos``, ``left_pos``, ``left_quat``), so that a checkpoint's
``obs_keys`` says all a policy reads and whoever gives it an observation dict gives only
the env's keys (:func:`base_keys`). A ``*_quat@side`` key enters as the 6-D rotation code
of R_rel (its first two columns, the layout of
:func:`~kinbi.learn.forms.quat_to_rot6d`). Unlike the world-frame keys, these are the same
under a rigid motion of the whole scene (both TCPs and every object moved by one SE(3)).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np

OBS_FRAMES = ("world", "tcp")
"""``world``: the env's keys as they are; ``tcp``: those and the TCP-relative ones."""

TCPS = ("left", "right")
"""The two TCPs, whose poses are ``<side>_pos`` / ``<side>_quat``."""

SEPARATOR = "@"
"""Between a derived key's base key and its TCP: ``cup_pos@left``."""


def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of wxyz quaternions (..., 4), normalised first."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    rows = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def matrix_rot6d(rotation: np.ndarray) -> np.ndarray:
    """The 6-D code (..., 6) of rotation matrices (..., 3, 3): first column, then second."""
    return np.swapaxes(rotation[..., :, :2], -1, -2).reshape(*rotation.shape[:-2], 6)


def _is_pose_key(key: str) -> bool:
    return key.endswith(("_pos", "_quat"))


def _is_tcp_key(key: str) -> bool:
    return key in {f"{side}_{part}" for side in TCPS for part in ("pos", "quat")}


def tcp_frame_keys(keys: Iterable[str]) -> tuple[str, ...]:
    """The derived keys of the world-frame ``keys``: per TCP (left, then right) every
    object pose key (``X_pos`` / ``X_quat``, not a TCP's own) in its frame, in the order
    of ``keys``, then the other TCP's position and orientation. Empty unless ``keys``
    hold both TCPs' poses."""
    keys = list(keys)
    if not all(f"{side}_{part}" in keys for side in TCPS for part in ("pos", "quat")):
        return ()
    objects = [k for k in keys if _is_pose_key(k) and not _is_tcp_key(k)]
    out = []
    for side in TCPS:
        other = TCPS[1 - TCPS.index(side)]
        out += [f"{k}{SEPARATOR}{side}" for k in objects]
        out += [f"{other}_pos{SEPARATOR}{side}", f"{other}_quat{SEPARATOR}{side}"]
    return tuple(out)


def with_frames(keys: Sequence[str], frames: str) -> tuple[str, ...]:
    """The keys a vector policy of ``obs_frames=frames`` reads, world-frame ``keys`` first."""
    return tuple(keys) + (tcp_frame_keys(keys) if frames == "tcp" else ())


def is_derived(key: str) -> bool:
    """Whether ``key`` is a TCP-relative key (``X_pos@left``)."""
    return SEPARATOR in key


def _split(key: str) -> tuple[str, str]:
    base, _, side = key.partition(SEPARATOR)
    if side not in TCPS or not _is_pose_key(base):
        raise KeyError(f"{key!r} (a derived key is X_pos@side or X_quat@side, side "
                       f"{' or '.join(TCPS)})")
    return base, side


def needs(key: str) -> tuple[str, ...]:
    """The observation dict's keys that ``key`` is computed from (itself if not derived)."""
    if not is_derived(key):
        return (key,)
    base, side = _split(key)
    return (base, f"{side}_pos", f"{side}_quat") if base.endswith("_pos") \
        else (base, f"{side}_quat")


def base_keys(keys: Iterable[str]) -> tuple[str, ...]:
    """The observation dict's keys that ``keys`` are computed from, each once, in order of
    first need."""
    return tuple(dict.fromkeys(k for key in keys for k in needs(key)))


def derived_value(obs: Mapping[str, np.ndarray], key: str, steps: int) -> np.ndarray:
    """The derived observation ``key`` (steps, 3) for ``X_pos@side``, p_rel, or (steps, 6)
    for ``X_quat@side``, the 6-D code of R_rel, from ``obs[k]`` (steps, ...) of its base
    keys (float64)."""
    base, side = _split(key)
    r_tcp = rotation_matrices(np.asarray(obs[f"{side}_quat"]).reshape(steps, 4))
    if base.endswith("_pos"):
        offset = (np.asarray(obs[base], dtype=np.float64).reshape(steps, 3)
                  - np.asarray(obs[f"{side}_pos"], dtype=np.float64).reshape(steps, 3))
        return np.einsum("sji,sj->si", r_tcp, offset)
    rotation = rotation_matrices(np.asarray(obs[base]).reshape(steps, 4))
    return matrix_rot6d(np.einsum("sji,sjk->sik", r_tcp, rotation))
