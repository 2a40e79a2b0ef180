"""The data forms a policy trains on and acts in: one adapter per form, in one registry.

* ``vector`` (Diffusion Policy, Flow Matching): the low-dimensional observations as one
  vector per step (:func:`observation_vector`), delta actions (T_p, A) normalised to
  [-1, 1]; the env runs in ``delta`` mode.
* ``pose`` (ActionFlow, noIPA): every observed pose (SE(3)) with its features, replayed
  from the stored states, and absolute TCP targets (T_p, 2, 8); the env runs in ``pose``
  mode.

A :class:`DataForm` is everything that differs between the two: which arrays a training
window holds and how they are loaded, normalised and given to a policy, what the policy's
sizes are, what it reads of an env at every step and how its predicted chunk becomes
actions. The policies' own registry (:mod:`kinbi.learn.policies.registry`) names each
kind's form; nothing else branches on it.
"""

from __future__ import annotations

import abc
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch

from kinbi.data.extract import pose_view
from kinbi.data.store import DatasetError
from kinbi.errors import UnknownNameError
from kinbi.ik.actions import DeltaAction
from kinbi.ik.targets import PoseTargets
from kinbi.learn.obs_frames import base_keys, derived_value, is_derived, with_frames

if TYPE_CHECKING:
    from kinbi.tasks.base import BimanualTask


def quat_to_rot6d(q: np.ndarray) -> np.ndarray:
    """First two columns of the rotation matrix of wxyz quaternions (..., 4) -> (..., 6).

    R's entries are quadratic in q, so q and −q give the same code, and the code is
    continuous in the rotation (Zhou et al. 2019). Quaternions are normalised first.
    """
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y),
                     2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)],
                    axis=-1)


def observation_vector(obs, keys, steps: int) -> np.ndarray:
    """The vector-form observation (steps, D) of ``obs[k]`` (steps, ...) for ``keys``.

    Keys are concatenated in the given order; a ``*_quat`` key (wxyz) enters as its 6-D
    rotation code (:func:`quat_to_rot6d`): kinbi's w ≥ 0 quaternions jump to −q where w
    crosses 0, and a downward-pointing TCP sits right there (w ≈ 0.01), so a raw
    quaternion input flips sign within an episode for a fraction of a degree of rotation.
    A TCP-relative key (``cup_pos@left``, :mod:`kinbi.learn.obs_frames`) is computed from
    its base keys in ``obs``.
    """
    parts = []
    for k in keys:
        if is_derived(k):
            parts.append(derived_value(obs, k, steps))
            continue
        x = np.asarray(obs[k]).reshape(steps, -1)
        parts.append(quat_to_rot6d(x) if k.endswith("_quat") and x.shape[1] == 4 else x)
    return np.concatenate(parts, axis=1)


def _names(names) -> str:
    return ", ".join(sorted(names)) or "none"


class DataForm(abc.ABC):
    """How one form's windows, policies and rollouts look (see the module docstring).

    Attributes:
        name: ``vector`` or ``pose`` (the key of :data:`FORMS`, stored with statistics).
        action_mode: the env ``action_mode`` the predicted actions are for.
        action_key: the key of the actions in a window and in a sampler's output.
        obs_arrays: the keys of the observations in a window.
        replays_states: loading needs an env to replay the stored states in.
        limits_poses: rollouts apply the evaluation's ``pose_limits`` (pose targets); a
            delta action is clipped to [-1, 1] instead.
        observes_env: what the policy reads at a step is computed from the env (poses with
            features), not read from the env's observation dict alone.
    """

    name: ClassVar[str]
    action_mode: ClassVar[str]
    action_key: ClassVar[str]
    obs_arrays: ClassVar[tuple[str, ...]]
    replays_states: ClassVar[bool]
    limits_poses: ClassVar[bool]
    observes_env: ClassVar[bool]

    @property
    def stat_keys(self) -> list[str]:
        """The arrays whose statistics a dataset's :class:`Normalizer` holds."""
        return ["action", "action_poses", *self.obs_arrays]

    # --------------------------------------------------------- training windows
    @abc.abstractmethod
    def step_counts(self, dataset, group, name: str) -> dict[str, int]:
        """Rows of the per-step observation arrays of demo ``group`` (checked against the
        number of actions)."""

    @abc.abstractmethod
    def load(self, dataset, group, name: str, steps: int, env) -> dict[str, np.ndarray]:
        """The observation arrays of demo ``group`` (float32, one row per action)."""

    @abc.abstractmethod
    def window(self, episode: dict[str, np.ndarray], past: np.ndarray,
               ahead: np.ndarray) -> dict[str, torch.Tensor]:
        """One training window: the observations at steps ``past``, actions at ``ahead``."""

    @abc.abstractmethod
    def normalise(self, batch: dict[str, torch.Tensor], normalizer) -> dict[str, torch.Tensor]:
        """A batch of windows as the policy trains on it."""

    @abc.abstractmethod
    def sizes(self, window: dict[str, torch.Tensor], dataset
              ) -> tuple[dict[str, int], tuple[str, ...]]:
        """A policy's sizes for windows like ``window`` and its observation keys (vector)
        or pose names (pose)."""

    # ------------------------------------------------------------------ rollouts
    @abc.abstractmethod
    def misfit(self, bundle, env: BimanualTask) -> str | None:
        """Why ``env`` does not give what the policy of ``bundle`` reads or take what it
        predicts (None: it fits)."""

    @abc.abstractmethod
    def observation(self, bundle, env: BimanualTask) -> dict[str, np.ndarray]:
        """What the policy reads of ``env`` at one step, unnormalised."""

    @abc.abstractmethod
    def chunk(self, out: dict[str, torch.Tensor], normalizer) -> torch.Tensor:
        """The sampler's output as unnormalised chunks, (B, T_p, ...)."""

    @abc.abstractmethod
    def plan(self, chunk: np.ndarray, env: BimanualTask) -> tuple[np.ndarray, Any]:
        """The chunk as it is executed, and what :meth:`targets` needs of this moment."""

    @abc.abstractmethod
    def targets(self, chunk: np.ndarray, context: Any) -> list[PoseTargets]:
        """The planned chunk as PoseTargets (e.g. for the viewer)."""


class VectorForm(DataForm):
    """Low-dimensional observation vectors and normalised delta actions."""

    name = "vector"
    action_mode = "delta"
    action_key = "action"
    obs_arrays = ("obs",)
    replays_states = False
    limits_poses = False
    observes_env = False

    def _keys(self, dataset, group) -> tuple[str, ...]:
        """The keys a policy of these windows reads: the config's or the demo's (sorted),
        then the TCP-relative ones where the config asks for them."""
        keys = dataset.config.obs_keys or tuple(sorted(group["obs"]))
        return with_frames(keys, dataset.config.obs_frames)

    def step_counts(self, dataset, group, name: str) -> dict[str, int]:
        keys = base_keys(self._keys(dataset, group))
        missing = [k for k in keys if k not in group["obs"]]
        if missing:
            raise DatasetError(f"{dataset.path}: {name} has no observation {missing[0]!r} "
                               f"(has {', '.join(sorted(group['obs']))})")
        return {f"obs/{k}": len(group["obs"][k]) for k in keys}

    def load(self, dataset, group, name: str, steps: int, env) -> dict[str, np.ndarray]:
        keys = self._keys(dataset, group)
        first = getattr(dataset, "obs_keys", keys)
        if keys != first:
            raise DatasetError(f"{dataset.path}: {name} observes "
                               f"{', '.join(sorted(set(keys) ^ set(first)))} unlike "
                               "the demos before it (one observation set per file)")
        dataset.obs_keys = keys
        return {"obs": observation_vector({k: group["obs"][k][()] for k in base_keys(keys)},
                                          keys, steps).astype(np.float32)}

    def window(self, episode, past, ahead):
        return {"obs": torch.from_numpy(episode["obs"][past]),
                "action": torch.from_numpy(episode["action"][ahead])}

    def normalise(self, batch, normalizer):
        return {"obs": normalizer.normalize("obs", batch["obs"]),
                "action": normalizer.normalize("action", batch["action"])}

    def sizes(self, window, dataset):
        return ({"obs_dim": window["obs"].shape[-1], "action_dim": window["action"].shape[-1]},
                tuple(dataset.obs_keys))

    def misfit(self, bundle, env):
        policy = bundle.policy
        task = getattr(env.task, "name", type(env.task).__name__)
        trained = bundle.env_args.get("task", "?")
        obs = env.observe()
        need, have = set(base_keys(bundle.obs_keys)), set(obs)
        if need - have:
            return (f"the {policy.config.kind} policy (trained on {trained}) reads observation "
                    f"keys this {task} env lacks: missing {_names(need - have)}; the env has "
                    f"extra {_names(have - need)}")
        width = observation_vector(obs, bundle.obs_keys, 1).shape[1]
        if width != policy.obs_dim:
            sizes = ", ".join(f"{k} {np.asarray(obs[k]).size}"
                              for k in base_keys(bundle.obs_keys))
            return (f"{task} observations give a vector of {width} values "
                    f"({sizes}), the policy takes {policy.obs_dim}")
        if env.action_dim != policy.action_dim:
            return (f"the policy predicts {policy.action_dim}-value actions, "
                    f"this {task} env takes {env.action_dim}")
        return None

    def observation(self, bundle, env):
        return {"obs": observation_vector(env.observe(), bundle.obs_keys, 1)[0]}

    def chunk(self, out, normalizer):
        return normalizer.unnormalize("action", out["action"].float().cpu())

    def plan(self, chunk, env):
        chunk = np.clip(chunk, -1.0, 1.0)
        return chunk, env.tcp_poses()

    def targets(self, chunk, context):
        """Delta actions chained from the TCPs at prediction time, each applied to the
        previous target (perfect tracking assumed)."""
        return DeltaAction.of_width(chunk.shape[-1]).chained(chunk, context)


class PoseForm(DataForm):
    """Observed SE(3) poses with features and absolute TCP targets."""

    name = "pose"
    action_mode = "pose"
    action_key = "action_poses"
    obs_arrays = ("obs_poses", "obs_features")
    replays_states = True
    limits_poses = True
    observes_env = True

    def step_counts(self, dataset, group, name: str) -> dict[str, int]:
        return {"states": len(group["states"])}

    def load(self, dataset, group, name: str, steps: int, env) -> dict[str, np.ndarray]:
        """Observed poses and features per step, from the stored states."""
        frames = []
        for state in group["states"][()]:
            env.set_state(state)
            frames.append(pose_view(env))
        names = sorted({k[:-5] for k in frames[0] if k.endswith("_pose")})
        dataset.pose_names = names
        width = max(frames[0][f"{n}_features"].shape[0] for n in names)
        poses = np.stack([[fr[f"{n}_pose"] for n in names] for fr in frames])
        feats = np.zeros((len(frames), len(names), width))
        for j, n in enumerate(names):
            f = np.stack([fr[f"{n}_features"] for fr in frames])
            feats[:, j, :f.shape[1]] = f
        return {"obs_poses": poses.astype(np.float32), "obs_features": feats.astype(np.float32)}

    def window(self, episode, past, ahead):
        return {"obs_poses": torch.from_numpy(episode["obs_poses"][past]),
                "obs_features": torch.from_numpy(episode["obs_features"][past]),
                "action_poses": torch.from_numpy(episode["action_poses"][ahead])}

    def normalise(self, batch, normalizer):
        return batch

    def sizes(self, window, dataset):
        return ({"poses": window["obs_poses"].shape[1],
                 "features": window["obs_features"].shape[2]}, tuple(dataset.pose_names))

    def misfit(self, bundle, env):
        policy = bundle.policy
        task = getattr(env.task, "name", type(env.task).__name__)
        trained = bundle.env_args.get("task", "?")
        view = pose_view(env)
        have = {k[:-5] for k in view if k.endswith("_pose")}
        need = set(bundle.obs_keys)
        if need - have:
            return (f"the {policy.config.kind} policy (trained on {trained}) observes poses "
                    f"this {task} env lacks: missing {_names(need - have)}; the env has extra "
                    f"{_names(have - need)}")
        width = getattr(policy, "features", None)
        if width is not None:
            wide = {n: len(view[f"{n}_features"]) for n in need
                    if len(view[f"{n}_features"]) > width}
            if wide:
                return (f"pose features wider than the policy's {width}: "
                        + ", ".join(f"{n} {w}" for n, w in sorted(wide.items())))
        return None

    def observation(self, bundle, env):
        view = pose_view(env)
        names = bundle.obs_keys
        width = bundle.policy.features if hasattr(bundle.policy, "features") else 0
        feats = np.zeros((len(names), width))
        for j, n in enumerate(names):
            f = view[f"{n}_features"]
            feats[j, :len(f)] = f
        return {"obs_poses": np.stack([view[f"{n}_pose"] for n in names]),
                "obs_features": feats}

    def chunk(self, out, normalizer):
        return out["action_poses"].float().cpu()

    def plan(self, chunk, env):
        return chunk, {}

    def targets(self, chunk, context):
        """The pose chunk as it is."""
        return [PoseTargets.from_array(a) for a in chunk]


VECTOR = VectorForm()
POSE = PoseForm()
FORMS: dict[str, DataForm] = {form.name: form for form in (VECTOR, POSE)}
"""Every data form by name."""


def get_form(name: str) -> DataForm:
    """The data form ``name`` (``vector`` or ``pose``)."""
    try:
        return FORMS[name]
    except KeyError:
        raise UnknownNameError("window form", name, FORMS) from None
