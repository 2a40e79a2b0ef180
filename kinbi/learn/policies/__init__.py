"""Generative action-chunk policies: one file per kind, registered in
:mod:`kinbi.learn.policies.registry` (imported here, so that every kind is known before
any config of the package is made)."""

from kinbi.learn.policies import registry as _registry  # noqa: F401 (registers the kinds)
