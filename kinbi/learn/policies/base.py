"""What every generative policy shares, in one import: its configuration
(:class:`PolicyConfig`, :func:`config_from_name`), its interface (:class:`Policy`) and the
built-in kinds (:data:`KINDS`, :data:`POSE_KINDS`, from the registry).

A policy sees the last T_o observations and predicts T_p actions, of which the first T_a
are executed before it predicts again (receding horizon, :mod:`kinbi.learn.runner`); see
:mod:`kinbi.learn.policies.policy`. Each kind is one file (``diffusion.py``,
``flow_matching.py``, ``actionflow.py``, ``noipa.py``) and one line of
:mod:`kinbi.learn.policies.registry`.
"""

from kinbi.learn.policies.config import (
    NOISE_PRIORS,
    OPTION_FIELDS,
    SHARED_FIELDS,
    PolicyConfig,
    config_from_name,
)
from kinbi.learn.policies.policy import Policy
from kinbi.learn.policies.registry import KINDS, POSE_KINDS

__all__ = ["KINDS", "NOISE_PRIORS", "OPTION_FIELDS", "POSE_KINDS", "SHARED_FIELDS", "Policy",
           "PolicyConfig", "config_from_name"]
