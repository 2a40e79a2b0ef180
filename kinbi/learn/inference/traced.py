"""The TorchScript sampler: one trace of the policy's step per input shape.

A trace runs the same operations as the eager step with far less per-operation overhead
at small batches on the CPU (e.g. Flow Matching 46 instead of about 100 ms per chunk at
batch 1). Traces hold the policy's own parameter tensors, so in-place weight updates
(``load_state_dict``) reach them; tensors replaced by ``.to()`` / ``.float()`` drop the
cache (:func:`~kinbi.learn.inference.base.params_key`).
"""

from __future__ import annotations

import warnings

import torch
from torch import Tensor, nn

from kinbi.learn.inference.base import TorchSampler, params_key


def _shape_key(args: tuple[Tensor, ...]) -> tuple:
    return tuple((tuple(a.shape), a.dtype, a.device) for a in args)


class TracedSampler(TorchSampler):
    """The policy's step traced with ``torch.jit.trace``, per input shape."""

    name = "traced"

    def __init__(self, policy, device):
        super().__init__(policy, device)
        self._graphs: dict[tuple, nn.Module] = {}
        self._params = params_key(policy)

    def _build(self, step: nn.Module, args: tuple[Tensor, ...]) -> nn.Module:
        with warnings.catch_warnings():  # the blocks' shape checks become constants
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            return torch.jit.trace(step, args, check_trace=False)

    def _step(self):
        key = params_key(self.policy)
        if key != self._params:
            self._graphs.clear()
            self._params = key
        step = self.policy.step_module()

        def run(*args: Tensor):
            shape = _shape_key(args)
            graph = self._graphs.get(shape)
            if graph is None:
                graph = self._graphs[shape] = self._build(step, args)
            return graph(*args)

        return run

    @property
    def graphs(self) -> int:
        """How many input shapes have a graph."""
        return len(self._graphs)
