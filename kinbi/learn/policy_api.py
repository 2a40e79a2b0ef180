"""A policy API LeRobot users know: drive a kinbi checkpoint from your own loop.

    from kinbi.learn import load_policy

    policy = load_policy("runs/fm-lift")            # any kinbi checkpoint directory
    env = policy.make_env()                         # the task it was trained on
    obs, _ = env.reset(seed=0)
    policy.reset(seed=0)                            # as `kinbi eval` does per episode
    while True:
        action = policy.select_action(obs)          # (A,) delta action or (2, 8) targets
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break

:meth:`KinbiPolicy.select_action` keeps a queue, as LeRobot's policies do: when it is empty
it predicts a chunk of T_p actions from the last T_o observations and queues the first T_a;
every call appends the observation to the history and pops one action.
:meth:`~KinbiPolicy.predict_action_chunk` gives the whole chunk for an observation without
touching the queue, the history or the random generator (``select_action`` then does what
it would have done). Observations are the dicts the env returns, numpy or torch (a leading
batch dimension of 1 is fine); a torch input gives a torch action. With the same seed the
actions are those of ``kinbi eval`` (:func:`kinbi.learn.evaluate.evaluate`), bit for bit:
both run :class:`~kinbi.learn.runner.PolicyRunner` with the sampler of
:func:`~kinbi.learn.inference.make_sampler`.

Vector policies (Diffusion Policy, Flow Matching) read only the observation dict (those
trained with ``obs_frames="tcp"`` compute their TCP-relative keys from it). Pose
policies (ActionFlow, noIPA) observe every object's SE(3) pose with its geometric features,
which the dict does not carry: they read them from their env (the one
:meth:`~KinbiPolicy.make_env` made, or given by ``load_policy(path, env=env)`` or
:meth:`~KinbiPolicy.bind`) at each call, so the dict must be the one that env just returned.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import pinocchio as pin
import torch

from kinbi.errors import ConfigError, KinbiError
from kinbi.learn.checkpoint import CheckpointError, PolicyBundle
from kinbi.learn.checkpoint import load_policy as load_bundle
from kinbi.learn.inference import Sampler, make_sampler
from kinbi.learn.obs_frames import base_keys
from kinbi.learn.policies.registry import data_form
from kinbi.learn.runner import PolicyRunner, check_fits, predict_chunks
from kinbi.sim.lie import quat_to_matrix

if TYPE_CHECKING:
    from gymnasium import spaces

    from kinbi.tasks.base import BimanualTask


class _ObservationSource:
    """The part of an env a vector policy's :class:`PolicyRunner` reads (``observe``,
    ``action_dim``, ``task``, ``tcp_poses``), answered from the observation dict given
    last."""

    def __init__(self, action_dim: int, task: str):
        self.action_dim = action_dim
        self.task = SimpleNamespace(name=task)
        self.obs: dict[str, np.ndarray] = {}

    def observe(self) -> dict[str, np.ndarray]:
        return self.obs

    def tcp_poses(self) -> dict[str, pin.SE3]:
        """World TCP poses from ``<side>_pos`` / ``<side>_quat`` (wxyz) of the dict."""
        out = {}
        for side in ("left", "right"):
            pos, quat = self.obs.get(f"{side}_pos"), self.obs.get(f"{side}_quat")
            if pos is None or quat is None:
                return {}
            out[side] = pin.SE3(quat_to_matrix(quat.reshape(4)), pos.reshape(3))
        return out


def _as_numpy(obs: Mapping[str, Any]) -> tuple[dict[str, np.ndarray], bool]:
    """(the numeric values of the observation as float64 numpy arrays, whether it held
    torch tensors); other entries (a LeRobot batch's ``task`` string) are left out."""
    if not isinstance(obs, Mapping):
        raise ConfigError(f"an observation is the dict the env returns, got "
                          f"{type(obs).__name__}")
    out, tensors = {}, False
    for key, value in obs.items():
        if isinstance(value, torch.Tensor):
            tensors = True
            value = value.detach().cpu().numpy()
        try:
            out[key] = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            continue
    return out, tensors


MAX_OBSERVATION = 1e6
"""Largest magnitude an observation entry may have (positions in metres, unit quaternions,
gripper openings): beyond it the input is broken, and the policy would act on garbage."""

MAX_SEED = 2 ** 63


class InvalidObservationError(ConfigError):
    """An observation the policy cannot act on: wrong shape, NaN / inf, absurd values."""


def check_seed(seed: object) -> int:
    """``seed`` as an int in [0, 2^63), else ConfigError (a generator's seed)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) \
            or not 0 <= int(seed) < MAX_SEED:
        raise ConfigError(f"seed must be an integer in [0, 2^63), got {seed!r}")
    return int(seed)


class KinbiPolicy:
    """A loaded checkpoint with LeRobot's inference methods (module doc)."""

    def __init__(self, bundle: PolicyBundle, sampler: Sampler, env: BimanualTask | None = None,
                 action_horizon: int | None = None, seed: int = 0):
        self.bundle, self.sampler = bundle, sampler
        self.config = bundle.policy.config
        self._form = data_form(bundle.policy)
        self._horizon, self._seed = action_horizon, seed
        self._source: _ObservationSource | None = None
        self._runner: PolicyRunner | None = None
        self._shapes: dict[str, tuple[int, ...]] | None = None
        self._seed = check_seed(seed)
        if env is not None:
            self.bind(env)

    def bind(self, env: BimanualTask) -> None:
        """Act in ``env`` (checked against the policy now): pose policies read their poses
        from it; vector policies only check it (they read the observation dicts)."""
        if self._form.observes_env:
            self._runner = PolicyRunner(self.bundle, env, self._seed, self._horizon,
                                        self.sampler)
        else:
            check_fits(self.bundle, env)  # another task's env is refused now

    # ---------------------------------------------------------------- facts
    @property
    def kind(self) -> str:
        """``dp``, ``fm``, ``actionflow`` or ``noipa``."""
        return self.config.kind

    @property
    def form(self) -> str:
        """``vector`` (delta actions) or ``pose`` (absolute PoseTargets)."""
        return self.bundle.policy.form

    @property
    def action_mode(self) -> str:
        """The env ``action_mode`` its actions are for: ``delta`` or ``pose``."""
        return self._form.action_mode

    @property
    def n_obs_steps(self) -> int:
        """T_o: observations per prediction."""
        return self.config.obs_horizon

    @property
    def chunk_size(self) -> int:
        """T_p: actions per predicted chunk."""
        return self.config.pred_horizon

    @property
    def n_action_steps(self) -> int:
        """T_a: actions executed from each chunk."""
        return self.config.action_horizon if self._horizon is None else int(self._horizon)

    @property
    def env_args(self) -> dict:
        """Task, backend and arm of the data it was trained on."""
        return dict(self.bundle.env_args)

    def make_env(self, task: str | None = None, backend: str | None = None,
                 horizon: int | None = None) -> BimanualTask:
        """A :class:`~kinbi.tasks.base.BimanualTask` for this policy, bound to it
        (:meth:`bind`): the training task, backend and arm (or ``task`` / ``backend``), in
        its action mode, as ``kinbi eval`` makes it."""
        from kinbi.tasks import make_task
        from kinbi.tasks.base import TaskConfig

        args = self.bundle.env_args
        limits = {"pose_limits": "thesis"} if self._form.limits_poses \
            and "pose_limits" in TaskConfig.__dataclass_fields__ else {}
        env = make_task(task or args["task"], backend=backend or args["backend"],
                        arm=args["arm"], action_mode=self.action_mode, horizon=horizon,
                        **limits)
        self.bind(env)
        return env

    # ------------------------------------------------------------ inference
    def reset(self, seed: int | None = None) -> None:
        """Forget the history and the queue (call at every episode start); ``seed``
        reseeds the sampling generator (``kinbi eval`` uses the episode's seed; an integer
        in [0, 2^63))."""
        if seed is not None:
            self._seed = check_seed(seed)
        if self._runner is not None:
            self._runner.reset(seed)

    def _runner_for(self, obs: Mapping[str, Any]) -> tuple[PolicyRunner, bool]:
        values, tensors = _as_numpy(obs)
        if self._form.observes_env:
            if self._runner is None:
                raise ConfigError(f"a {self.kind} policy observes SE(3) poses with features "
                                  "that the observation dict does not hold: give it its env "
                                  "(load_policy(path, env=env), policy.bind(env) or "
                                  "env = policy.make_env())")
            return self._runner, tensors
        missing = set(base_keys(self.bundle.obs_keys)) - set(values)
        if missing:
            raise CheckpointError(f"the {self.kind} policy reads observation keys this "
                                  f"observation lacks: {', '.join(sorted(missing))}")
        self._check_values(values)
        if self._runner is None:
            # a vector policy keeps its int action_dim (docs/adding-a-policy.md)
            self._source = _ObservationSource(cast(int, self.bundle.policy.action_dim),
                                              str(self.bundle.env_args.get("task", "?")))
            self._source.obs = values
            # all of an env that a vector policy's runner reads (_ObservationSource's doc)
            env = cast("BimanualTask", self._source)
            self._runner = PolicyRunner(self.bundle, env, self._seed, self._horizon,
                                        self.sampler)
        assert self._source is not None  # made with the runner, in this branch only
        self._source.obs = values
        return self._runner, tensors

    def _expected_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per observation key the shape the training task's env gives (empty where that
        task is not registered here: only the keys and values are checked then)."""
        if self._shapes is None:
            from kinbi.tasks import make_task

            args = self.bundle.env_args
            try:
                env = make_task(args["task"], arm=args.get("arm", "panda"))
            except KinbiError:
                self._shapes = {}
            else:
                # a Dict of one Box per observation key (BimanualTask's)
                space = cast("spaces.Dict", env.observation_space)
                boxes = cast("dict[str, spaces.Box]", space.spaces)
                self._shapes = {k: tuple(v.shape) for k, v in boxes.items()}
                env.close()
        return self._shapes

    def _check_values(self, values: dict[str, np.ndarray]) -> None:
        """InvalidObservationError unless every key the policy reads (the base keys of a
        TCP-relative one: :func:`~kinbi.learn.obs_frames.base_keys`) has the training
        env's shape (a leading batch dimension of 1 allowed) and finite values of a
        physical size (|x| <= :data:`MAX_OBSERVATION`)."""
        shapes = self._expected_shapes()
        for key in base_keys(self.bundle.obs_keys):
            x = values[key]
            want = shapes.get(key)
            if want is not None and x.shape not in (want, (1, *want)):
                raise InvalidObservationError(
                    f"observation {key!r} has shape {x.shape}; the policy was trained on "
                    f"{want} (one step, optionally with a batch dimension of 1)")
            if not np.isfinite(x).all():
                raise InvalidObservationError(f"observation {key!r} holds NaN or inf")
            if np.abs(x).max(initial=0.0) > MAX_OBSERVATION:
                raise InvalidObservationError(
                    f"observation {key!r} holds {np.abs(x).max():g}, beyond any physical "
                    f"observation (|x| <= {MAX_OBSERVATION:g})")

    @torch.no_grad()
    def select_action(self, obs: Mapping[str, Any]) -> np.ndarray | torch.Tensor:
        """The action for observation ``obs``: the next of the queue, after predicting a
        chunk when it is empty. (A,) delta action in [-1, 1] or (2, 8) PoseTargets array."""
        runner, tensors = self._runner_for(obs)
        runner.observe()
        if runner.needs_chunk:
            predict_chunks([runner])
        action = runner.plan.pop(0)
        return torch.from_numpy(action) if tensors else action

    @torch.no_grad()
    def predict_action_chunk(self, obs: Mapping[str, Any]) -> np.ndarray | torch.Tensor:
        """The chunk (T_p, A) or (T_p, 2, 8) predicted from the history and ``obs``; the
        queue, the history and the generator are left as they were."""
        runner, tensors = self._runner_for(obs)
        history, plan = list(runner.history), list(runner.plan)
        state = runner.generator.get_state()
        try:
            runner.observe()
            chunk = predict_chunks([runner])[0]
        finally:
            runner.history.clear()
            runner.history.extend(history)
            runner.plan = plan
            runner.generator.set_state(state)
        return torch.from_numpy(chunk) if tensors else chunk


def load_policy(path: str | Path, env: BimanualTask | None = None, device: str = "cpu",
                action_horizon: int | None = None, seed: int = 0,
                threads: int | None = 1) -> KinbiPolicy:
    """The checkpoint at ``path`` as a :class:`KinbiPolicy` (module doc).

    ``env``: the env it will act in (pose policies read their poses from it; checked
    against the policy when given). ``device``: where chunks are computed (``cpu``,
    ``cuda[:N]``, ``mps``, ``auto``). ``action_horizon``: T_a (default: the policy's).
    ``seed``: of the sampling generator until :meth:`KinbiPolicy.reset` gives another.
    ``threads``: on the CPU, torch's thread count is set to it, as ``kinbi eval`` does (1:
    a batch-1 chunk is no faster on more threads, and much slower when a thread waits for
    a busy core); ``None`` leaves torch's setting alone.
    """
    from kinbi.learn.devices import resolve_device

    device = str(resolve_device(device))
    if threads is not None and device == "cpu":
        if threads < 1:
            raise ConfigError(f"threads must be >= 1 or None, got {threads}")
        torch.set_num_threads(threads)
    bundle = load_bundle(path)
    return KinbiPolicy(bundle, make_sampler(bundle.policy, device), env, action_horizon,
                       seed)
