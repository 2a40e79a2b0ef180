"""What every generative policy shares: its configuration and interface.

A policy sees the last T_o observations and predicts T_p actions, of which the first T_a
are executed before it predicts again (receding horizon, :mod:`kinbi.learn.runner`).
``forward(batch) -> loss`` trains it on normalised windows (:mod:`kinbi.learn.data`);
``sample(batch) -> chunk`` draws an action chunk in the same normalised space.
Normalisation lives outside the networks (the dataset's :class:`Normalizer`).
"""

from __future__ import annotations

import abc
from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from kinbi.errors import ConfigError, UnknownNameError

KINDS = ("dp", "fm", "actionflow", "noipa")
"""Diffusion Policy, Flow Matching, ActionFlow (IPA), ActionFlow with plain attention."""


@dataclass(frozen=True)
class PolicyConfig:
    """Hyperparameters (defaults: thesis appendix B).

    Attributes:
        kind: one of :data:`KINDS`.
        obs_horizon, pred_horizon, action_horizon: T_o, T_p, T_a (T_a <= T_p).
        d_emb, heads, layers: transformer width, attention heads, blocks.
        dropout: in the transformer layers.
        train_steps: diffusion steps / flow training grid (100).
        inference_steps: DDIM steps (Diffusion Policy) or Euler steps of the exponential
            flow schedule (flow policies).
    """

    kind: str = "fm"
    obs_horizon: int = 4
    pred_horizon: int = 8
    action_horizon: int = 1
    d_emb: int = 64
    heads: int = 4
    layers: int = 4
    dropout: float = 0.0
    train_steps: int = 100
    inference_steps: int = 25

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise UnknownNameError("policy", self.kind, KINDS)
        if min(self.obs_horizon, self.pred_horizon, self.action_horizon) < 1:
            raise ConfigError("obs_horizon, pred_horizon and action_horizon must be >= 1")
        if self.action_horizon > self.pred_horizon:
            raise ConfigError(f"action_horizon T_a = {self.action_horizon} exceeds "
                              f"pred_horizon T_p = {self.pred_horizon}")
        if self.d_emb % self.heads:
            raise ConfigError(f"d_emb ({self.d_emb}) must be divisible by heads ({self.heads})")
        if not 1 <= self.inference_steps <= self.train_steps:
            raise ConfigError(f"inference_steps must be in [1, train_steps = "
                              f"{self.train_steps}], got {self.inference_steps}")

    def to_dict(self) -> dict:
        return asdict(self)


class Policy(nn.Module, abc.ABC):
    """A generative action-chunk policy (see the module docstring)."""

    config: PolicyConfig
    form: str
    """The window form it trains on: ``vector`` or ``pose``."""
    compile_sampler: bool = False
    """Eval-mode sampling: compile the flow step with ``torch.compile`` (Inductor, C++ on
    CPU) instead of tracing it with TorchScript (ActionFlow and noIPA where their C sampler
    does not run: :attr:`~kinbi.learn.policies.actionflow.ActionFlowPolicy.native_sampler`;
    the vector policies keep the trace); see :func:`compile_for_inference`. Not saved with
    the weights."""

    @abc.abstractmethod
    def forward(self, batch: dict[str, Tensor],
                generator: torch.Generator | None = None) -> Tensor:
        """Training loss of a batch of normalised windows (a scalar)."""

    @abc.abstractmethod
    def sample(self, batch: dict[str, Tensor],
               generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """An action chunk for each observation window of ``batch`` (normalised)."""


def sampler_in_use(policy: nn.Module) -> str:
    """Which sampler the policy's last eval-mode chunk ran: ``native`` (the C sampler of
    ActionFlow / noIPA), ``compiled`` (torch.compile), ``traced`` (TorchScript) or
    ``eager``."""
    if getattr(policy, "_native", None):
        return "native"
    traced = getattr(policy, "_traced", {})
    if any(isinstance(m, torch.jit.ScriptModule) for m in traced.values()):
        return "traced"
    return "compiled" if traced else "eager"


COMPILE_OPTIONS = {"cpp_wrapper": True}
"""Inductor options of :func:`compile_for_inference` (the C++ wrapper: less per-call
overhead at batch 1)."""


def compile_for_inference(module: nn.Module, args: tuple[Tensor, ...]) -> nn.Module | None:
    """``torch.compile`` of ``module`` for inputs shaped like ``args``, compiled now (by one
    call, whose result is discarded: the module must be free of side effects), or None
    with a warning if that fails (no C++ compiler, an unsupported platform, ...), for the
    caller to fall back to a TorchScript trace. Compiling takes tens of seconds per input
    shape the first time; Inductor caches the result on disk for later processes."""
    import warnings

    try:
        compiled = torch.compile(module, fullgraph=True, dynamic=False,
                                 options=COMPILE_OPTIONS)
        with torch.no_grad():
            compiled(*args)
    except Exception as exc:  # noqa: BLE001 - whatever failed, the trace still works
        warnings.warn(f"torch.compile failed, tracing with TorchScript instead: {exc!r:.300}",
                      RuntimeWarning, stacklevel=3)
        return None
    return compiled
