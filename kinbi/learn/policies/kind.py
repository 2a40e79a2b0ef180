"""A policy kind's registry entry, :class:`PolicyKind`, and the registry :data:`POLICIES`.

Everything that depends on a policy's kind outside its own file is asked of its entry:
the class and how it is built for a dataset's sizes, the data form, its names and colour in
tables and figures, the :class:`~kinbi.learn.policies.config.PolicyConfig` fields it reads
beyond the shared ones, whether a checkpoint's observation layout is checked, whether the
C sampler runs it. Its optimiser parameter groups and its token count are the policy's own
(:meth:`~kinbi.learn.policies.policy.Policy.param_groups`,
:meth:`~kinbi.learn.policies.policy.Policy.token_count`).

Kinds are registered by :func:`kinbi.learn.policies.registry.register_policy` (the built-in
ones there, one line each); a policy of one's own is one file and one such line
(docs/adding-a-policy.md). An entry point of the group ``kinbi.policies`` naming the module
that registers it brings it to the CLI and to every worker process.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from kinbi.learn.forms import DataForm, get_form
from kinbi.registry import Registry


class FormedClass(Protocol):
    """What this module reads of a policy class: its ``form``, the data form it trains on
    (the class is a :class:`~kinbi.learn.policies.policy.Policy`, which this module does not
    import: the policy's config imports this one)."""

    form: str


@dataclass(frozen=True)
class PolicyKind:
    """One registered policy kind.

    Attributes:
        name: the kind (``PolicyConfig.kind``, ``kinbi train --policy``).
        cls: the policy class (a :class:`~kinbi.learn.policies.policy.Policy`); its
            ``form`` names the data form.
        build: ``build(config, sizes) -> policy``: a fresh policy of a config for a dataset's
            sizes (``form.sizes``: ``obs_dim``, ``action_dim`` or ``poses``, ``features``).
        label: the name in figures ("ActionFlow").
        short_label: the name in tables ("AF").
        colour: its colour in figures (a matplotlib colour).
        options: the PolicyConfig fields it reads beyond the shared ones
            (:data:`~kinbi.learn.policies.config.SHARED_FIELDS`); the others do not change
            its model, nor its identity (:meth:`PolicyConfig.model_fields`).
        checks_obs_layout: a checkpoint of it records the vector observations' layout
            (``obs_layout``), and one of another layout is refused.
        native_sampler: a C sampler runs it on the CPU (:mod:`kinbi.learn.inference.native`
            for the pose form, :mod:`kinbi.learn.native.vector` for the vector form).
        keys_sampler: a study's evaluation of it names in its cache key the sampler that
            runs it (``native`` or ``eager``: :func:`~kinbi.learn.inference.select.
            expected_sampler`), and is refused if another one ran: DP and FM went from
            TorchScript traces to the C sampler after results were cached (other last
            bits), so no evaluation cached with the trace, or with the eager fallback of a
            machine without a compiler, is taken for one of the C sampler.
    """

    name: str
    cls: type[FormedClass]
    build: Callable[[Any, dict[str, int]], Any]
    label: str
    short_label: str
    colour: str
    options: tuple[str, ...] = ()
    checks_obs_layout: bool = False
    native_sampler: bool = False
    keys_sampler: bool = False

    @property
    def form(self) -> DataForm:
        """The data form it trains on and acts in (its class's ``form``)."""
        return get_form(self.cls.form)


POLICIES: Registry[PolicyKind] = Registry("policy", group="kinbi.policies")
"""Every registered kind by name (the built-in ones: :mod:`kinbi.learn.policies.registry`)."""


def policy_kind(kind: str) -> PolicyKind:
    """The entry of ``kind``; UnknownNameError lists the registered kinds."""
    return POLICIES.get(kind)
