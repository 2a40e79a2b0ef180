"""The policy registry: every kind registered, and what depends on a policy's kind.

Each kind's entry (:class:`~kinbi.learn.policies.kind.PolicyKind`) sits in the kind's own
file, and one line here registers it. :func:`build_policy` makes a fresh policy for a
dataset's sizes, :func:`data_form` gives the :class:`~kinbi.learn.forms.DataForm` its
windows, observations and chunks take (``vector``: Diffusion Policy, Flow Matching;
``pose``: ActionFlow, noIPA), :func:`policy_kind` everything else an entry carries (labels,
colour, the config fields it reads, checkpoint and sampler choices). A policy of one's own:
docs/adding-a-policy.md.
"""

from __future__ import annotations

from kinbi.errors import ConfigError
from kinbi.learn.forms import POSE, DataForm
from kinbi.learn.policies.actionflow import ACTIONFLOW
from kinbi.learn.policies.config import OPTION_FIELDS, PolicyConfig
from kinbi.learn.policies.diffusion import DIFFUSION
from kinbi.learn.policies.flow_matching import FLOW_MATCHING
from kinbi.learn.policies.kind import POLICIES, PolicyKind, policy_kind
from kinbi.learn.policies.noipa import NOIPA
from kinbi.learn.policies.policy import Policy

__all__ = ["KINDS", "POLICIES", "POSE_KINDS", "PolicyKind", "build_policy", "data_form",
           "policy_kind", "register_policy", "registered_kinds"]

_IN_ORDER: dict[str, PolicyKind] = {}
"""The registered entries in the order of registration."""


def register_policy(kind: PolicyKind, *, overwrite: bool = False) -> PolicyKind:
    """Register ``kind`` under its name (refused twice unless ``overwrite``) and return it.
    Its class must be a :class:`~kinbi.learn.policies.policy.Policy` of a known data form;
    its ``options`` must be PolicyConfig fields that not every kind reads
    (:data:`~kinbi.learn.policies.config.OPTION_FIELDS`)."""
    if not (isinstance(kind.cls, type) and issubclass(kind.cls, Policy)):
        raise ConfigError(f"policy {kind.name!r}: {kind.cls!r} is not a Policy class")
    kind.form  # noqa: B018 (an unknown form raises UnknownNameError here)
    if not isinstance(kind.options, tuple) or not set(kind.options) <= set(OPTION_FIELDS):
        raise ConfigError(f"policy {kind.name!r}: options must be a tuple of "
                          f"{', '.join(OPTION_FIELDS)}; got {kind.options!r}")
    POLICIES.register(kind.name, kind, overwrite=overwrite)
    _IN_ORDER[kind.name] = kind
    return kind


def registered_kinds() -> tuple[str, ...]:
    """Every registered kind in the order of registration (the built-in ones first)."""
    POLICIES.load_plugins()
    return tuple(_IN_ORDER)


def data_form(policy: str | Policy) -> DataForm:
    """The data form of a policy kind (or of a policy)."""
    return policy_kind(policy if isinstance(policy, str) else policy.config.kind).form


def build_policy(config: PolicyConfig, sizes: dict[str, int]) -> Policy:
    """A fresh policy of ``config.kind`` for the data sizes ``sizes``."""
    return policy_kind(config.kind).build(config, sizes)


register_policy(DIFFUSION)
register_policy(FLOW_MATCHING)
register_policy(ACTIONFLOW)
register_policy(NOIPA)

KINDS = tuple(_IN_ORDER)
"""The built-in kinds, in the thesis's order: Diffusion Policy, Flow Matching, ActionFlow
(IPA), ActionFlow with plain attention (noIPA)."""

POSE_KINDS = tuple(name for name, kind in _IN_ORDER.items() if kind.form is POSE)
"""The built-in kinds that predict absolute TCP poses (the others predict delta actions)."""
