"""A policy's hyperparameters: one flat :class:`PolicyConfig` for every kind.

The config is written flat (``policy.json``, the studies' cache keys, ``kinbi train``'s
flags): :data:`SHARED_FIELDS` are read by every kind, each other field by the kinds whose
registry entry lists it in ``options`` (:class:`~kinbi.learn.policies.kind.PolicyKind`;
``ipa``: ActionFlow; ``noise``: ActionFlow and noIPA; ``obs_frames``: Diffusion Policy and
Flow Matching). :meth:`PolicyConfig.model_fields` is a model's identity: the fields its
kind reads.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass
from typing import Any

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.learn.nets.blocks import IPA_VARIANTS
from kinbi.learn.obs_frames import OBS_FRAMES
from kinbi.learn.policies.kind import POLICIES, policy_kind
from kinbi.limits import MAX_HORIZON, MAX_LAYERS, MAX_POLICY_STEPS, MAX_WIDTH, check_count

NOISE_PRIORS = ("tcp", "thesis")
"""Where the pose policies' flow starts: around each arm's TCP, or the thesis's
RANDN(R³, SO(3)) (see :mod:`kinbi.learn.policies.actionflow`)."""

SHARED_FIELDS = ("kind", "obs_horizon", "pred_horizon", "action_horizon", "d_emb", "heads",
                 "layers", "dropout", "train_steps", "inference_steps")
"""The fields every kind reads; any other field is an option of the kinds that list it."""

UNKEYED_VALUES = {"ipa": "points", "noise": "tcp", "obs_frames": "world"}
"""Option values every model had before the option existed (the point IPA, the TCP prior,
world-frame observations): left out of :meth:`PolicyConfig.model_fields`, so that the
identity of a model trained before the option is unchanged."""

UNWRITTEN_VALUES = {"obs_frames": "world"}
"""Values of fields added after :meth:`PolicyConfig.to_dict` first wrote every field: left
out of it, so that a checkpoint's ``policy.json`` and a run's ``train_state.json`` are
byte for byte those written before the field (:meth:`PolicyConfig.from_dict` fills them
in from the defaults)."""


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
        obs_frames: the vector policies' observations, ``world`` (the env's keys) or
            ``tcp`` (those, then every object pose and the other TCP's pose in each
            TCP's frame: ``cup_pos@left``, ...); ``dp`` and ``fm`` only.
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
    obs_frames: str = "world"

    def __post_init__(self) -> None:
        if self.kind not in POLICIES:
            raise UnknownNameError("policy", self.kind, POLICIES.names())
        if self.ipa not in IPA_VARIANTS:
            raise UnknownNameError("IPA variant", self.ipa, IPA_VARIANTS)
        if self.noise not in NOISE_PRIORS:
            raise UnknownNameError("noise prior", self.noise, NOISE_PRIORS)
        if self.obs_frames not in OBS_FRAMES:
            raise UnknownNameError("observation frames", self.obs_frames, OBS_FRAMES)
        if self.obs_frames != "world" and "obs_frames" not in policy_kind(self.kind).options:
            takers = sorted(name for name, entry in POLICIES.items()
                            if "obs_frames" in entry.options)
            raise ConfigError(f"obs_frames={self.obs_frames!r} is an option of "
                              f"{', '.join(takers)}; the {self.kind} policy does not read it")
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
        """Every field but those at their :data:`UNWRITTEN_VALUES`."""
        return {k: v for k, v in asdict(self).items()
                if not (k in UNWRITTEN_VALUES and UNWRITTEN_VALUES[k] == v)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PolicyConfig:
        """A config as :meth:`to_dict` wrote it; one written before ``ipa`` existed is of
        the point IPA (the only ActionFlow attention then)."""
        fields: dict[str, Any] = {"ipa": "points"} | dict(d)
        return cls(**fields)

    def model_fields(self) -> dict:
        """:meth:`to_dict` with only the fields this kind reads (:data:`SHARED_FIELDS` and
        its entry's ``options``: no ``ipa`` outside ActionFlow, no ``noise`` outside the
        pose kinds, no ``obs_frames`` outside DP and FM) and without the
        :data:`UNKEYED_VALUES` (point IPA, TCP noise, world frame): the identity of a
        trained model (the studies' cache keys)."""
        read = set(SHARED_FIELDS) | set(policy_kind(self.kind).options)
        return {k: v for k, v in self.to_dict().items()
                if k in read and not (k in UNKEYED_VALUES and UNKEYED_VALUES[k] == v)}


OPTION_FIELDS = tuple(f.name for f in dataclasses.fields(PolicyConfig)
                      if f.name not in SHARED_FIELDS)
"""The fields some kinds read and others not (``ipa``, ``noise``, ``obs_frames``): what a
policy name may set (:func:`config_from_name`) and a kind may list in its entry's
``options``."""


def kind_of(name: str) -> str:
    """The policy kind a policy name names (``dp[lr=0.001]`` -> ``dp``; the grammar of
    :func:`config_from_name`)."""
    return name.partition("[")[0]


def config_from_name(name: str, **fields: Any) -> PolicyConfig:
    """The config a policy name gives: a kind (``actionflow``) or a kind with fields that
    differ from the defaults (``actionflow[ipa=points,noise=thesis]``, as the studies name
    their variant cells; :data:`OPTION_FIELDS`); ``fields``: further fields (the name's
    win)."""
    kind, _, rest = name.partition("[")
    if rest and not rest.endswith("]"):
        raise ConfigError(f"policy name {name!r}: expected kind[field=value,...]")
    overrides: dict[str, Any] = {}
    for item in filter(None, rest[:-1].split(",")):
        key, sep, value = item.partition("=")
        if not sep or key not in OPTION_FIELDS:
            raise ConfigError(f"policy name {name!r}: {item!r} is not "
                              + " or ".join(f"{k}=..." for k in OPTION_FIELDS))
        overrides[key] = value
    return PolicyConfig(kind=kind, **(fields | overrides))
