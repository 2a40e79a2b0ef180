"""The sampler interface: how a policy's chunks are computed at inference time.

A :class:`Sampler` wraps one eval-mode policy on one device and turns a batch of
observation windows into action chunks::

    chunk = sampler.sample(batch, generators)   # batch: dict of (B, ...) tensors

``generators`` is one ``torch.Generator`` per row (each episode its own, so a row's chunk
does not depend on the rest of the batch) or a single one for the batch. Inputs may be on
any device (they are moved to the sampler's); the chunk is on the sampler's device.
Every sampler computes what the policy's eager :meth:`~kinbi.learn.policies.base.Policy.sample`
computes, to float32 rounding. ``name`` says which implementation runs: ``eager``,
``compiled`` (``torch.compile``) or ``native`` (a C sampler).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import torch
from torch import Tensor

from kinbi.errors import ConfigError
from kinbi.learn.noise import Generators
from kinbi.learn.policies.base import Policy

NAMES = ("eager", "compiled", "native")


@runtime_checkable
class Sampler(Protocol):
    """What every sampler is and does (module doc)."""

    @property
    def name(self) -> str:
        """One of :data:`NAMES`: the implementation that computes the chunks."""
        ...

    device: torch.device
    dtype: torch.dtype
    """The policy's parameter dtype (float32, or float64 in tests)."""

    @property
    def policy(self) -> Policy:
        """The eval-mode policy whose chunks it computes."""
        ...

    def sample(self, batch: dict[str, Tensor], generators: Generators = None
               ) -> dict[str, Tensor]:
        """The chunk of every row of ``batch`` (module doc)."""
        ...


@dataclass(frozen=True)
class SamplerOptions:
    """What :func:`~kinbi.learn.inference.make_sampler` may choose.

    Attributes:
        native: every kind a C sampler runs (all built-in ones), float32 on the CPU, runs
            in C where it can be built.
        compile: ``torch.compile`` the step (Inductor) instead of running it eagerly; the
            eager step when compiling fails (warned).
        native_threads: threads of the C sampler, 1 or 2 (two only pay off on an idle
            second core).
    """

    native: bool = True
    compile: bool = False
    native_threads: int = 1

    def __post_init__(self) -> None:
        if self.native_threads not in (1, 2):
            raise ConfigError(f"native_threads must be 1 or 2, got {self.native_threads}")


DEFAULT_OPTIONS = SamplerOptions()
"""The defaults: the C sampler where it applies, no torch.compile, one C thread."""


def sampler_in_use(sampler: Sampler) -> str:
    """Which implementation ``sampler`` runs (its ``name``)."""
    return sampler.name


def params_key(policy: Policy) -> tuple:
    """(storage address, dtype, device) of every parameter and buffer: changes when
    ``.to()`` / ``.float()`` / ``.data =`` replace a tensor (not for in-place updates,
    which compiled graphs see, since they hold the same tensors)."""
    return tuple((t.data_ptr(), t.dtype, t.device)
                 for t in (*policy.parameters(), *policy.buffers()))


def weights_version(policy: Policy) -> tuple:
    """:func:`params_key` plus every tensor's in-place version counter: changes whenever
    any weight changes (load_state_dict, an optimiser step), for samplers that copy them."""
    return params_key(policy) + tuple(t._version
                                      for t in (*policy.parameters(), *policy.buffers()))


class TorchSampler:
    """The shared part of the torch samplers: device and dtype checks, batch transfer."""

    @property
    def name(self) -> str:
        """``eager``: the policy's own step (a subclass that computes it otherwise says so)."""
        return "eager"

    def __init__(self, policy: Policy, device: torch.device):
        self.policy = policy
        self.device = torch.device(device)
        self.dtype = next(policy.parameters()).dtype

    def _inputs(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        if self.policy.training:
            raise ConfigError("samplers run eval-mode policies; call policy.eval() first")
        param = next(self.policy.parameters())
        if param.device != self.device:
            raise ConfigError(f"the policy moved to {param.device} after its sampler was made "
                              f"for {self.device}; make a new sampler")
        return {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}

    def _step(self) -> Callable[..., Any]:
        """The callable that computes one step (see :meth:`Policy.sample_with`)."""
        return self.policy.step_module()

    def sample(self, batch: dict[str, Tensor], generators: Generators = None
               ) -> dict[str, Tensor]:
        batch = self._inputs(batch)
        with torch.no_grad():
            return self.policy.sample_with(self._step(), batch, generators)


class EagerSampler(TorchSampler):
    """The policy's own step, op by op (training-free reference; the choice on ``mps``)."""

    name = "eager"
