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
autograd differentiates it (every operation is a standard one). The transforms run on the
coordinate planes of all chunks at once (:func:`rotate`), the attention in
:func:`~kinbi.learn.nets.attention.attend` (batched products; faster than the fused kernels
for these short sequences). kinbi's other IPA, the
point attention of AlphaFold2 (:class:`~kinbi.learn.nets.ipa.InvariantPointAttention`),
is ``ipa="points"``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from kinbi.errors import ConfigError, InvalidTargetError
from kinbi.learn.nets.attention import attend
from kinbi.learn.nets.checks import check_inputs

CHUNK = 4
"""Entries of one homogeneous 4-vector of a head."""


def check_frame_heads(d_emb: int, heads: int) -> None:
    """The head width D / H must be a positive multiple of :data:`CHUNK`."""
    if d_emb < 1 or heads < 1 or d_emb % heads or (d_emb // heads) % CHUNK:
        raise ConfigError(f"the thesis's IPA needs d_emb ({d_emb}) / heads ({heads}) to be a "
                          f"positive multiple of {CHUNK} (homogeneous 4-vectors)")


def rotate(R: Tensor, x: list[Tensor], transpose: bool = False) -> list[Tensor]:
    """R x (or Rᵀ x) for per-token rotations R (B, N, 3, 3) and vectors given as their three
    coordinate planes x = [x₀, x₁, x₂] (B, N, K) each: the sums of products of whole planes
    (one elementwise kernel per term; a batched 3 x 3 product per token is several times
    slower on CPU)."""
    e = (lambda i, j: R[..., j, i, None]) if transpose else (lambda i, j: R[..., i, j, None])
    return [x[0] * e(i, 0) + x[1] * e(i, 1) + x[2] * e(i, 2) for i in range(3)]


def dot_p(x: list[Tensor], p: Tensor) -> Tensor:
    """p · x for positions p (B, N, 3) and coordinate planes x (B, N, K) each."""
    return x[0] * p[..., 0, None] + x[1] * p[..., 1, None] + x[2] * p[..., 2, None]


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
        if proj is not None and proj.shape != (B, N, 3 * D):
            raise InvalidTargetError(f"proj must be to_in(s) (B, N, {3 * D}), "
                                     f"got {tuple(proj.shape)}")
        D4 = D // CHUNK
        if proj is None:  # the queries only where they are needed
            W, b = self.to_in.weight, self.to_in.bias
            q_in = F.linear(s[:, :Nq], W[:D], b[:D])
            kv_in = F.linear(s, W[D:], b[D:])
        else:
            q_in, kv_in = proj[:, :Nq, :D], proj[..., D:]
        # q' = (T⁻¹)ᵀ q = (R q⃗, q_w − p · R q⃗) for every 4-vector chunk of every head
        x = q_in.unflatten(-1, (D4, CHUNK)).unbind(-1)  # 4 x (B, Nq, D / 4)
        R_q, p_q = R[:, :Nq], p[:, :Nq]
        Rx = rotate(R_q, x[:3])
        q = torch.stack([*Rx, x[3] - dot_p(Rx, p_q)], -1).view(B, Nq, H, C).transpose(1, 2)
        # k' = T k, v' = T v = (R x⃗ + x_w p, x_w)
        y = kv_in.unflatten(-1, (2 * D4, CHUNK)).unbind(-1)  # 4 x (B, N, D / 2)
        Ry = rotate(R, y[:3])
        kv = torch.stack([Ry[i] + y[3] * p[..., i, None] for i in range(3)] + [y[3]], -1)
        k, v = kv.view(B, N, 2, H, C).permute(2, 0, 3, 1, 4)  # (B, H, N, C) each
        keep = None if mask is None else ~mask[:, None, None, :]
        out = attend(q, k, v, keep)  # softmax(q kᵀ / √C) v
        # s = T⁻¹ s' = (Rᵀ (s⃗' − s'_w p), s'_w)
        o = out.transpose(1, 2).reshape(B, Nq, D4, CHUNK).unbind(-1)
        d = [o[i] - o[3] * p_q[..., i, None] for i in range(3)]
        local = torch.stack([*rotate(R_q, d, transpose=True), o[3]], -1)
        return self.to_out(local.view(B, Nq, D))
