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


def _rotate(R: Tensor, x: Tensor) -> Tensor:
    """R @ x for per-token 3x3 rotations R (..., 3, 3) and coordinate-major points x (..., 3, M).

    Under ``torch.compile`` the sum of products, which Inductor fuses with its neighbours;
    eagerly a batched matrix product, except for many tokens with few points (9 M < 400,
    where ATen's bmm falls back to a slow naive loop): there three row-times-points sums,
    about twice as fast at batch 128.
    """
    if torch.compiler.is_compiling():
        return (R[..., :, :, None] * x[..., None, :, :]).sum(-2)
    if 9 * x.shape[-1] >= 400 or R.numel() < 9 * 1024:
        return R @ x
    x0, x1, x2 = x[..., None, 0, :], x[..., None, 1, :], x[..., None, 2, :]  # (..., 1, M)
    return R[..., 0:1] * x0 + R[..., 1:2] * x1 + R[..., 2:3] * x2


def _per_head(x: Tensor, heads: int) -> Tensor:
    """Points (B, n, 3, H·m) -> (B, H, n, 3 m), coordinate-major within each head."""
    return x.unflatten(-1, (heads, -1)).permute(0, 3, 1, 2, 4).flatten(-2)


def _heads(x: Tensor, heads: int) -> Tensor:
    """Scalars (B, n, H·C) -> (B, H, n, C) (a view)."""
    return x.unflatten(-1, (heads, -1)).transpose(1, 2)


def _ipa_core(proj: Tensor, R: Tensor, p: Tensor, c: Tensor, mask: Tensor | None,
              queries: int, dims: tuple[int, int, int, int], scalar_weight: float,
              keep: bool = False):
    """IPA between ``to_in`` and ``to_out``: proj (B, N, 3 H C + 3 M) -> (B, N_q, H (C + 4 V)).

    ``c`` (H,): c_h = w_L γ_h w_C / 2; ``dims`` = (H, C, N_qk, N_v); ``scalar_weight`` =
    w_L / √C. With ``keep`` also the intermediate tensors :class:`_IPACore` needs.
    """
    H, C, P, V = dims
    B, N = proj.shape[:2]
    Nq, M = queries, H * (2 * P + V)
    q, k, v, pts = proj.split([H * C, H * C, H * C, 3 * M], dim=-1)
    pts = pts.unflatten(-1, (3, M))  # local coordinates (B, N, 3, M)
    # local -> world: x̃ = R_i x + p_i for every point of token i
    world = _rotate(R, pts) + p[..., None]
    q_pts, k_pts, v_pts = world.split([H * P, H * P, H * V], dim=-1)
    q_pts, k_pts, v_pts = _per_head(q_pts[:, :Nq], H), _per_head(k_pts, H), _per_head(v_pts, H)
    cc = c[:, None, None]  # (H, 1, 1)
    q_aug = torch.cat([_heads(q[:, :Nq], H) * scalar_weight, q_pts * (2.0 * cc),
                       (-cc).expand(B, H, Nq, 1)], dim=-1)  # (B, H, N_q, C + 3 P + 1)
    k_aug = torch.cat([_heads(k, H), k_pts, k_pts.square().sum(-1, keepdim=True)], dim=-1)
    v_aug = torch.cat([_heads(v, H), v_pts], dim=-1)  # (B, H, N, C + 3 V)
    logits = q_aug @ k_aug.transpose(-1, -2)  # (B, H, N_q, N)
    if mask is not None:
        logits = logits.masked_fill(mask[:, None, None, :], float("-inf"))
    attn = logits.softmax(-1)
    o = (attn @ v_aug).transpose(1, 2)  # (B, N_q, H, C + 3 V)
    o_s = o[..., :C].flatten(2)  # (B, N_q, H·C)
    # world -> local frame of the receiving token: R_iᵀ (x − p_i), (B, N_q, 3, H·V)
    d = o[..., C:].unflatten(-1, (3, V)).transpose(2, 3).reshape(B, Nq, 3, H * V) \
        - p[:, :Nq, :, None]
    loc = _rotate(R[:, :Nq].transpose(-1, -2), d)
    norm = torch.sqrt(loc.square().sum(-2) + _NORM_EPS)  # (B, N_q, H·V)
    out = torch.cat([o_s, loc.flatten(2), norm], dim=-1)
    if keep:
        return out, (pts, q_pts, q_aug, k_aug, v_aug, k_pts, attn, d, loc, norm)
    return out


class _IPACore(torch.autograd.Function):
    """:func:`_ipa_core` with a hand-written backward: the same gradients as autograd's in
    about a third of the memory passes (no zero-filled slice gradients, no copies between
    layouts beyond one per tensor); training at batch 128 spends much of IPA's time there."""

    @staticmethod
    def forward(ctx, proj, R, p, c, mask, queries, dims, scalar_weight):
        out, saved = _ipa_core(proj, R, p, c, mask, queries, dims, scalar_weight, keep=True)
        ctx.save_for_backward(R, p, c, *saved)
        ctx.queries, ctx.dims, ctx.scalar_weight = queries, dims, scalar_weight
        return out

    @staticmethod
    def backward(ctx, g_out):
        R, p, c, pts, q_pts, q_aug, k_aug, v_aug, k_pts, attn, d, loc, norm = ctx.saved_tensors
        H, C, P, V = ctx.dims
        Nq, a = ctx.queries, ctx.scalar_weight
        B, N = R.shape[:2]
        HC, HP, HV, M = H * C, H * P, H * V, H * (2 * P + V)
        g_os, g_loc, g_norm = g_out.split([HC, 3 * HV, HV], dim=-1)
        g_loc = g_loc.unflatten(-1, (3, HV)) + loc * (g_norm / norm)[..., None, :]
        g_d = _rotate(R[:, :Nq], g_loc)  # (B, N_q, 3, H·V)
        g_o = g_out.new_empty(B, H, Nq, C + 3 * V)
        g_o[..., :C].copy_(g_os.unflatten(-1, (H, C)).transpose(1, 2))
        g_o[..., C:].unflatten(-1, (3, V)).copy_(
            g_d.unflatten(-1, (H, V)).permute(0, 3, 1, 2, 4))
        g_attn = g_o @ v_aug.transpose(-1, -2)  # (B, H, N_q, N)
        g_v_aug = attn.transpose(-1, -2) @ g_o  # (B, H, N, C + 3 V)
        g_logits = torch._softmax_backward_data(g_attn, attn, -1, attn.dtype)
        g_q_aug = g_logits @ k_aug  # (B, H, N_q, E)
        g_k_aug = g_logits.transpose(-1, -2) @ q_aug  # (B, H, N, E)
        g_qp = g_q_aug[..., C:C + 3 * P]  # gradient of 2 c q̃
        g_c = 2.0 * (g_qp * q_pts).sum((0, 2, 3)) - g_q_aug[..., -1].sum((0, 2))
        # gradient of proj = [q | k | v | local points (3, M)]
        g_proj = g_out.new_empty(B, N, 3 * HC + 3 * M)
        g_q = g_proj[..., :HC].unflatten(-1, (H, C)).transpose(1, 2)  # views into g_proj
        g_k = g_proj[..., HC:2 * HC].unflatten(-1, (H, C)).transpose(1, 2)
        g_v = g_proj[..., 2 * HC:3 * HC].unflatten(-1, (H, C)).transpose(1, 2)
        torch.mul(g_q_aug[..., :C], a, out=g_q[:, :, :Nq])
        g_k.copy_(g_k_aug[..., :C])
        g_v.copy_(g_v_aug[..., :C])
        g_world = g_out.new_empty(B, N, 3, M)

        def world_part(start: int, m: int) -> Tensor:  # (B, H, N, 3, m) view of g_world
            return g_world[..., start:start + H * m].unflatten(-1, (H, m)).permute(0, 3, 1, 2, 4)

        g_wq = world_part(0, P)
        torch.mul(g_qp.unflatten(-1, (3, P)), 2.0 * c[:, None, None, None], out=g_wq[:, :, :Nq])
        # |k̃|² column: d|k̃|²/dk̃ = 2 k̃
        torch.addcmul(g_k_aug[..., C:C + 3 * P].unflatten(-1, (3, P)),
                      k_pts.unflatten(-1, (3, P)), g_k_aug[..., -1:, None], value=2.0,
                      out=world_part(HP, P))
        world_part(2 * HP, V).copy_(g_v_aug[..., C:].unflatten(-1, (3, V)))
        if Nq < N:
            g_q[:, :, Nq:].zero_()
            g_wq[:, :, Nq:].zero_()
        g_proj[..., 3 * HC:].unflatten(-1, (3, M)).copy_(_rotate(R.transpose(-1, -2), g_world))
        g_R = g_p = None
        if ctx.needs_input_grad[1]:
            g_R = g_world @ pts.transpose(-1, -2)  # (B, N, 3, 3)
            g_R[:, :Nq] += d @ g_loc.transpose(-1, -2)
        if ctx.needs_input_grad[2]:
            g_p = g_world.sum(-1)
            g_p[:, :Nq] -= g_d.sum(-1)
        return g_proj, g_R, g_p, g_c, None, None, None, None


class InvariantPointAttention(nn.Module):
    """IPA self-attention over tokens with frames; invariant to a global SE(3) transform.

    ``forward(s (B, N, D), R (B, N, 3, 3), p (B, N, 3), mask (B, N) bool | None,
    queries: int | None) -> (B, N_q, D)``. ``mask`` is a key-padding mask, True = padded:
    padded tokens are never attended to (they still get an output, computed from the valid
    tokens). ``queries``: only the first N_q = ``queries`` tokens get an output (all N are
    still attended to); ``None``: all. ``proj``: ``to_in(s)`` if the caller has it cheaper
    (it is linear in s: ActionFlow splits it into parts fixed over a chunk or a batch).

    Layout (few, large kernels). One linear layer ``to_in`` gives per token the scalar
    q, k, v (H·C each) and all 2 H·N_qk + H·N_v points, coordinate-major (3, M), so one
    batched product R_i x + p_i maps them to the world. Both logit terms come from one
    product per head of augmented vectors,

        [w_L q_i / √C, 2 c_h q̃_i, −c_h] · [k_j, k̃_j, |k̃_j|²],   c_h = w_L γ_h w_C / 2,

    which is the logit above minus w_L γ_h w_C / 2 · |q̃_i|², a constant over j that the
    softmax cancels; the scalar and point values share one attention product. (Checkpoints
    of the earlier layout, ``to_qkv`` / ``to_qk_points`` / ``to_v_points``, are converted
    when loaded.)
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
        self.points = heads * (2 * qk_points + v_points)  # M
        in_rows, out_cols = self._layout()
        # initial values drawn as for separate layers (the same network for a seed)
        separate = [nn.Linear(d_emb, 3 * d_emb), nn.Linear(d_emb, 2 * heads * qk_points * 3),
                    nn.Linear(d_emb, heads * v_points * 3)]
        out = nn.Linear(heads * (self.head_dim + 4 * v_points), d_emb)
        self.to_in = nn.utils.skip_init(nn.Linear, d_emb, 3 * d_emb + 3 * self.points)
        self.to_out = nn.utils.skip_init(nn.Linear, out.in_features, d_emb)
        with torch.no_grad():
            self.to_in.weight.copy_(torch.cat([m.weight for m in separate])[in_rows])
            self.to_in.bias.copy_(torch.cat([m.bias for m in separate])[in_rows])
            self.to_out.weight.copy_(out.weight[:, out_cols])
            self.to_out.bias.copy_(out.bias)
        # softplus(γ̂) = 1 at initialisation
        self.point_weight = nn.Parameter(torch.full((heads,), math.log(math.e - 1.0)))
        self.w_logits = math.sqrt(1.0 / 2.0)
        self.w_points = math.sqrt(2.0 / (9.0 * qk_points))

    def _layout(self) -> tuple[Tensor, Tensor]:
        """Index maps from the separate-layer layout to this one.

        ``in_rows[r]``: the row of cat(to_qkv, to_qk_points, to_v_points) that is row r of
        ``to_in``; ``out_cols[c]``: the column of the old ``to_out`` (o_s (h, c), o⃗ (h, v,
        xyz), |o⃗| (h, v)) that is column c here (o_s (h, c), o⃗ (xyz, h, v), |o⃗| (h, v)).
        """
        H, C, P, V = self.heads, self.head_dim, self.qk_points, self.v_points
        scalar = torch.arange(3 * H * C)
        base = 3 * H * C
        # old point rows: q points (h·P + j, x), k points, then v points (h·V + j, x)
        old_q = base + torch.arange(H * P * 3).view(H * P, 3)
        old_k = base + H * P * 3 + torch.arange(H * P * 3).view(H * P, 3)
        old_v = base + 2 * H * P * 3 + torch.arange(H * V * 3).view(H * V, 3)
        points = torch.cat([old_q, old_k, old_v])  # (M, 3)
        in_rows = torch.cat([scalar, points.t().reshape(-1)])  # coordinate-major
        HC, HV = H * C, H * V
        o_pts = HC + torch.arange(HV * 3).view(HV, 3).t().reshape(-1)
        out_cols = torch.cat([torch.arange(HC), o_pts, HC + 3 * HV + torch.arange(HV)])
        return in_rows, out_cols

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        old = [prefix + n for n in ("to_qkv", "to_qk_points", "to_v_points")]
        if old[0] + ".weight" in state_dict and prefix + "to_in.weight" not in state_dict:
            in_rows, out_cols = self._layout()
            for what in ("weight", "bias"):
                fused = torch.cat([state_dict.pop(f"{n}.{what}") for n in old])
                state_dict[f"{prefix}to_in.{what}"] = fused[in_rows.to(fused.device)]
            key = prefix + "to_out.weight"
            if key in state_dict:
                state_dict[key] = state_dict[key][:, out_cols.to(state_dict[key].device)]
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def forward(self, s: Tensor, R: Tensor, p: Tensor, mask: Tensor | None = None,
                queries: int | None = None, proj: Tensor | None = None) -> Tensor:
        _check_inputs(s, R, p, mask, self.d_emb)
        queries = s.shape[1] if queries is None else queries
        dims = (self.heads, self.head_dim, self.qk_points, self.v_points)
        c = (0.5 * self.w_logits * self.w_points) * F.softplus(self.point_weight)
        if proj is None:
            proj = self.to_in(s)
        elif proj.shape != (*s.shape[:2], self.to_in.out_features):
            raise InvalidTargetError(f"proj must be to_in(s) (B, N, {self.to_in.out_features}),"
                                     f" got {tuple(proj.shape)}")
        args = (proj, R, p, c, mask, queries, dims, self.w_logits / math.sqrt(self.head_dim))
        if torch.is_grad_enabled() and not torch.compiler.is_compiling() and any(
                t.requires_grad for t in (proj, R, p, c)):
            out = _IPACore.apply(*args)
        else:
            out = _ipa_core(*args)
        return self.to_out(out)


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
    """Dropout, or for p = 0 the identity (no dropout call in traced graphs)."""
    return nn.Dropout(p) if p > 0 else nn.Identity()


def _check_dropout(dropout: float) -> None:
    if not 0.0 <= dropout < 1.0:
        raise ConfigError(f"dropout must be in [0, 1), got {dropout}")


class IPABlock(nn.Module):
    """Encoder block with IPA (post-norm): x = LN(s + IPA(s, T)); out = LN(x + MLP(x)).

    ``forward(s (B, N, D), R (B, N, 3, 3), p (B, N, 3), mask (B, N) bool | None, queries,
    proj) -> (B, N_q, D)`` (``queries``, ``proj``: see :class:`InvariantPointAttention`),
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
        self.drop = _dropout(dropout)

    def forward(self, s: Tensor, R: Tensor, p: Tensor, mask: Tensor | None = None,
                queries: int | None = None, proj: Tensor | None = None) -> Tensor:
        a = self.attn(s, R, p, mask, queries, proj)
        x = self.norm1((s if queries is None else s[:, :queries]) + self.drop(a))
        return self.norm2(x + self.drop(self.mlp(x)))


class MHABlock(nn.Module):
    """noIPA counterpart of :class:`IPABlock`: plain multi-head self-attention, same layout.

    Same ``forward(s, R, p, mask, queries)`` signature; R and p are ignored. The noIPA model embeds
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
        self.drop = _dropout(dropout)

    def forward(self, s: Tensor, R: Tensor, p: Tensor, mask: Tensor | None = None,
                queries: int | None = None) -> Tensor:
        _check_inputs(s, R, p, mask, self.d_emb)
        q = s if queries is None else s[:, :queries]
        a, _ = self.attn(q, s, s, key_padding_mask=mask, need_weights=False)
        x = self.norm1(q + self.drop(a))
        return self.norm2(x + self.drop(self.mlp(x)))
