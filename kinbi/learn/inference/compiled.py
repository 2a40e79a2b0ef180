"""The ``torch.compile`` sampler: the policy's step compiled by Inductor, per input shape.

About half the trace's time per ActionFlow chunk at batch 1 on the CPU, after a compile of
tens of seconds per shape (cached on disk by Inductor). Where compiling fails (no C++
compiler, an unsupported model: Diffusion Policy's causal-mask attention breaks the graph),
the shape falls back to the TorchScript trace with one warning, and :attr:`name` says
``traced`` from then on.
"""

from __future__ import annotations

import contextlib
import warnings

import torch
from torch import Tensor, nn

from kinbi.learn.inference.traced import TracedSampler

COMPILE_OPTIONS = {"cpp_wrapper": True}
"""Inductor options (the C++ wrapper: less per-call overhead at batch 1)."""


def compile_for_inference(module: nn.Module, args: tuple[Tensor, ...]) -> nn.Module | None:
    """``torch.compile`` of ``module`` for inputs shaped like ``args``, compiled now (by one
    call, whose result is discarded: the module must be free of side effects), or None
    with a warning if that fails."""
    try:
        compiled = torch.compile(module, fullgraph=True, dynamic=False,
                                 options=COMPILE_OPTIONS)
        with torch.no_grad(), _guards(checked=True):
            compiled(*args)
    except Exception as exc:  # noqa: BLE001 - whatever failed, the trace still works
        warnings.warn(f"torch.compile failed, tracing with TorchScript instead: {exc!r:.300}",
                      RuntimeWarning, stacklevel=4)
        return None
    return compiled


def _guards(checked: bool) -> contextlib.AbstractContextManager:
    """Whether calls of compiled functions re-evaluate their guards (torch >= 2.6 stance
    ``skip_guard_eval_unsafe``; no change on older versions). Skipping saves about 5 % of
    a chunk and is safe once every graph is compiled for exactly the shapes it is called
    with; the first call, which compiles, checks them."""
    try:
        return torch.compiler.set_stance("default", skip_guard_eval_unsafe=not checked)
    except (AttributeError, TypeError):
        return contextlib.nullcontext()


class CompiledSampler(TracedSampler):
    """The step compiled by ``torch.compile`` per input shape (module doc)."""

    def __init__(self, policy, device):
        super().__init__(policy, device)
        self._fell_back = False

    @property
    def name(self) -> str:
        return "traced" if self._fell_back else "compiled"

    def _build(self, step: nn.Module, args: tuple[Tensor, ...]) -> nn.Module:
        if not self._fell_back:
            compiled = compile_for_inference(step, args)
            if compiled is not None:
                return compiled
            self._fell_back = True
        return super()._build(step, args)

    def sample(self, batch, generators=None):
        if self._fell_back:
            return super().sample(batch, generators)
        with _guards(checked=False):
            return super().sample(batch, generators)
