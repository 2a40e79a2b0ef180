"""Inference: how a trained policy's action chunks are computed (module
:mod:`~kinbi.learn.inference.base` for the :class:`Sampler` protocol).

Implementations: :class:`EagerSampler` (the policy's step op by op: GPUs, float64, the
fallback), :class:`CompiledSampler` (``torch.compile``) and the C samplers, the CPU fast
path of every built-in kind: :class:`~kinbi.learn.inference.native.CFlowSampler`
(ActionFlow / noIPA) and :class:`~kinbi.learn.native.vector.CVectorSampler` (DP / FM).
:func:`make_sampler` chooses one from (policy, device, options).
"""

from kinbi.learn.inference.base import (
    NAMES,
    EagerSampler,
    Sampler,
    SamplerOptions,
    sampler_in_use,
)
from kinbi.learn.inference.compiled import CompiledSampler
from kinbi.learn.inference.select import make_sampler

__all__ = ["NAMES", "CompiledSampler", "EagerSampler", "Sampler", "SamplerOptions",
           "make_sampler", "sampler_in_use"]
