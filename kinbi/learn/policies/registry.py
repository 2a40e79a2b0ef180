"""The policy registry: a policy kind's class, its data form and how it is built.

Every place that depends on the kind asks here: :func:`build_policy` makes a fresh policy
for a dataset's sizes, :func:`data_form` gives the :class:`~kinbi.learn.forms.DataForm`
its windows, observations and chunks take (``vector``: Diffusion Policy, Flow Matching;
``pose``: ActionFlow, noIPA).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.learn.forms import POSE, VECTOR, DataForm
from kinbi.learn.policies.actionflow import ActionFlowPolicy
from kinbi.learn.policies.base import KINDS, POSE_KINDS, Policy, PolicyConfig
from kinbi.learn.policies.vector import VectorPolicy


@dataclass(frozen=True)
class PolicyKind:
    """One registered kind.

    Attributes:
        cls: the policy class.
        form: the data form it trains on and acts in.
        build: a fresh policy of a config for a dataset's sizes (``form.sizes``).
    """

    cls: type[Policy]
    form: DataForm
    build: Callable[[PolicyConfig, dict[str, int]], Policy]


POLICIES: dict[str, PolicyKind] = {}


def register_policy(kind: str, cls: type[Policy], form: DataForm,
                    build: Callable[[PolicyConfig, dict[str, int]], Policy]) -> None:
    """Register ``kind``: its class (whose ``form`` names ``form``) and builder."""
    if kind in POLICIES:
        raise ConfigError(f"policy {kind!r} is already registered")
    if cls.form != form.name:
        raise ConfigError(f"{cls.__name__} trains on {cls.form!r} windows, not {form.name!r}")
    POLICIES[kind] = PolicyKind(cls, form, build)


def policy_kind(kind: str) -> PolicyKind:
    try:
        return POLICIES[kind]
    except KeyError:
        raise UnknownNameError("policy", kind, POLICIES) from None


def data_form(policy: str | Policy) -> DataForm:
    """The data form of a policy kind (or of a policy)."""
    return policy_kind(policy if isinstance(policy, str) else policy.config.kind).form


def build_policy(config: PolicyConfig, sizes: dict[str, int]) -> Policy:
    """A fresh policy of ``config.kind`` for the data sizes ``sizes``."""
    return policy_kind(config.kind).build(config, sizes)


def _vector(config: PolicyConfig, sizes: dict[str, int]) -> Policy:
    return VectorPolicy(config, sizes["obs_dim"], sizes["action_dim"])


def _pose(config: PolicyConfig, sizes: dict[str, int]) -> Policy:
    return ActionFlowPolicy(config, sizes["poses"], sizes["features"])


register_policy("dp", VectorPolicy, VECTOR, _vector)
register_policy("fm", VectorPolicy, VECTOR, _vector)
register_policy("actionflow", ActionFlowPolicy, POSE, _pose)
register_policy("noipa", ActionFlowPolicy, POSE, _pose)

# the names PolicyConfig validates against (kinbi.learn.policies.base) are these
assert set(POLICIES) == set(KINDS)
assert {k for k, p in POLICIES.items() if p.form is POSE} == set(POSE_KINDS)
