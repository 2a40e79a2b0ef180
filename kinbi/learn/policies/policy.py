"""What every generative policy is: :class:`Policy`, its interface.

A policy sees the last T_o observations and predicts T_p actions, of which the first T_a
are executed before it predicts again (receding horizon, :mod:`kinbi.learn.runner`).
``forward(batch) -> loss`` trains it on normalised windows (:mod:`kinbi.learn.data`);
``sample(batch, generators) -> chunk`` draws an action chunk in the same normalised space
(eagerly; the fast samplers are in :mod:`kinbi.learn.inference`).
Normalisation lives outside the networks (the dataset's :class:`Normalizer`).
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor, nn

from kinbi.errors import ConfigError
from kinbi.learn.noise import Generators
from kinbi.learn.policies.config import PolicyConfig

WEIGHT_DECAY = 1e-4
"""AdamW's weight decay of a policy's parameters (:meth:`Policy.param_groups`' default)."""


class Policy(nn.Module, abc.ABC):
    """A generative action-chunk policy (see the module docstring).

    A policy holds the model and its loss. Sampling is written once, in
    :meth:`sample_with`, around one step of the sampler (:meth:`step_module`: a module
    that shares the policy's parameters); how that step runs (eager, compiled, or
    the whole loop in C) is the business of :mod:`kinbi.learn.inference`, whose
    :func:`~kinbi.learn.inference.make_sampler` picks it. :meth:`sample` is the eager
    reference.
    """

    config: PolicyConfig
    form: str
    """The window form it trains on: ``vector`` or ``pose``."""

    def forward(self, batch: dict[str, Tensor], generator: torch.Generator | None = None
                ) -> Tensor:
        """Training loss of a batch of normalised windows (a scalar):
        :meth:`training_loss` of :meth:`training_inputs`."""
        return self.training_loss(self.training_inputs(batch, generator))

    @abc.abstractmethod
    def training_inputs(self, batch: dict[str, Tensor],
                        generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """Everything the loss of ``batch`` needs that does not depend on the weights: the
        checked inputs, the noise and flow times drawn from ``generator`` (the batch's one;
        None: torch's global one), the noised actions and the regression targets. Kept apart
        from :meth:`training_loss` so that a trainer may draw them per seed and run the loss
        of several seeds' weights in one call (:mod:`kinbi.learn.multiseed`) or compile it
        (no draw, no host sync inside)."""

    @abc.abstractmethod
    def training_loss(self, inputs: dict[str, Tensor]) -> Tensor:
        """The training loss (a scalar) of :meth:`training_inputs`' tensors: a pure tensor
        function of the weights (no random draw, no data-dependent branch, no host sync)."""

    @abc.abstractmethod
    def step_module(self) -> nn.Module:
        """One step of the sampler as a module of its own (it shares the policy's
        parameters and is not one of its submodules), for samplers to trace or compile."""

    @abc.abstractmethod
    def sample_with(self, step: Callable[..., Any], batch: dict[str, Tensor],
                    generators: Generators = None) -> dict[str, Tensor]:
        """An action chunk for each observation window of ``batch`` (normalised), every
        step computed by ``step`` (:meth:`step_module` or a compiled version of
        it). ``generators``: one for the batch, or one per row (:mod:`kinbi.learn.noise`:
        a row's chunk then depends on its own generator and observations only)."""

    def param_groups(self) -> list[dict]:
        """The optimiser's parameter groups (``params``, ``weight_decay``): by default all
        parameters in one group of decay :data:`WEIGHT_DECAY`."""
        return [{"params": list(self.parameters()), "weight_decay": WEIGHT_DECAY}]

    def token_count(self) -> int:
        """How many tokens its network attends over per window (the benchmark's bare
        transformer of the same size, :mod:`kinbi.bench.policy`)."""
        raise ConfigError(f"{type(self).__name__} does not say its token count "
                          "(Policy.token_count)")

    def name_observations(self, names: tuple[str, ...]) -> None:  # noqa: B027 (optional)
        """Told the names of what it observes (the vector form's observation keys, the pose
        form's pose names) when it is made for a dataset; nothing to do by default."""

    @torch.no_grad()
    def sample(self, batch: dict[str, Tensor], generators: Generators = None
               ) -> dict[str, Tensor]:
        """:meth:`sample_with` the eager step (the reference every sampler matches)."""
        return self.sample_with(self.step_module(), batch, generators)
