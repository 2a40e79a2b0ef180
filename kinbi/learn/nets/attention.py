"""Scaled dot-product attention for the short token sequences of kinbi's policies.

A chunk has 8-44 tokens. For sequences that short, torch's fused CPU kernels are slower than
two batched products and a softmax written from whole-tensor kernels: the flash kernel of
``scaled_dot_product_attention`` blocks for long sequences, ``torch.softmax`` pays a
per-row overhead, ``nn.MultiheadAttention`` checks and reshapes on every call. The
functions here are the same attention to float32 rounding, have no host sync and no
data-dependent branch, so ``torch.compile`` and ``torch.func.vmap`` take them whole.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

SHORT = 16
"""Up to this many keys the batched products are faster; beyond, torch's fused kernel."""


def softmax(x: Tensor) -> Tensor:
    """softmax over the last axis, exp(x − max) / Σ exp(x − max), from whole-tensor
    kernels: about 6x faster than ``torch.softmax`` on CPU for rows of 5-44 entries, the
    same to 1e-7."""
    e = torch.exp(x - x.amax(dim=-1, keepdim=True))
    return e / e.sum(dim=-1, keepdim=True)


def is_vmapped(x: Tensor) -> bool:
    """Whether ``x`` is a tensor of a ``torch.func`` transform (``vmap`` over several seeds'
    weights, :mod:`kinbi.learn.multiseed`, and the ``grad`` inside it), under which the
    fused attention kernels have no batching rule and fall back to a loop."""
    return bool(torch._C._functorch.is_functorch_wrapped_tensor(x))


def attend(q: Tensor, k: Tensor, v: Tensor, mask: Tensor | None = None) -> Tensor:
    """softmax(q kᵀ / √C + mask) v for q (..., T, C), k, v (..., S, C); ``mask``: additive
    (float, broadcastable to (..., T, S)), or bool with True where a key may be attended
    (``scaled_dot_product_attention``'s convention), or None."""
    if k.shape[-2] > SHORT and not is_vmapped(q):
        return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    logits = torch.matmul(q, k.transpose(-1, -2)) * (1.0 / math.sqrt(q.shape[-1]))
    if mask is not None:
        logits = logits.masked_fill(~mask, float("-inf")) if mask.dtype == torch.bool \
            else logits + mask
    return torch.matmul(softmax(logits), v)


def split_heads(x: Tensor, heads: int) -> Tensor:
    """(B, T, H·C) -> (B, H, T, C) (a view)."""
    return x.unflatten(-1, (heads, -1)).transpose(1, 2)


def merge_heads(x: Tensor) -> Tensor:
    """(B, H, T, C) -> (B, T, H·C)."""
    return x.transpose(1, 2).flatten(2)


def multi_head(q: Tensor, k: Tensor, v: Tensor, heads: int, mask: Tensor | None = None
               ) -> Tensor:
    """Multi-head attention of projected q (B, T, D) over k, v (B, S, D) (``heads`` heads of
    D / heads), before the output projection: (B, T, D)."""
    return merge_heads(attend(split_heads(q, heads), split_heads(k, heads),
                              split_heads(v, heads), mask))
