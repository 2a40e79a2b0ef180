"""Training windows over a demonstration dataset (thesis section 8.1).

A sample at step t of a demo holds the last ``obs_horizon`` (T_o) observations, steps
t − T_o + 1 … t, and the next ``pred_horizon`` (T_p) actions, steps t … t + T_p − 1; steps
before the first and after the last are padded with the first observation and the last
action (edge padding), as in Diffusion Policy.

Two forms:

* ``vector`` (Diffusion Policy, Flow Matching): ``obs`` (T_o, D) the low-dimensional
  observation keys concatenated in sorted order, every ``*_quat`` as the continuous 6-D
  rotation code of :func:`~kinbi.learn.forms.observation_vector`, followed, with
  ``obs_frames="tcp"``, by their poses in each TCP's frame (:mod:`kinbi.learn.obs_frames`),
  ``action`` (T_p, A) delta actions;
* ``pose`` (ActionFlow): ``action_poses`` (T_p, 2, 8) per arm position, wxyz quaternion and
  gripper; ``obs_poses`` (T_o, N, 7) every observed pose of ``env.poses()`` (position, wxyz
  quaternion) and ``obs_features`` (T_o, N, F) their features, zero-padded to the longest.

What differs between the forms is their :class:`~kinbi.learn.forms.DataForm`.

Everything is read from the HDF5 file once into memory; ``__getitem__`` only slices numpy
arrays. Normalisation lives outside the networks: :class:`Normalizer` holds per-dimension
min/max statistics of the first K demos, computed once and stored next to the dataset
(``<file>.norm-<K>.json``).
"""

from __future__ import annotations

import contextlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import numpy as np
import torch

from kinbi.data.replay import env_for
from kinbi.data.store import DatasetError, demo_names, env_args, reading
from kinbi.errors import ConfigError, UnknownNameError
from kinbi.learn.forms import FORMS, DataForm, get_form
from kinbi.learn.obs_frames import OBS_FRAMES
from kinbi.outputs import write_text_atomic

if TYPE_CHECKING:
    import h5py

    from kinbi.tasks.base import BimanualTask

Values = TypeVar("Values", np.ndarray, torch.Tensor)
"""An array of statistics' keys: numpy in, numpy out; torch in, torch out."""

OBS_LAYOUT = "rot6d-1"
"""Version of :func:`observation_vector`'s layout, stored with statistics and checkpoints."""


@dataclass(frozen=True)
class WindowConfig:
    """Window shape and data selection.

    Attributes:
        obs_horizon: T_o, observations per sample.
        pred_horizon: T_p, actions per sample.
        form: ``vector`` or ``pose``.
        demos: use the first ``demos`` demonstrations in seed order (``None``: all).
        obs_keys: low-dimensional keys of the vector form (``None``: all, sorted).
        obs_frames: ``world`` (the keys as they are) or ``tcp`` (the keys and their poses
            in each TCP's frame, :mod:`kinbi.learn.obs_frames`), vector form.
    """

    obs_horizon: int = 4
    pred_horizon: int = 8
    form: str = "vector"
    demos: int | None = None
    obs_keys: tuple[str, ...] | None = None
    obs_frames: str = "world"

    def __post_init__(self) -> None:
        if self.obs_frames not in OBS_FRAMES:
            raise UnknownNameError("observation frames", self.obs_frames, OBS_FRAMES)
        if self.obs_horizon < 1 or self.pred_horizon < 1:
            raise ConfigError("obs_horizon and pred_horizon must be >= 1")
        if self.form not in FORMS:
            raise UnknownNameError("window form", self.form, FORMS)
        if self.demos is not None and self.demos < 1:
            raise ConfigError(f"demos must be >= 1, got {self.demos}")


@dataclass
class Normalizer:
    """Per-dimension min-max scaling to [-1, 1]: x̂ = 2 (x − lo) / (hi − lo) − 1.

    Dimensions whose range is below ``eps`` (constant in the data) are only centred.
    """

    lo: dict[str, np.ndarray]
    hi: dict[str, np.ndarray]
    eps: float = 1e-6

    @classmethod
    def fit(cls, arrays: dict[str, np.ndarray]) -> Normalizer:
        """Statistics over the first axis (samples) of each (n, ...) array."""
        return cls({k: v.min(axis=0) for k, v in arrays.items()},
                   {k: v.max(axis=0) for k, v in arrays.items()})

    def _scale(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.lo[key], self.hi[key]
        span = hi - lo
        mid = (hi + lo) / 2
        half = np.where(span > self.eps, span / 2, 1.0)
        return mid, half

    def normalize(self, key: str, x: Values) -> Values:
        mid, half = self._scale(key)
        if isinstance(x, torch.Tensor):
            return (x - torch.as_tensor(mid, dtype=x.dtype)) / torch.as_tensor(half,
                                                                                dtype=x.dtype)
        return (x - mid) / half

    def unnormalize(self, key: str, x: Values) -> Values:
        mid, half = self._scale(key)
        if isinstance(x, torch.Tensor):
            return x * torch.as_tensor(half, dtype=x.dtype) + torch.as_tensor(mid,
                                                                               dtype=x.dtype)
        return x * half + mid

    def is_finite(self) -> bool:
        """Whether every statistic (and ``eps``) is a finite number."""
        try:
            values = [np.asarray(v, dtype=float) for v in (*self.lo.values(),
                                                           *self.hi.values())]
        except (TypeError, ValueError):
            return False
        return bool(np.isfinite(self.eps)) and all(bool(np.isfinite(v).all()) for v in values)

    def to_json(self) -> dict:
        return {"lo": {k: v.tolist() for k, v in self.lo.items()},
                "hi": {k: v.tolist() for k, v in self.hi.items()}, "eps": self.eps}

    @classmethod
    def from_json(cls, payload: dict) -> Normalizer:
        return cls({k: np.asarray(v) for k, v in payload["lo"].items()},
                   {k: np.asarray(v) for k, v in payload["hi"].items()}, payload["eps"])


def _check_env_args(path: Path, args: dict) -> None:
    """DatasetError unless the dataset's task, backend and arm are registered here (a
    policy trained on them records them, and evaluation rebuilds that env)."""
    from kinbi.ik.tracker import BACKENDS
    from kinbi.robots.spec import list_arms
    from kinbi.tasks import list_tasks

    for what, value, valid in (("task", args["task"], list_tasks()),
                               ("backend", args["backend"], BACKENDS),
                               ("arm", args["arm"], list_arms())):
        if value not in valid:
            raise DatasetError(f"{path}: env_args name an unknown {what} {value!r}; valid: "
                               f"{', '.join(sorted(valid))}")


def _padded_index(t: int, offsets: np.ndarray, length: int) -> np.ndarray:
    return np.clip(t + offsets, 0, length - 1)


class WindowDataset(torch.utils.data.Dataset):
    """Windows of T_o observations and T_p actions over the demos of one dataset file."""

    def __init__(self, path: str | Path, config: WindowConfig = WindowConfig()):
        self.path = Path(path)
        self.config = config
        self.form: DataForm = get_form(config.form)
        self.episodes: list[dict[str, np.ndarray]] = []
        with reading(self.path) as f:
            self.env_args = env_args(f)
            _check_env_args(self.path, self.env_args)
            names = demo_names(f)
            if not names:
                raise DatasetError(f"{self.path}: holds no demonstrations")
            if config.demos is not None:
                if config.demos > len(names):
                    raise DatasetError(f"{self.path}: holds {len(names)} demonstrations, "
                                       f"fewer than the {config.demos} asked for")
                names = names[:config.demos]
            self.demo_names = names
            env = env_for(self.env_args, self.path) if self.form.replays_states else None
            for name in names:
                self.episodes.append(self._load(f["data"][name], name, env))
        for name, episode in zip(self.demo_names, self.episodes, strict=True):
            for key, array in episode.items():
                if not np.isfinite(array).all():
                    bad = np.argwhere(~np.isfinite(array))[0]
                    raise DatasetError(f"{self.path}: {name} holds a non-finite {key} value "
                                       f"(NaN or inf at index {tuple(int(i) for i in bad)}); "
                                       "nothing to train on there")
        self.content_sha256 = self._content_hash()
        """SHA-256 of everything these windows are made of (every demo's arrays, in order):
        keys the normalisation cache and is checked when a training run resumes."""
        lengths = [len(e["action"]) for e in self.episodes]
        self.index = np.array([(i, t) for i, n in enumerate(lengths) for t in range(n)],
                              dtype=np.int64)  # (samples, 2): demo, step
        self._obs_offsets = np.arange(-config.obs_horizon + 1, 1)
        self._act_offsets = np.arange(config.pred_horizon)
        self.normalizer = self._normalizer()

    # ------------------------------------------------------------------ load
    def _load(self, group: h5py.Group, name: str, env: BimanualTask | None
              ) -> dict[str, np.ndarray]:
        try:
            out = {"action": group["actions"][()].astype(np.float32),
                   "action_poses": group["action_poses"][()].astype(np.float32)}
            n = len(out["action"])
            if n == 0:
                raise DatasetError(f"{self.path}: {name} has no steps (0 actions); a demo "
                                   "needs at least one")
            steps = {"action_poses": len(out["action_poses"]),
                     **self.form.step_counts(self, group, name)}
            wrong = {k: v for k, v in steps.items() if v != n}
            if wrong:
                raise DatasetError(f"{self.path}: {name} has {n} actions but "
                                   + ", ".join(f"{v} {k}" for k, v in wrong.items())
                                   + " (every per-step array needs one row per action)")
            out.update(self.form.load(self, group, name, n, env))
        except KeyError as exc:
            raise DatasetError(f"{self.path}: {name} is damaged or incomplete ({exc})") from None
        return out

    def _content_hash(self) -> str:
        import hashlib

        h = hashlib.sha256(json.dumps(self.env_args, sort_keys=True).encode())
        for name, episode in zip(self.demo_names, self.episodes, strict=True):
            h.update(name.encode())
            for key in sorted(episode):
                array = np.ascontiguousarray(episode[key])
                h.update(f"{key}{array.dtype}{array.shape}".encode())
                h.update(array.tobytes())
        return h.hexdigest()

    def _normalizer(self) -> Normalizer:
        """Statistics of these demos, read from or written to
        ``<file>.norm-<K>-<form>.json`` (``...-vector-tcp.json`` for the TCP-frame
        observations: another layout, kept beside the world frame's).

        The file is a cache: one that does not parse or whose stamp (demos, content hash)
        differs is recomputed and replaced, and where it cannot be written (a read-only
        dataset directory, a full disk) the statistics are used without it."""
        frames = "" if self.config.obs_frames == "world" else f"-{self.config.obs_frames}"
        sidecar = self.path.with_name(f"{self.path.name}.norm-{len(self.episodes)}"
                                      f"-{self.config.form}{frames}.json")
        stamp = {"demos": self.demo_names, "total": int(self.index.shape[0]),
                 "obs_layout": OBS_LAYOUT, "sha256": self.content_sha256}
        if sidecar.is_file():
            try:
                payload = json.loads(sidecar.read_text())
                if payload.get("stamp") == stamp:
                    return Normalizer.from_json(payload["stats"])
            except (OSError, ValueError, AttributeError, KeyError, TypeError):
                pass  # damaged: recomputed below
        keys = self.form.stat_keys
        stats = Normalizer.fit({k: np.concatenate([e[k] for e in self.episodes])
                                for k in keys})
        with contextlib.suppress(OSError):  # else no cache this time; the same statistics
            write_text_atomic(sidecar, json.dumps({"stamp": stamp, "stats": stats.to_json()}))
        return stats

    # --------------------------------------------------------------- samples
    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        d, t = self.index[i]
        e = self.episodes[d]
        n = len(e["action"])
        past = _padded_index(t, self._obs_offsets, n)
        ahead = _padded_index(t, self._act_offsets, n)
        return self.form.window(e, past, ahead)
