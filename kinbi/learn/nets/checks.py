"""Argument checks shared by the attention layers."""

from __future__ import annotations

import torch
from torch import Tensor

from kinbi.errors import ConfigError, InvalidTargetError


def check_inputs(s: Tensor, R: Tensor, p: Tensor, mask: Tensor | None, d_emb: int) -> None:
    """Features s (B, N, D), frames R (B, N, 3, 3), p (B, N, 3), a bool key-padding mask
    (B, N) that leaves a token of every sequence."""
    if s.ndim != 3 or s.shape[-1] != d_emb:
        raise InvalidTargetError(f"s must be (B, N, {d_emb}), got {tuple(s.shape)}")
    B, N = s.shape[:2]
    if R.shape != (B, N, 3, 3) or p.shape != (B, N, 3):
        raise InvalidTargetError(
            f"frames must be R (B, N, 3, 3) and p (B, N, 3) for s {tuple(s.shape)}, "
            f"got {tuple(R.shape)} and {tuple(p.shape)}")
    if mask is not None:
        if mask.shape != (B, N) or mask.dtype != torch.bool:
            raise InvalidTargetError(
                f"mask must be bool (B, N) = {(B, N)}, got {mask.dtype} {tuple(mask.shape)}")
        if bool(mask.all(-1).any()):
            raise InvalidTargetError("mask pads every token of a sequence; nothing to attend")


def check_heads(d_emb: int, heads: int) -> None:
    """D_emb splits into ``heads`` equal heads."""
    if d_emb < 1 or heads < 1 or d_emb % heads:
        raise ConfigError(f"d_emb ({d_emb}) must be a positive multiple of heads ({heads})")
