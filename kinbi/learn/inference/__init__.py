"""Inference: how a trained policy's action chunks are computed (module
:mod:`~kinbi.learn.inference.base` for the :class:`Sampler` protocol).

Implementations: :class:`EagerSampler` (the policy's step op by op), :class:`TracedSampler`
(TorchScript, the default on CPU and CUDA), :class:`CompiledSampler` (``torch.compile``) and
:class:`~kinbi.learn.inference.native.CFlowSampler` (ActionFlow / noIPA in C, the CPU
fast path). :func:`make_sampler` chooses one from (policy, device, options).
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
from kinbi.learn.inference.traced import TracedSampler

__all__ = ["NAMES", "CompiledSampler", "EagerSampler", "Sampler", "SamplerOptions",
           "TracedSampler", "make_sampler", "sampler_in_use"]
