"""What every generative policy shares: its configuration and interface.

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
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import Tensor, nn

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.learn.nets.ipa import IPA_VARIANTS
from kinbi.learn.noise import Generators
from kinbi.limits import MAX_HORIZON, MAX_LAYERS, MAX_POLICY_STEPS, MAX_WIDTH, check_count

KINDS = ("dp", "fm", "actionflow", "noipa")
"""Diffusion Policy, Flow Matching, ActionFlow (IPA), ActionFlow with plain attention."""

POSE_KINDS = ("actionflow", "noipa")
"""The kinds that predict absolute TCP poses (the others predict delta actions)."""

NOISE_PRIORS = ("tcp", "thesis")
"""Where the pose policies' flow starts: around each arm's TCP, or the thesis's
RANDN(R³, SO(3)) (see :mod:`kinbi.learn.policies.actionflow`)."""


@dataclass(frozen=True)
class PolicyConfig:
    """Hyperparameters (defaults: thesis appendix B).

    Attributes:
        kind: one of :data:`KINDS`.
        obs_horizon: T_o, observation steps the policy sees.
        pred_horizon: T_p, actions predicted per chunk.
        action_horizon: T_a, actions executed per chunk (T_a <= T_p).
        d_emb: transformer width.
        heads: attention heads.
        layers: transformer blocks.
        dropout: dropout probability in the transformer layers, in [0, 1).
        train_steps: diffusion steps / flow training grid (thesis: 100).
        inference_steps: DDIM steps (Diffusion Policy) or Euler steps of the exponential
            flow schedule (flow policies).
        ipa: ActionFlow's attention, :data:`IPA_VARIANTS` (``actionflow`` only; a
            checkpoint without the field holds ``points``, see :meth:`from_dict`).
        noise: the pose policies' initial-pose prior, :data:`NOISE_PRIORS`.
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
    ipa: str = "thesis"
    noise: str = "tcp"

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise UnknownNameError("policy", self.kind, KINDS)
        if self.ipa not in IPA_VARIANTS:
            raise UnknownNameError("IPA variant", self.ipa, IPA_VARIANTS)
        if self.noise not in NOISE_PRIORS:
            raise UnknownNameError("noise prior", self.noise, NOISE_PRIORS)
        for name in ("obs_horizon", "pred_horizon", "action_horizon"):
            check_count(name, getattr(self, name), 1, MAX_HORIZON)
        if self.action_horizon > self.pred_horizon:
            raise ConfigError(f"action_horizon T_a = {self.action_horizon} exceeds "
                              f"pred_horizon T_p = {self.pred_horizon}")
        for name, high in (("d_emb", MAX_WIDTH), ("heads", MAX_WIDTH),
                           ("layers", MAX_LAYERS), ("train_steps", MAX_POLICY_STEPS)):
            check_count(name, getattr(self, name), 1, high)
        if not 0.0 <= self.dropout < 1.0:  # NaN fails too
            raise ConfigError(f"dropout must be in [0, 1), got {self.dropout}")
        if self.d_emb % self.heads:
            raise ConfigError(f"d_emb ({self.d_emb}) must be divisible by heads ({self.heads})")
        if not isinstance(self.inference_steps, int) \
                or not 1 <= self.inference_steps <= self.train_steps:
            raise ConfigError(f"inference_steps must be in [1, train_steps = "
                              f"{self.train_steps}], got {self.inference_steps}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> PolicyConfig:
        """A config as :meth:`to_dict` wrote it; one written before ``ipa`` existed is of
        the point IPA (the only ActionFlow attention then)."""
        return cls(**({"ipa": "points"} | dict(d)))

    def model_fields(self) -> dict:
        """:meth:`to_dict` without the fields that do not change this kind's model or
        sampler (``ipa`` outside ActionFlow, ``noise`` outside the pose kinds), nor
        the values every model had before the field existed (point IPA, TCP noise): the
        identity of a trained model (the studies' cache keys)."""
        d = self.to_dict()
        if self.kind != "actionflow" or self.ipa == "points":
            d.pop("ipa")
        if self.kind not in POSE_KINDS or self.noise == "tcp":
            d.pop("noise")
        return d


def config_from_name(name: str, **fields) -> PolicyConfig:
    """The config a policy name gives: a kind (``actionflow``) or a kind with fields that
    differ from the defaults (``actionflow[ipa=points,noise=thesis]``, as the studies name
    their variant cells); ``fields``: further fields (the name's win)."""
    kind, _, rest = name.partition("[")
    if rest and not rest.endswith("]"):
        raise ConfigError(f"policy name {name!r}: expected kind[field=value,...]")
    overrides = {}
    for item in filter(None, rest[:-1].split(",")):
        key, sep, value = item.partition("=")
        if not sep or key not in ("ipa", "noise"):
            raise ConfigError(f"policy name {name!r}: {item!r} is not ipa=... or noise=...")
        overrides[key] = value
    return PolicyConfig(kind=kind, **(fields | overrides))


class Policy(nn.Module, abc.ABC):
    """A generative action-chunk policy (see the module docstring).

    A policy holds the model and its loss. Sampling is written once, in
    :meth:`sample_with`, around one step of the sampler (:meth:`step_module`: a module
    that shares the policy's parameters); how that step runs (eager, traced, compiled, or
    the whole loop in C) is the business of :mod:`kinbi.learn.inference`, whose
    :func:`~kinbi.learn.inference.make_sampler` picks it. :meth:`sample` is the eager
    reference.
    """

    config: PolicyConfig
    form: str
    """The window form it trains on: ``vector`` or ``pose``."""

    def forward(self, batch: dict[str, Tensor], generator: Generators = None) -> Tensor:
        """Training loss of a batch of normalised windows (a scalar):
        :meth:`training_loss` of :meth:`training_inputs`."""
        return self.training_loss(self.training_inputs(batch, generator))

    @abc.abstractmethod
    def training_inputs(self, batch: dict[str, Tensor], generator: Generators = None
                        ) -> dict[str, Tensor]:
        """Everything the loss of ``batch`` needs that does not depend on the weights: the
        checked inputs, the noise and flow times drawn from ``generator``, the noised
        actions and the regression targets. Kept apart from :meth:`training_loss` so that a
        trainer may draw them per seed and run the loss of several seeds' weights in one
        call (:mod:`kinbi.learn.multiseed`) or compile it (no draw, no host sync inside)."""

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
        step computed by ``step`` (:meth:`step_module` or a traced / compiled version of
        it). ``generators``: one for the batch, or one per row (:mod:`kinbi.learn.noise`:
        a row's chunk then depends on its own generator and observations only)."""

    def name_observations(self, names: tuple[str, ...]) -> None:  # noqa: B027 (optional)
        """Told the names of what it observes (the vector form's observation keys, the pose
        form's pose names) when it is made for a dataset; nothing to do by default."""

    @torch.no_grad()
    def sample(self, batch: dict[str, Tensor], generators: Generators = None
               ) -> dict[str, Tensor]:
        """:meth:`sample_with` the eager step (the reference every sampler matches)."""
        return self.sample_with(self.step_module(), batch, generators)
