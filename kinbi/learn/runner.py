"""Running a policy in an environment: observation history and receding horizon.

At every control step :meth:`PolicyRunner.act` appends the observation to the last T_o
(the first observation repeated at the start of an episode); when the planned actions run
out it predicts a chunk of T_p and keeps the first T_a (the policy's, or one given
for evaluation: executing more of each chunk is action chunking). Vector policies predict delta
actions (the env runs in ``delta`` mode); pose policies predict absolute TCP targets (the
env runs in ``pose`` mode). :meth:`predict_chunk` also gives the chunk as PoseTargets, the
delta actions chained through the current end-effector pose, e.g. for the viewer.

:func:`check_fits` (run by the constructor) refuses an env whose observations or actions
differ from the checkpoint's (another task's observation keys or poses, another action
size) with a CheckpointError naming what differs, before any step.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch

from kinbi.errors import ConfigError
from kinbi.ik.targets import PoseTargets
from kinbi.learn.checkpoint import CheckpointError, PolicyBundle
from kinbi.learn.inference import Sampler, make_sampler
from kinbi.learn.policies.registry import data_form
from kinbi.tasks.base import BimanualTask


def check_fits(bundle: PolicyBundle, env: BimanualTask) -> None:
    """CheckpointError unless ``env`` gives the observations the policy of ``bundle`` reads
    and takes the actions it predicts (see the module docstring)."""
    problem = data_form(bundle.policy).misfit(bundle, env)
    if problem is not None:
        raise CheckpointError(problem)


class PolicyRunner:
    """A trained policy acting in ``env`` (see the module docstring).

    ``sampler``: how chunks are computed (default: :func:`~kinbi.learn.inference.make_sampler`
    of the bundle's policy on the CPU). :meth:`act` predicts alone (batch 1);
    :func:`predict_chunks` predicts for several runners in one sampler call.
    """

    def __init__(self, bundle: PolicyBundle, env: BimanualTask, seed: int = 0,
                 action_horizon: int | None = None, sampler: Sampler | None = None):
        self.bundle = bundle
        self.policy = bundle.policy
        self.form = data_form(bundle.policy)
        self.config = bundle.policy.config
        T_p = self.config.pred_horizon
        self.action_horizon = self.config.action_horizon if action_horizon is None \
            else int(action_horizon)
        if not 1 <= self.action_horizon <= T_p:
            raise ConfigError(f"action_horizon T_a = {self.action_horizon} must be in "
                              f"[1, T_p = {T_p}]")
        check_fits(bundle, env)
        self.env = env
        self.sampler = sampler if sampler is not None else make_sampler(self.policy, "cpu")
        self.generator = torch.Generator().manual_seed(seed)
        self.history: deque[dict[str, np.ndarray]] = deque(maxlen=self.config.obs_horizon)
        self.plan: list[np.ndarray] = []
        self._last: tuple[np.ndarray, dict] | None = None  # chunk and the TCPs it started at

    def reset(self, seed: int | None = None) -> None:
        self.history.clear()
        self.plan = []
        self._last = None
        if seed is not None:
            self.generator.manual_seed(seed)

    # -------------------------------------------------------------- inputs
    def _observation(self) -> dict[str, np.ndarray]:
        return self.form.observation(self.bundle, self.env)

    def observe(self) -> None:
        """Append the env's current observation to the history (the first one T_o times)."""
        obs = self._observation()
        if not self.history:
            for _ in range(self.config.obs_horizon):
                self.history.append(obs)
        else:
            self.history.append(obs)

    @property
    def needs_chunk(self) -> bool:
        """Whether the planned actions ran out (the next :meth:`act` predicts)."""
        return not self.plan

    def window(self) -> dict[str, np.ndarray]:
        """The observation window of the history, unnormalised: key -> (T_o, ...)."""
        steps = list(self.history)
        return {key: np.stack([s[key] for s in steps]) for key in steps[0]}

    def _batch(self) -> dict[str, torch.Tensor]:
        return collate([self.window()], self.bundle)

    # ------------------------------------------------------------- outputs
    def take_chunk(self, raw: np.ndarray) -> np.ndarray:
        """Plan the first T_a actions of a predicted chunk (the sampler's row for this
        runner, unnormalised): delta actions (T_p, A) are clipped to [-1, 1]; pose chunks
        (T_p, 2, 8) are absolute targets. Returns the chunk."""
        chunk, context = self.form.plan(np.asarray(raw, dtype=np.float64), self.env)
        self._last = (chunk, context)
        self.plan = list(chunk[:self.action_horizon])
        return chunk

    @property
    def last_chunk(self) -> list[PoseTargets]:
        """The last predicted chunk as PoseTargets (e.g. for the viewer): pose chunks as
        they are, delta actions chained from the TCPs at prediction time, each applied to
        the previous target (perfect tracking assumed)."""
        if self._last is None:
            return []
        chunk, context = self._last
        return self.form.targets(chunk, context)

    @torch.no_grad()
    def predict_chunk(self) -> np.ndarray:
        """The next T_p actions for the current history: delta actions (T_p, A) clipped to
        [-1, 1], or absolute targets (T_p, 2, 8) for pose policies."""
        return predict_chunks([self])[0]

    def act(self) -> np.ndarray:
        """The action for the current env state (call after reset/step)."""
        self.observe()
        if self.needs_chunk:
            predict_chunks([self])
        return self.plan.pop(0)


def collate(windows: list[dict[str, np.ndarray]], bundle: PolicyBundle
            ) -> dict[str, torch.Tensor]:
    """Observation windows of several episodes as one float32 batch (B, T_o, ...), the
    vector observations normalised."""
    batch = {}
    for key in windows[0]:
        x = torch.as_tensor(np.stack([w[key] for w in windows]), dtype=torch.float32)
        batch[key] = bundle.normalizer.normalize(key, x) if key == "obs" else x
    return batch


@torch.no_grad()
def predict_chunks(runners: list[PolicyRunner]) -> list[np.ndarray]:
    """One sampler call for the current windows of ``runners`` (all of one bundle and
    sampler), each row drawn from its runner's own generator; each runner plans its
    chunk (:meth:`PolicyRunner.take_chunk`). Returns the chunks."""
    first = runners[0]
    batch = collate([r.window() for r in runners], first.bundle)
    out = first.sampler.sample(batch, [r.generator for r in runners])
    raw = first.form.chunk(out, first.bundle.normalizer).numpy()
    return [r.take_chunk(raw[i]) for i, r in enumerate(runners)]
