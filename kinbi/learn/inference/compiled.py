"""The ``torch.compile`` sampler: the policy's step compiled by Inductor, per input shape.

Measured here (AMD EPYC, one thread, lift sizes): a DP chunk at batch 1 in 7.0 ms against
18.5 ms eager, after a compile of seconds to tens of seconds per input shape (cached on
disk by Inductor), so it pays off where shapes repeat (one batch size, a GPU); a rollout
batch that shrinks as episodes end compiles once per size. Where compiling fails (no C++
compiler, an unsupported model), the sampler runs the eager step with one warning, and
:attr:`name` says ``eager`` from then on.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor, nn

from kinbi.learn.inference.base import TorchSampler, params_key
from kinbi.learn.noise import Generators
from kinbi.learn.policies.base import Policy

COMPILE_OPTIONS: dict[str, str | int | bool | Callable[..., Any]] = {"cpp_wrapper": True}
"""Inductor options (the C++ wrapper: less per-call overhead at batch 1)."""


def compile_for_inference(module: nn.Module, args: tuple[Tensor, ...]
                          ) -> Callable[..., Any] | None:
    """``torch.compile`` of ``module`` for inputs shaped like ``args``, compiled now (by one
    call, whose result is discarded: the module must be free of side effects), or None
    with a warning if that fails."""
    try:
        compiled = torch.compile(module, fullgraph=True, dynamic=False,
                                 options=COMPILE_OPTIONS)
        with torch.no_grad(), _guards(checked=True):
            compiled(*args)
    except Exception as exc:  # noqa: BLE001 - whatever failed, the eager step still works
        warnings.warn(f"torch.compile failed, running the eager step instead: {exc!r:.300}",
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


def _shape_key(args: tuple[Tensor, ...]) -> tuple:
    return tuple((tuple(a.shape), a.dtype, a.device) for a in args)


class CompiledSampler(TorchSampler):
    """The step compiled by ``torch.compile`` per input shape (module doc). The compiled
    graphs hold the policy's own parameter tensors, so in-place weight updates
    (``load_state_dict``) reach them; tensors replaced by ``.to()`` / ``.float()`` drop the
    graphs (:func:`~kinbi.learn.inference.base.params_key`)."""

    def __init__(self, policy: Policy, device: torch.device):
        super().__init__(policy, device)
        self._graphs: dict[tuple, Callable[..., Any]] = {}
        self._params = params_key(policy)
        self._fell_back = False

    @property
    def name(self) -> str:
        return "eager" if self._fell_back else "compiled"

    @property
    def graphs(self) -> int:
        """How many input shapes have a compiled graph."""
        return len(self._graphs)

    def _step(self) -> Callable[..., Any]:
        key = params_key(self.policy)
        if key != self._params:
            self._graphs.clear()
            self._params = key
        step = self.policy.step_module()
        if self._fell_back:
            return step

        def run(*args: Tensor) -> Any:
            shape = _shape_key(args)
            graph = self._graphs.get(shape)
            if graph is None:
                graph = compile_for_inference(step, args)
                if graph is None:
                    self._fell_back = True
                    return step(*args)
                self._graphs[shape] = graph
            return graph(*args)

        return run

    def sample(self, batch: dict[str, Tensor], generators: Generators = None
               ) -> dict[str, Tensor]:
        if self._fell_back:
            return super().sample(batch, generators)
        with _guards(checked=False):
            return super().sample(batch, generators)
