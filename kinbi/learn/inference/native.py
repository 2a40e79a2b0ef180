"""The C sampler of ActionFlow and noIPA as a :class:`~kinbi.learn.inference.base.Sampler`.

All K Euler steps of the chunks of a batch run in one call of
:mod:`kinbi.learn.native.actionflow` (float32 on the CPU; ActionFlow with the point IPA
about 5 ms per chunk and scene on one core of an AVX-512 Xeon, against about 100 ms for
the eager torch step). Its three attention modes cover both ActionFlow variants and noIPA:
the thesis's frame attention (``ipa="thesis"``, the default), the point IPA
(``ipa="points"``) and noIPA's plain multi-head attention. Per chunk, torch computes what
does not change over the flow (observation tokens, the initial noise from the rows'
generators, the time embeddings and, for ActionFlow, the first block's input projection
``to_in`` of either attention, split into its fixed part ``base`` and its per-step
``time_part``); the C code runs the encoder blocks, the head and the SE(3) Euler update.
The packed weights are repacked when any parameter changes (in place or replaced).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import NamedTuple

import torch
from torch import Tensor, nn

from kinbi.errors import ConfigError
from kinbi.learn.inference.base import weights_version
from kinbi.learn.native.actionflow import NativeSampler
from kinbi.learn.noise import Generators
from kinbi.learn.policies.actionflow import ARMS, LENGTH_SCALE, ActionFlowPolicy
from kinbi.learn.policies.base import Policy
from kinbi.learn.policies.registry import policy_kind


class NativeFallbackWarning(UserWarning):
    """The C sampler could not be built or loaded, or does not fit the model; a torch
    sampler runs instead."""


class _Plan(NamedTuple):
    """The packed C sampler of the current weights and its chunk-independent inputs."""

    kernel: NativeSampler
    dt: Tensor
    """Steps Δt_k of the exponential schedule (K,)."""
    t_emb: Tensor
    """Time embeddings of the K steps (K, D)."""
    time_part: Tensor | None
    """ActionFlow (either attention): the first block's to_in weight times each t_emb
    (K, F); noIPA: None."""
    version: tuple
    """:func:`weights_version` when packed."""


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """torch's intra-op threads set to ``n`` inside the block, restored after it."""
    before = torch.get_num_threads()
    if before != n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if before != n:
            torch.set_num_threads(before)


def check_float32_cpu(policy: nn.Module) -> None:
    """ConfigError unless every parameter and buffer of ``policy`` is on the CPU and every
    floating one float32 (the C samplers read their memory directly)."""
    for t in (*policy.parameters(), *policy.buffers()):
        if t.device.type != "cpu" or (t.is_floating_point() and t.dtype != torch.float32):
            raise ConfigError(f"the C sampler needs a float32 policy on the CPU, this one "
                              f"has {t.dtype} on {t.device}; make a new sampler")


class CFlowSampler:
    """ActionFlow / noIPA chunks from the C sampler (module doc).

    Raises (on construction): NativeUnavailableError where the kernel cannot be built or
    loaded, ConfigError for a model it does not implement or a policy not float32 on CPU.
    """

    name = "native"

    def __init__(self, policy: Policy, threads: int = 1):
        if not isinstance(policy, ActionFlowPolicy) \
                or not policy_kind(policy.config.kind).native_sampler:
            raise ConfigError(f"the C sampler runs actionflow / noipa, not "
                              f"{policy.config.kind}")
        self.policy = policy
        self.device = torch.device("cpu")
        self.dtype = torch.float32
        self.threads = int(threads)
        self._check()
        self._plan = self._pack()

    def _check(self) -> None:
        check_float32_cpu(self.policy)

    def _pack(self) -> _Plan:
        policy = self.policy
        n_action = ARMS * policy.config.pred_horizon
        n_obs = policy.config.obs_horizon * policy.poses
        K = policy.config.inference_steps
        kernel = NativeSampler(policy.encoder, n_action, n_action + n_obs, K, LENGTH_SCALE,
                               policy.pose_in)
        with torch.no_grad():
            times = policy.flow_times()
            t_emb = policy.time_in(times[:-1])  # (K, D)
            time_part = None if policy.pose_in is not None else nn.functional.linear(
                t_emb, policy.first_to_in().weight)  # ActionFlow only
        return _Plan(kernel, times[1:] - times[:-1], t_emb, time_part, weights_version(policy))

    def sample(self, batch: dict[str, Tensor], generators: Generators = None
               ) -> dict[str, Tensor]:
        policy = self.policy
        if policy.training:
            raise ConfigError("samplers run eval-mode policies; call policy.eval() first")
        if weights_version(policy) != self._plan.version:
            self._check()
            self._plan = self._pack()
        plan = self._plan
        batch = {k: v.to("cpu") for k, v in batch.items()}
        # torch on one thread meanwhile: its idle OpenMP workers would otherwise spin on the
        # core of the C sampler's second thread (measured: 19.5 instead of 12.9 ms)
        with torch.no_grad(), torch_threads(1):
            obs, p, R = policy.prepare_flow(batch, generators)
            B = p.shape[0]
            s_fixed = torch.cat([policy.action_pos.expand(B, -1, -1), obs.s], dim=1)
            base = None  # ActionFlow: the first IPA's to_in without the time term
            if policy.pose_in is None:
                base = policy.first_to_in()(s_fixed)
            chunk = self._run(plan, s_fixed, obs.R, obs.p, base, p.flatten(1, 2),
                              R.flatten(1, 2))
        return {"action_poses": chunk.view(*p.shape[:-1], 8)}

    def _run(self, plan: _Plan, s_fixed: Tensor, R_obs: Tensor, p_obs: Tensor,
             base: Tensor | None, p0: Tensor, R0: Tensor) -> Tensor:
        """The chunks (B, n_action, 8) of B scenes."""
        return plan.kernel.run_batch(s_fixed, R_obs, p_obs, base, plan.time_part, plan.t_emb,
                                     plan.dt, p0, R0, self.threads)[2]
