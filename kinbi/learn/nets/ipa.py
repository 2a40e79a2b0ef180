"""Point IPA: AlphaFold2's invariant point attention, ActionFlow's ``ipa="points"``.

(kinbi's ActionFlow before the thesis's variant, :mod:`kinbi.learn.nets.frame_attention`,
existed; the encoder blocks around either are in :mod:`kinbi.learn.nets.blocks`.)
 Every token i carries a frame T_i = (R_i, p_i) (world frame) and a feature s_i
(D_emb). It follows AlphaFold2's IPA (Jumper et al. 2021, Alg. 22) without the pair
representation.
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

Two layouts compute it: token-major below (:func:`_ipa_core`: few tokens, batch-1 sampling,
and what ``torch.compile`` sees) and feature-major for many tokens and for training, with a
hand-written backward (:mod:`kinbi.learn.nets.ipa_features_first`).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from kinbi.errors import ConfigError, InvalidTargetError
from kinbi.learn.nets.checks import check_heads as _check_heads
from kinbi.learn.nets.checks import check_inputs as _check_inputs
from kinbi.learn.nets.ipa_features_first import NORM_EPS as _NORM_EPS
from kinbi.learn.nets.ipa_features_first import IPATrain, frames_first, ipa_features_first

_FEATURES_FIRST_TOKENS = 1024
"""From this many tokens (B N) on, or whenever gradients are needed, IPA runs in the
feature-major layout (:mod:`kinbi.learn.nets.ipa_features_first`); below, token-major
(:func:`_ipa_core`, fewer operations: batch-1 sampling)."""


def _rotate(R: Tensor, x: Tensor) -> Tensor:
    """R @ x for per-token 3x3 rotations R (..., 3, 3) and coordinate-major points x (..., 3, M):
    a batched matrix product, or under ``torch.compile`` the sum of products, which Inductor
    fuses with its neighbours instead of calling a 3x3 GEMM per token."""
    if torch.compiler.is_compiling():
        return (R[..., :, :, None] * x[..., None, :, :]).sum(-2)
    return R @ x


def _per_head(x: Tensor, heads: int) -> Tensor:
    """Points (B, n, 3, H·m) -> (B, H, n, 3 m), coordinate-major within each head."""
    return x.unflatten(-1, (heads, -1)).permute(0, 3, 1, 2, 4).flatten(-2)


def _heads(x: Tensor, heads: int) -> Tensor:
    """Scalars (B, n, H·C) -> (B, H, n, C) (a view)."""
    return x.unflatten(-1, (heads, -1)).transpose(1, 2)


def _ipa_core(proj: Tensor, R: Tensor, p: Tensor, c: Tensor, mask: Tensor | None,
              queries: int, dims: tuple[int, int, int, int], scalar_weight: float) -> Tensor:
    """IPA between ``to_in`` and ``to_out``: proj (B, N, 3 H C + 3 M) -> (B, N_q, H (C + 4 V)),
    token-major (few tokens: batch-1 sampling, and what ``torch.compile`` sees).

    ``c`` (H,): c_h = w_L γ_h w_C / 2; ``dims`` = (H, C, N_qk, N_v); ``scalar_weight`` =
    w_L / √C.
    """
    H, C, P, V = dims
    B, N = proj.shape[:2]
    Nq, M = queries, H * (2 * P + V)
    q, k, v, pts = proj.split([H * C, H * C, H * C, 3 * M], dim=-1)
    pts = pts.unflatten(-1, (3, M))  # local coordinates (B, N, 3, M)
    # local -> world: x̃ = R_i x + p_i for every point of token i
    world = _rotate(R, pts).add_(p[..., None])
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
    norm = loc.square().sum(-2).add_(_NORM_EPS).sqrt_()  # (B, N_q, H·V)
    return torch.cat([o_s, loc.flatten(2), norm], dim=-1)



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
        if proj is not None and proj.shape != (*s.shape[:2], self.to_in.out_features):
            raise InvalidTargetError(f"proj must be to_in(s) (B, N, {self.to_in.out_features}),"
                                     f" got {tuple(proj.shape)}")
        a = self.w_logits / math.sqrt(self.head_dim)
        B, N, D = s.shape
        grad = torch.is_grad_enabled() and (
            s.requires_grad or R.requires_grad or p.requires_grad
            or (proj is not None and proj.requires_grad)
            or any(t.requires_grad for t in self.parameters()))
        if not torch.compiler.is_compiling() and (grad or B * N >= _FEATURES_FIRST_TOKENS):
            # training, or many tokens: the feature-major layout
            if proj is None:
                projT = torch.addmm(self.to_in.bias[:, None], self.to_in.weight,
                                    s.reshape(B * N, D).t())
            else:
                projT = proj.reshape(B * N, -1).t()
            W_out, b_out = self.to_out.weight, self.to_out.bias
            if grad and torch.is_autocast_enabled(s.device.type):  # bf16 training: in fp32
                with torch.autocast(s.device.type, enabled=False):
                    f32 = (projT, R, p, c, W_out, b_out)
                    return IPATrain.apply(*(t.float() for t in f32), mask, queries, dims, a)
            if grad:
                return IPATrain.apply(projT, R, p, c, W_out, b_out, mask, queries, dims, a)
            RT, pT = frames_first(R, p)
            return ipa_features_first(projT.contiguous(), RT, pT, c, mask, B, N, queries,
                                       dims, a, W_out, b_out)
        if proj is None:
            proj = self.to_in(s)
        return self.to_out(_ipa_core(proj, R, p, c, mask, queries, dims, a))
