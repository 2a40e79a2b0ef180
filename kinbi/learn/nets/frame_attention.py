"""The thesis's simplified IPA (section 8.4.4): attention through relative frames.

Every token i carries a frame T_i = (R_i, p_i) ∈ SE(3) and a feature s_i ∈ R^D. As in
multi-head attention one linear layer gives q_i, k_i, v_i ∈ R^D, split into H heads of
C = D / H entries; C is a multiple of 4 and each head vector is read as C / 4 homogeneous
4-vectors x = (x⃗, x_w), which the token's frame transforms:

    q'_i = (T_i⁻¹)ᵀ q_i = (R_i q⃗, q_w − p_i · R_i q⃗),
    k'_j = T_j k_j     = (R_j k⃗ + k_w p_j, k_w),          v'_j = T_j v_j (likewise).

Per head the logits are the dot products of whole head vectors,

    a_ij = softmax_j( q'_i · k'_j / √C ) = softmax_j( Σ_chunks q_iᵀ T_i⁻¹ T_j k_j / √C ),

which depend on the relative transforms T_i⁻¹ T_j only. The values are mixed in the world
and mapped back into the receiving token's frame, s'_i = Σ_j a_ij v'_j,
s_i = T_i⁻¹ s'_i = (R_iᵀ (s⃗' − s'_w p_i), s'_w), and a last linear layer maps the H heads
back to D. A global T_δ maps every T_i to T_δ T_i and leaves T_i⁻¹ T_j, hence the output,
unchanged: FrameAttention(s, T_δ T) = FrameAttention(s, T).

The parameters are those of multi-head attention (``to_in`` D → 3 D, ``to_out`` D → D);
autograd differentiates it (every operation is a standard one). kinbi's other IPA, the
point attention of AlphaFold2 (:class:`~kinbi.learn.nets.ipa.InvariantPointAttention`),
is ``ipa="points"``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from kinbi.errors import ConfigError, InvalidTargetError
from kinbi.learn.nets.checks import check_inputs

CHUNK = 4
"""Entries of one homogeneous 4-vector of a head."""


def check_frame_heads(d_emb: int, heads: int) -> None:
    """The head width D / H must be a positive multiple of :data:`CHUNK`."""
    if d_emb < 1 or heads < 1 or d_emb % heads or (d_emb // heads) % CHUNK:
        raise ConfigError(f"the thesis's IPA needs d_emb ({d_emb}) / heads ({heads}) to be a "
                          f"positive multiple of {CHUNK} (homogeneous 4-vectors)")


def to_world(chunks: Tensor, R: Tensor, p: Tensor, n_query: int) -> Tensor:
    """Transform q, k, v chunks into the world: chunks (B, N, 3 K, 4) (K = D / 4 chunks of
    q, then of k, then of v) -> (B, N, 3 K, 4) with q' = (T⁻¹)ᵀ q for the first ``n_query``
    tokens' q chunks and k' = T k, v' = T v (R (B, N, 3, 3), p (B, N, 3))."""
    K = chunks.shape[2] // 3
    x, w = chunks[..., :3], chunks[..., 3:]  # (B, N, 3K, 3), (B, N, 3K, 1)
    Rx = x @ R.transpose(-1, -2)  # R x for every chunk (row vectors)
    pq = p[:, :n_query, None, :]
    q_w = w[:, :n_query, :K] - (Rx[:, :n_query, :K] * pq).sum(-1, keepdim=True)
    q = torch.cat([Rx[:, :n_query, :K], q_w], dim=-1)  # (B, Nq, K, 4)
    kv = torch.cat([Rx[:, :, K:] + w[:, :, K:] * p[:, :, None, :], w[:, :, K:]], dim=-1)
    return q, kv  # (B, Nq, K, 4), (B, N, 2K, 4)


def to_local(o: Tensor, R: Tensor, p: Tensor) -> Tensor:
    """s = T⁻¹ s' for attention outputs o (B, Nq, K, 4) in the world and the receiving
    tokens' frames R (B, Nq, 3, 3), p (B, Nq, 3): (Rᵀ (s⃗' − s'_w p), s'_w)."""
    d = o[..., :3] - o[..., 3:] * p[:, :, None, :]
    return torch.cat([d @ R, o[..., 3:]], dim=-1)


class FrameAttention(nn.Module):
    """The thesis's IPA as self-attention (module docstring); invariant to a global SE(3)
    transform of all frames.

    ``forward(s (B, N, D), R (B, N, 3, 3), p (B, N, 3), mask (B, N) bool | None, queries:
    int | None, proj (B, N, 3 D) | None) -> (B, N_q, D)``: ``mask`` a key-padding mask
    (True = padded); ``queries``: only the first N_q tokens get an output (all are attended
    to); ``proj``: ``to_in(s)`` if the caller has it cheaper (ActionFlow splits it into
    parts fixed over a chunk).
    """

    def __init__(self, d_emb: int = 64, heads: int = 4):
        super().__init__()
        check_frame_heads(d_emb, heads)
        self.d_emb, self.heads = d_emb, heads
        self.head_dim = d_emb // heads
        self.to_in = nn.Linear(d_emb, 3 * d_emb)
        self.to_out = nn.Linear(d_emb, d_emb)

    def forward(self, s: Tensor, R: Tensor, p: Tensor, mask: Tensor | None = None,
                queries: int | None = None, proj: Tensor | None = None) -> Tensor:
        check_inputs(s, R, p, mask, self.d_emb)
        B, N, D = s.shape
        H, C = self.heads, self.head_dim
        Nq = N if queries is None else queries
        if proj is None:
            proj = self.to_in(s)
        elif proj.shape != (B, N, 3 * D):
            raise InvalidTargetError(f"proj must be to_in(s) (B, N, {3 * D}), "
                                     f"got {tuple(proj.shape)}")
        q, kv = to_world(proj.view(B, N, 3 * D // CHUNK, CHUNK), R, p, Nq)
        q = q.reshape(B, Nq, H, C).transpose(1, 2)  # (B, H, Nq, C)
        k, v = kv.reshape(B, N, 2, H, C).permute(2, 0, 3, 1, 4)  # (B, H, N, C) each
        logits = (q @ k.transpose(-1, -2)).mul_(1.0 / math.sqrt(C))  # (B, H, Nq, N)
        if mask is not None:
            logits = logits.masked_fill(mask[:, None, None, :], float("-inf"))
        o = (logits.softmax(-1) @ v).transpose(1, 2)  # (B, Nq, H, C), world frame
        local = to_local(o.reshape(B, Nq, D // CHUNK, CHUNK), R[:, :Nq], p[:, :Nq])
        return self.to_out(local.reshape(B, Nq, D))
