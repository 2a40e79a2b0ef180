"""The encoder blocks of ActionFlow and noIPA (thesis 8.4.4), one attention each.

:class:`IPABlock` runs either the thesis's IPA (``ipa="thesis"``, the default of the
``actionflow`` policy: :mod:`kinbi.learn.nets.frame_attention`) or the point IPA
(``ipa="points"``, :mod:`kinbi.learn.nets.ipa`, kinbi's ActionFlow before the thesis's
variant existed); both are invariant to a global SE(3) transform of the frames.

:class:`MHABlock` is the noIPA counterpart: plain multi-head self-attention that ignores the
frames. In the noIPA model the pose enters the tokens *upstream* instead (an MLP embedding of
the pose added to the features before the first block, :mod:`kinbi.learn.policies.noipa`),
so that model is not invariant to global transforms. Which block a policy's encoder is made
of is its registry builder's choice (:mod:`kinbi.learn.policies.actionflow`,
:mod:`kinbi.learn.policies.noipa`).
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.learn.nets.attention import multi_head
from kinbi.learn.nets.checks import check_heads as _check_heads
from kinbi.learn.nets.checks import check_inputs as _check_inputs
from kinbi.learn.nets.frame_attention import FrameAttention
from kinbi.learn.nets.ipa import InvariantPointAttention


class _Transition(nn.Module):
    """Position-wise MLP D -> d_ff -> D with GELU."""

    def __init__(self, d_emb: int, d_ff: int, dropout: float):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(d_emb, d_ff), nn.GELU(), _dropout(dropout),
                                 nn.Linear(d_ff, d_emb))

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


def _ff_dim(d_emb: int, d_ff: int | None) -> int:
    d_ff = 4 * d_emb if d_ff is None else d_ff
    if d_ff < 1:
        raise ConfigError(f"d_ff must be >= 1, got {d_ff}")
    return d_ff


def _dropout(p: float) -> nn.Module:
    """Dropout, or for p = 0 the identity (no dropout call in compiled graphs)."""
    return nn.Dropout(p) if p > 0 else nn.Identity()


def _check_dropout(dropout: float) -> None:
    if not 0.0 <= dropout < 1.0:
        raise ConfigError(f"dropout must be in [0, 1), got {dropout}")


IPA_VARIANTS = ("thesis", "points")
"""The attention of an ActionFlow block: the thesis's relative-frame attention
(:class:`~kinbi.learn.nets.frame_attention.FrameAttention`, section 8.4.4) or AlphaFold2's
point attention (:class:`InvariantPointAttention`)."""


class IPABlock(nn.Module):
    """Encoder block with IPA (post-norm): x = LN(s + IPA(s, T)); out = LN(x + MLP(x)).

    ``forward(s (B, N, D), R (B, N, 3, 3), p (B, N, 3), mask (B, N) bool | None, queries,
    proj) -> (B, N_q, D)`` (``queries``, ``proj``: see :class:`InvariantPointAttention`),
    invariant to a global SE(3) transform of all frames; the frames pass through unchanged.
    ``ipa``: which attention (:data:`IPA_VARIANTS`; ``qk_points``, ``v_points`` are the
    point attention's).
    """

    def __init__(self, d_emb: int = 64, heads: int = 4, qk_points: int = 4, v_points: int = 8,
                 d_ff: int | None = None, dropout: float = 0.0, ipa: str = "points"):
        super().__init__()
        _check_dropout(dropout)
        if ipa not in IPA_VARIANTS:
            raise UnknownNameError("IPA variant", ipa, IPA_VARIANTS)
        self.attn = FrameAttention(d_emb, heads) if ipa == "thesis" else \
            InvariantPointAttention(d_emb, heads, qk_points, v_points)
        self.norm1 = nn.LayerNorm(d_emb)
        self.mlp = _Transition(d_emb, _ff_dim(d_emb, d_ff), dropout)
        self.norm2 = nn.LayerNorm(d_emb)
        self.drop = _dropout(dropout)

    def forward(self, s: Tensor, R: Tensor, p: Tensor, mask: Tensor | None = None,
                queries: int | None = None, proj: Tensor | None = None) -> Tensor:
        a = self.attn(s, R, p, mask, queries, proj)
        x = self.norm1((s if queries is None else s[:, :queries]) + self.drop(a))
        return self.norm2(x + self.drop(self.mlp(x)))


class MHABlock(nn.Module):
    """noIPA counterpart of :class:`IPABlock`: plain multi-head self-attention, same layout.

    Same ``forward(s, R, p, mask, queries)`` signature; R and p are ignored. The noIPA model
    embeds the pose (p and the entries of R) into the tokens upstream, before the first block,
    so the pose information still reaches the attention but without any invariance.
    """

    def __init__(self, d_emb: int = 64, heads: int = 4, d_ff: int | None = None,
                 dropout: float = 0.0):
        super().__init__()
        _check_heads(d_emb, heads)
        _check_dropout(dropout)
        self.d_emb = d_emb
        self.attn = nn.MultiheadAttention(d_emb, heads, dropout=dropout, batch_first=True)
        self.norm1 = nn.LayerNorm(d_emb)
        self.mlp = _Transition(d_emb, _ff_dim(d_emb, d_ff), dropout)
        self.norm2 = nn.LayerNorm(d_emb)
        self.drop = _dropout(dropout)

    def forward(self, s: Tensor, R: Tensor, p: Tensor, mask: Tensor | None = None,
                queries: int | None = None) -> Tensor:
        _check_inputs(s, R, p, mask, self.d_emb)
        q = s if queries is None else s[:, :queries]
        if self.training and self.attn.dropout > 0:  # torch's layer draws the dropout
            a, _ = self.attn(q, s, s, key_padding_mask=mask, need_weights=False)
        else:  # the same attention on its weights, without its per-call overhead
            D, W, b = self.d_emb, self.attn.in_proj_weight, self.attn.in_proj_bias
            k, v = F.linear(s, W[D:], b[D:]).split(D, dim=-1)
            keep = None if mask is None else ~mask[:, None, None, :]
            a = self.attn.out_proj(multi_head(F.linear(q, W[:D], b[:D]), k, v,
                                              self.attn.num_heads, keep))
        x = self.norm1(q + self.drop(a))
        return self.norm2(x + self.drop(self.mlp(x)))
