"""Point IPA and the two encoder blocks of ActionFlow / noIPA (thesis 8.4.4).

The blocks: :class:`IPABlock` runs either the thesis's IPA (``ipa="thesis"``, the
default of the ``actionflow`` policy: :mod:`kinbi.learn.nets.frame_attention`) or the point
IPA below (``ipa="points"``, kinbi's ActionFlow before the thesis's variant existed).

Point IPA. Every token i carries a frame T_i = (R_i, p_i) (world frame) and a feature s_i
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

from kinbi.errors import ConfigError, InvalidTargetError, UnknownNameError
from kinbi.learn.nets.attention import multi_head
from kinbi.learn.nets.checks import check_heads as _check_heads
from kinbi.learn.nets.checks import check_inputs as _check_inputs
from kinbi.learn.nets.frame_attention import FrameAttention

_NORM_EPS = 1e-8
"""Added under the square root of the output-point norms (finite gradient at 0)."""

_FEATURES_FIRST_TOKENS = 1024
"""From this many tokens (B N) on, or whenever gradients are needed, IPA runs in the
feature-major layout (:func:`_ipa_features_first`); below, token-major (:func:`_ipa_core`,
fewer operations: batch-1 sampling)."""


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


def _rotate_rows(RT: Tensor, x: Tensor, out: Tensor, transpose: bool = False) -> Tensor:
    """Feature-major R x: out[i] = Σ_j R[i, j] x[j] (R[j, i] with ``transpose``) for
    rotations RT (3, 3, T) (entry (i, j) of every token's R) and points x, out (3, m, T)."""
    for i in range(3):
        r = [RT[j, i] if transpose else RT[i, j] for j in range(3)]
        torch.mul(x[0], r[0], out=out[i])
        out[i].addcmul_(x[1], r[1])
        out[i].addcmul_(x[2], r[2])
    return out


def _ipa_features_first(projT: Tensor, RT: Tensor, pT: Tensor, c: Tensor, mask: Tensor | None,
                        B: int, N: int, Nq: int, dims: tuple[int, int, int, int], a: float,
                        W_out: Tensor, b_out: Tensor, keep: bool = False):
    """:func:`_ipa_core` and ``to_out`` in the feature-major layout, for many tokens.

    projT (F, T = B N) is ``to_in`` of the tokens with the token as the last, contiguous
    dimension; RT (3, 3, T) and pT (3, T) the frames likewise. Every elementwise step then
    runs over runs of T (or N) contiguous values, instead of the few values per head and
    coordinate of the token-major layout, and the batched products read their operands in
    place: about 15 % less time than the token-major forward and backward at batch 128.
    Returns out (B, N_q, D) and, with ``keep``, what :class:`_IPATrain` needs.
    """
    H, C, P, V = dims
    T, Tq = B * N, B * Nq
    HC, HP, HV, M = H * C, H * P, H * V, H * (2 * P + V)
    E, Ev = C + 3 * P + 1, C + 3 * V
    q, k, v = projT[:HC].view(H, C, B, N), projT[HC:2 * HC].view(H, C, T), \
        projT[2 * HC:3 * HC].view(H, C, T)
    pts = projT[3 * HC:].view(3, M, T)
    world = _rotate_rows(RT, pts, projT.new_empty(3, M, T))
    world += pT[:, None]
    cc = c[None, None, :, None, None]  # broadcast over (3, P, H, B, Nq)
    q_aug = projT.new_empty(E, H, B, Nq)
    torch.mul(q[..., :Nq].transpose(0, 1), a, out=q_aug[:C])
    q_w = world[:, :HP].view(3, H, P, B, N)[..., :Nq]  # q̃ (3, H, P, B, Nq)
    torch.mul(q_w.transpose(1, 2), 2.0 * cc, out=q_aug[C:C + 3 * P].view(3, P, H, B, Nq))
    q_aug[-1] = -c[:, None, None]
    k_aug = projT.new_empty(E, H, T)
    k_aug[:C] = k.transpose(0, 1)
    k_aug[C:C + 3 * P].view(3, P, H, T).copy_(world[:, HP:2 * HP].view(3, H, P, T).transpose(1, 2))
    torch.sum(k_aug[C:C + 3 * P].square(), 0, out=k_aug[-1])
    v_aug = projT.new_empty(Ev, H, T)
    v_aug[:C] = v.transpose(0, 1)
    v_aug[C:].view(3, V, H, T).copy_(world[:, 2 * HP:].view(3, H, V, T).transpose(1, 2))
    Q = q_aug.view(E, H * B, Nq).permute(1, 2, 0)  # (HB, Nq, E)
    KT = k_aug.view(E, H * B, N).permute(1, 0, 2)  # (HB, E, N)
    logits = torch.bmm(Q, KT)  # (HB, Nq, N)
    if mask is not None:
        logits.view(H, B, Nq, N).masked_fill_(mask[None, :, None, :], float("-inf"))
    attn = logits.softmax(-1)
    VT = v_aug.view(Ev, H * B, N).permute(1, 0, 2)  # (HB, Ev, N)
    oT = torch.bmm(VT, attn.transpose(1, 2)).view(H, B, Ev, Nq)
    X = projT.new_empty(HC + 4 * HV, B, Nq)
    X[:HC].view(H, C, B, Nq).copy_(oT[:, :, :C].transpose(1, 2))
    d = projT.new_empty(3, H, V, B, Nq)
    pq = pT.view(3, B, N)[..., :Nq]
    torch.sub(oT[:, :, C:].view(H, B, 3, V, Nq).permute(2, 0, 3, 1, 4), pq[:, None, None], out=d)
    d = d.view(3, HV, Tq)
    RTq = RT.view(3, 3, B, N)[..., :Nq].reshape(3, 3, Tq)
    loc = _rotate_rows(RTq, d, X[HC:HC + 3 * HV].view(3, HV, Tq), transpose=True)
    norm = X[-HV:].view(HV, Tq)
    torch.sum(loc.square(), 0, out=norm)
    norm.add_(_NORM_EPS).sqrt_()
    X2 = X.view(-1, Tq)
    out = torch.addmm(b_out, X2.t(), W_out.t()).view(B, Nq, -1)
    if keep:
        return out, (world, pts, q_aug, k_aug, v_aug, attn, d, loc, norm, X2, RTq)
    return out


def _frames_first(R: Tensor, p: Tensor) -> tuple[Tensor, Tensor]:
    """Frames R (B, N, 3, 3), p (B, N, 3) as RT (3, 3, B N), pT (3, B N)."""
    T = R.shape[0] * R.shape[1]
    return R.reshape(T, 9).t().contiguous().view(3, 3, T), p.reshape(T, 3).t().contiguous()


class _IPATrain(torch.autograd.Function):
    """IPA after ``to_in`` (and with ``to_out``) in the feature-major layout, with a
    hand-written backward (the same gradients as autograd through the forward, tested
    against finite differences, without its zero-filled slice gradients and layout copies).

    ``apply(projT (F, B N), R, p, c (H,), W_out, b_out, mask, N_q, dims, a) -> (B, N_q, D)``.
    Under autocast (``--precision bf16``) :class:`InvariantPointAttention` runs it in
    float32 (inputs cast up, autocast off inside), on any device.
    """

    @staticmethod
    def forward(ctx, projT, R, p, c, W_out, b_out, mask, Nq, dims, a):
        B, N = R.shape[:2]
        RT, pT = _frames_first(R, p)
        out, saved = _ipa_features_first(projT.contiguous(), RT, pT, c, mask, B, N, Nq, dims,
                                         a, W_out, b_out, keep=True)
        ctx.save_for_backward(RT, c, W_out, *saved)
        ctx.B, ctx.N, ctx.Nq, ctx.dims, ctx.a = B, N, Nq, dims, a
        return out

    @staticmethod
    def backward(ctx, g_out):  # noqa: C901 - one pass back through the forward
        RT, c, W_out, world, pts, q_aug, k_aug, v_aug, attn, d, loc, norm, X2, RTq = \
            ctx.saved_tensors
        B, N, Nq, (H, C, P, V), a = ctx.B, ctx.N, ctx.Nq, ctx.dims, ctx.a
        T, Tq = B * N, B * Nq
        HC, HP, HV, M = H * C, H * P, H * V, H * (2 * P + V)
        E, Ev = C + 3 * P + 1, C + 3 * V
        g2 = g_out.reshape(Tq, -1)
        g_W_out = g2.t() @ X2.t()
        g_b_out = g2.sum(0)
        g_X = W_out.t() @ g2.t()  # (F_out, Tq)
        g_os = g_X[:HC].view(H, C, B, Nq)
        g_loc = torch.addcmul(g_X[HC:HC + 3 * HV].view(3, HV, Tq), loc,
                              (g_X[-HV:] / norm)[None])
        g_d = _rotate_rows(RTq, g_loc, g_loc.new_empty(3, HV, Tq))  # g_d[y] = sum_x R[y,x] g_loc[x]
        g_oT = g_out.new_empty(H, B, Ev, Nq)
        g_oT[:, :, :C].copy_(g_os.transpose(1, 2))
        g_oT[:, :, C:].view(H, B, 3, V, Nq).copy_(g_d.view(3, H, V, B, Nq).permute(1, 3, 0, 2, 4))
        g_oT = g_oT.view(H * B, Ev, Nq)
        g_VT = torch.bmm(g_oT, attn).view(H, B, Ev, N)  # (HB, Ev, N)
        VT = v_aug.view(Ev, H * B, N).permute(1, 0, 2)
        g_attn = torch.bmm(g_oT.transpose(1, 2), VT)  # (HB, Nq, N)
        g_logits = torch._softmax_backward_data(g_attn, attn, -1, attn.dtype)
        QT = q_aug.view(E, H * B, Nq).permute(1, 0, 2)  # (HB, E, Nq)
        KT = k_aug.view(E, H * B, N).permute(1, 0, 2)  # (HB, E, N)
        g_QT = torch.bmm(KT, g_logits.transpose(1, 2)).view(H, B, E, Nq)
        g_KT = torch.bmm(QT, g_logits).view(H, B, E, N)
        # c: q_aug = [a q, 2 c q̃, -c]
        q_w = world[:, :HP].view(3, H, P, B, N)[..., :Nq]
        g_qp = g_QT[:, :, C:C + 3 * P].view(H, B, 3, P, Nq)
        g_c = 2.0 * (g_qp * q_w.permute(1, 3, 0, 2, 4)).sum((1, 2, 3, 4)) \
            - g_QT[:, :, -1].sum((1, 2))
        g_projT = g_out.new_empty(3 * HC + 3 * M, T)
        g_q = g_projT[:HC].view(H, C, B, N)
        torch.mul(g_QT[:, :, :C].transpose(1, 2), a, out=g_q[..., :Nq])
        g_projT[HC:2 * HC].view(H, C, B, N).copy_(g_KT[:, :, :C].transpose(1, 2))
        g_projT[2 * HC:3 * HC].view(H, C, B, N).copy_(g_VT[:, :, :C].transpose(1, 2))
        g_world = g_out.new_empty(3, M, T)
        g_wq = g_world[:, :HP].view(3, H, P, B, N)
        torch.mul(g_qp.permute(2, 0, 3, 1, 4), 2.0 * c[None, :, None, None, None],
                  out=g_wq[..., :Nq])
        if Nq < N:
            g_q[..., Nq:].zero_()
            g_wq[..., Nq:].zero_()
        k_w = k_aug[C:C + 3 * P].view(3, P, H, B, N).transpose(1, 2)  # k̃ (3, H, P, B, N)
        torch.addcmul(g_KT[:, :, C:C + 3 * P].view(H, B, 3, P, N).permute(2, 0, 3, 1, 4),
                      k_w, g_KT[:, :, -1][None, :, None], value=2.0,
                      out=g_world[:, HP:2 * HP].view(3, H, P, B, N))
        g_world[:, 2 * HP:].view(3, H, V, B, N).copy_(
            g_VT[:, :, C:].view(H, B, 3, V, N).permute(2, 0, 3, 1, 4))
        _rotate_rows(RT, g_world, g_projT[3 * HC:].view(3, M, T), transpose=True)
        g_R = g_p = None
        if ctx.needs_input_grad[1]:
            gRT = torch.einsum("xmt,ymt->xyt", g_world, pts)  # world[x] = sum_y R[x,y] pts[y]
            gRTq = torch.einsum("ymt,xmt->yxt", d, g_loc)  # loc[x] = sum_y R[y,x] d[y]
            gRT.view(3, 3, B, N)[..., :Nq] += gRTq.view(3, 3, B, Nq)
            g_R = gRT.reshape(9, T).t().reshape(B, N, 3, 3)
        if ctx.needs_input_grad[2]:
            gpT = g_world.sum(1)  # (3, T)
            gpT.view(3, B, N)[..., :Nq] -= g_d.sum(1).view(3, B, Nq)
            g_p = gpT.t().reshape(B, N, 3)
        return g_projT, g_R, g_p, g_c, g_W_out, g_b_out, None, None, None, None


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
                    return _IPATrain.apply(*(t.float() for t in f32), mask, queries, dims, a)
            if grad:
                return _IPATrain.apply(projT, R, p, c, W_out, b_out, mask, queries, dims, a)
            RT, pT = _frames_first(R, p)
            return _ipa_features_first(projT.contiguous(), RT, pT, c, mask, B, N, queries,
                                       dims, a, W_out, b_out)
        if proj is None:
            proj = self.to_in(s)
        return self.to_out(_ipa_core(proj, R, p, c, mask, queries, dims, a))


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
