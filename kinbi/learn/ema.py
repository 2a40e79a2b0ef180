"""The exponential moving average (EMA) of a policy's weights, the weights that are evaluated.

After optimiser update k = 0, 1, 2, ... the average moves towards the weights θ_k,

    θ̄_k = β_k θ̄_{k−1} + (1 − β_k) θ_k,   θ̄_{−1} = θ_init,

with the warm-up of Diffusion Policy's ``EMAModel`` (power schedule, inv_gamma = 1):

    β_k = min(β_max, 1 − (1 + k)^(−power))   (power > 0; β_0 = 0),

or the constant β_k = β_max (``power = 0``, kinbi's EMA before the warm-up). The share of
the random initialisation left in θ̄_k is Π_{j ≤ k} β_j: exactly 0 with the warm-up (β_0 = 0
copies the first trained weights), but β_max^(k+1) with a constant decay — 22 % after 1 500
steps and 8 % after 2 500 at β_max = 0.999, which is what made short runs' evaluated weights
worse than their raw ones. With power = 0.75 the decay reaches 0.99 at step ~460 and 0.999
at ~10 000, so a run's average spans about its last tenth to third.

Non-floating entries (integer buffers) are copied, not averaged.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

EMA_POWER = 0.75
"""Warm-up power of the decay schedule (Diffusion Policy's default)."""


def ema_decay(update: int, max_decay: float, power: float) -> float:
    """β_k of the module docstring for update ``update`` = k (0-based)."""
    if power <= 0.0:
        return max_decay
    return min(max_decay, 1.0 - (1.0 + update) ** -power)


def initialisation_share(updates: int, max_decay: float, power: float) -> float:
    """Π_{k < updates} β_k: the weight of θ_init in the average after ``updates`` updates."""
    share = 1.0
    for k in range(updates):
        share *= ema_decay(k, max_decay, power)
    return share


@torch.no_grad()
def ema_step(avg: list[Tensor], live: list[Tensor], beta: float) -> None:
    """θ̄ ← β θ̄ + (1 − β) θ for every pair of ``avg`` and ``live`` tensors, in place, in two
    multi-tensor calls (whatever the number of tensors)."""
    torch._foreach_mul_(avg, beta)
    torch._foreach_add_(avg, live, alpha=1.0 - beta)


class WeightEMA:
    """The average of a module's ``state_dict`` (module docstring), updated in place with
    multi-tensor kernels (two calls per update, whatever the number of tensors).

    Args:
        module: whose ``state_dict`` is averaged (its tensors are read in place, so build
            this after the module has moved to its device).
        max_decay: β_max in [0, 1).
        power: warm-up power (0: constant decay β_max).
        state: an average to continue from (a resumed run's), else a copy of the module's
            current tensors.
    """

    def __init__(self, module: nn.Module, max_decay: float, power: float = EMA_POWER,
                 state: dict[str, Tensor] | None = None):
        live = module.state_dict()
        self.max_decay, self.power = max_decay, power
        self.state = {k: v.detach().clone() for k, v in live.items()} if state is None \
            else state
        floats = [k for k, v in live.items() if v.dtype.is_floating_point]
        self._avg = [self.state[k] for k in floats]
        self._live = [live[k] for k in floats]
        self._copied = [(self.state[k], v) for k, v in live.items()
                        if not v.dtype.is_floating_point]

    @torch.no_grad()
    def update(self, k: int) -> None:
        """Fold in the module's current weights as update ``k`` (0-based: the optimiser
        step just taken, counted over the whole run, resumed or not)."""
        ema_step(self._avg, self._live, ema_decay(k, self.max_decay, self.power))
        for avg, v in self._copied:
            avg.copy_(v)
