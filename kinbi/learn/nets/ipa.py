"""Invariant Point Attention and the two encoder blocks of ActionFlow / noIPA (thesis 8.4.4).

Every token i carries a frame T_i = (R_i, p_i) (world frame) and a feature s_i (D_emb).
IPA follows AlphaFold2's IPA (Jumper et al. 2021, Alg. 22) without the pair representation.
Per head h, from s_i:

- scalar query/key/value q_i, k_i, v_i ∈ R^C, C = D_emb / H;
- N_qk query and key points and N_v value points, produced in the token's local frame and
  mapped to the world by its frame: x̃ = T_i x = R_i x + p_i.

Attention logits (w_L = √(1/2) for two terms, w_C = √(2 / (9 N_qk)), γ_h = softplus(γ̂_h)):

    a_ij = softmax_j( w_L [ q_i·k_j / √C − γ_h w_C / 2 · Σ_m |T_i q_im − T_j k_jm|² ] ).

Outputs per head: o_i = Σ_j a_ij v_j; the value points averaged in the world and mapped back
into the receiving token's frame, o⃗_i = T_i⁻¹ Σ_j a_ij T_j v⃗_jm; and their norms |o⃗_i|.
All are concatenated and projected linearly to D_emb.

Invariance: a global T_δ maps every T_i to T_δ T_i. Distances between world points are
unchanged and T_i⁻¹ T_δ⁻¹ T_δ = T_i⁻¹, so the output depends on relative frames only:
IPA(s, T_δ T) = IPA(s, T).

:class:`MHABlock` is the noIPA counterpart: plain multi-head self-attention that ignores the
frames. In the noIPA model the pose enters the tokens *upstream* instead — (p, quaternion
wxyz of R) (7,) is embedded by an MLP to D_emb and added to the features before the first
block — so that model is not invariant to global transforms.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from kinbi.errors import ConfigError, InvalidTargetError

_NORM_EPS = 1e-8
"""Added under the square root of the output-point norms (finite gradient at 0)."""


def _check_inputs(s: Tensor, R: Tensor, p: Tensor, mask: Tensor | None, d_emb: int) -> None:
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


def _check_heads(d_emb: int, heads: int) -> None:
    if d_emb < 1 or heads < 1 or d_emb % heads:
        raise ConfigError(f"d_emb ({d_emb}) must be a positive multiple of heads ({heads})")


class InvariantPointAttention(nn.Module):
    """IPA self-attention over tokens with frames; invariant to a global SE(3) transform.

    ``forward(s (B, N, D), R (B, N, 3, 3), p (B, N, 3), mask (B, N) bool | None) -> (B, N, D)``.
    ``mask`` is a key-padding mask, True = padded: padded tokens are never attended to (they
    still get an output, computed from the valid tokens).
    """

    def __init__(self, d_emb: int = 64, heads: int = 4, qk_points: int = 4, v_points: int = 8):
        super().__init__()
        _check_heads(d_emb, heads)
        if qk_points < 1 or v_points < 1:
            raise ConfigError(
                f"qk_points and v_points must be >= 1, got {qk_points} and {v_points}")
        self.d_emb, self.heads = d_emb, heads
        self.head_dim = d_emb // heads
        self.qk_points, self.v_points = qk_points, v_points
        self.to_qkv = nn.Linear(d_emb, 3 * d_emb)
        self.to_qk_points = nn.Linear(d_emb, 2 * heads * qk_points * 3)
        self.to_v_points = nn.Linear(d_emb, heads * v_points * 3)
        # softplus(γ̂) = 1 at initialisation
        self.point_weight = nn.Parameter(torch.full((heads,), math.log(math.e - 1.0)))
        self.to_out = nn.Linear(heads * (self.head_dim + 4 * v_points), d_emb)
        self.w_logits = math.sqrt(1.0 / 2.0)
        self.w_points = math.sqrt(2.0 / (9.0 * qk_points))

    def forward(self, s: Tensor, R: Tensor, p: Tensor, mask: Tensor | None = None) -> Tensor:
        _check_inputs(s, R, p, mask, self.d_emb)
        B, N, _ = s.shape
        H, C, P, V = self.heads, self.head_dim, self.qk_points, self.v_points

        q, k, v = self.to_qkv(s).view(B, N, 3, H, C).unbind(2)  # (B, N, H, C) each
        qk_pts = self.to_qk_points(s).view(B, N, 2, H * P, 3)
        v_pts = self.to_v_points(s).view(B, N, H * V, 3)

        # local -> world: x̃ = R_i x + p_i for every point of token i
        pb = p[:, :, None]  # (B, N, 1, 3)
        q_pts = torch.einsum("bnxy,bnmy->bnmx", R, qk_pts[:, :, 0]) + pb  # (B, N, H·P, 3)
        k_pts = torch.einsum("bnxy,bnmy->bnmx", R, qk_pts[:, :, 1]) + pb
        v_pts = torch.einsum("bnxy,bnmy->bnmx", R, v_pts) + pb  # (B, N, H·V, 3)

        # scalar term (B, H, N, N)
        logits_s = torch.einsum("bihc,bjhc->bhij", q, k) / math.sqrt(C)
        # point term: Σ_m |q̃_im − k̃_jm|² = |q̃_i|² + |k̃_j|² − 2 q̃_i·k̃_j (B, H, N, N), by
        # matrix products (the difference tensor (B, N, N, H, P, 3) costs ~1.6x the time)
        q_pts = q_pts.reshape(B, N, H, P * 3)
        k_pts = k_pts.reshape(B, N, H, P * 3)
        dot = torch.einsum("bihx,bjhx->bhij", q_pts, k_pts)
        q_sq = q_pts.square().sum(-1).transpose(1, 2)[..., :, None]  # (B, H, N, 1)
        k_sq = k_pts.square().sum(-1).transpose(1, 2)[..., None, :]  # (B, H, 1, N)
        dist2 = (q_sq + k_sq - 2.0 * dot).clamp_min(0.0)
        gamma = F.softplus(self.point_weight)[None, :, None, None]  # (1, H, 1, 1)
        logits = self.w_logits * (logits_s - 0.5 * self.w_points * gamma * dist2)
        if mask is not None:
            logits = logits.masked_fill(mask[:, None, None, :], float("-inf"))
        attn = logits.softmax(-1)  # (B, H, N_i, N_j)

        o_s = torch.einsum("bhij,bjhc->bihc", attn, v).reshape(B, N, H * C)
        v_pts = v_pts.view(B, N, H, V, 3)
        o_pts = torch.einsum("bhij,bjhvx->bihvx", attn, v_pts).reshape(B, N, H * V, 3)
        # world -> local frame of the receiving token: R_iᵀ (x − p_i)
        o_pts = torch.einsum("bnyx,bnmy->bnmx", R, o_pts - pb)
        o_norm = torch.sqrt(o_pts.square().sum(-1) + _NORM_EPS)  # (B, N, H·V)
        out = torch.cat([o_s, o_pts.reshape(B, N, H * V * 3), o_norm], dim=-1)
        return self.to_out(out)


class _Transition(nn.Module):
    """Position-wise MLP D -> d_ff -> D with GELU."""

    def __init__(self, d_emb: int, d_ff: int, dropout: float):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(d_emb, d_ff), nn.GELU(), nn.Dropout(dropout),
                                 nn.Linear(d_ff, d_emb))

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


def _ff_dim(d_emb: int, d_ff: int | None) -> int:
    d_ff = 4 * d_emb if d_ff is None else d_ff
    if d_ff < 1:
        raise ConfigError(f"d_ff must be >= 1, got {d_ff}")
    return d_ff


def _check_dropout(dropout: float) -> None:
    if not 0.0 <= dropout < 1.0:
        raise ConfigError(f"dropout must be in [0, 1), got {dropout}")


class IPABlock(nn.Module):
    """Encoder block with IPA (post-norm): x = LN(s + IPA(s, T)); out = LN(x + MLP(x)).

    ``forward(s (B, N, D), R (B, N, 3, 3), p (B, N, 3), mask (B, N) bool | None) -> (B, N, D)``,
    invariant to a global SE(3) transform of all frames; the frames pass through unchanged.
    """

    def __init__(self, d_emb: int = 64, heads: int = 4, qk_points: int = 4, v_points: int = 8,
                 d_ff: int | None = None, dropout: float = 0.0):
        super().__init__()
        _check_dropout(dropout)
        self.attn = InvariantPointAttention(d_emb, heads, qk_points, v_points)
        self.norm1 = nn.LayerNorm(d_emb)
        self.mlp = _Transition(d_emb, _ff_dim(d_emb, d_ff), dropout)
        self.norm2 = nn.LayerNorm(d_emb)
        self.drop = nn.Dropout(dropout)

    def forward(self, s: Tensor, R: Tensor, p: Tensor, mask: Tensor | None = None) -> Tensor:
        x = self.norm1(s + self.drop(self.attn(s, R, p, mask)))
        return self.norm2(x + self.drop(self.mlp(x)))


class MHABlock(nn.Module):
    """noIPA counterpart of :class:`IPABlock`: plain multi-head self-attention, same layout.

    Same ``forward(s, R, p, mask)`` signature; R and p are ignored. The noIPA model embeds
    (p, wxyz quaternion of R) into the tokens upstream, before the first block, so the pose
    information still reaches the attention but without any invariance.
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
        self.drop = nn.Dropout(dropout)

    def forward(self, s: Tensor, R: Tensor, p: Tensor, mask: Tensor | None = None) -> Tensor:
        _check_inputs(s, R, p, mask, self.d_emb)
        a, _ = self.attn(s, s, s, key_padding_mask=mask, need_weights=False)
        x = self.norm1(s + self.drop(a))
        return self.norm2(x + self.drop(self.mlp(x)))
