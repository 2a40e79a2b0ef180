"""The point IPA in the feature-major layout, for many tokens and for training.

:func:`ipa_features_first` computes what :func:`~kinbi.learn.nets.ipa._ipa_core` and
``to_out`` compute, with the token as the last, contiguous dimension of every tensor;
:class:`IPATrain` is that forward with a hand-written backward (the point IPA's training
path). The equations and the augmented-vector layout are those of
:class:`~kinbi.learn.nets.ipa.InvariantPointAttention`.
"""

from __future__ import annotations

import torch
from torch import Tensor

NORM_EPS = 1e-8
"""Added under the square root of the output-point norms (finite gradient at 0)."""


def _rotate_rows(RT: Tensor, x: Tensor, out: Tensor, transpose: bool = False) -> Tensor:
    """Feature-major R x: out[i] = Σ_j R[i, j] x[j] (R[j, i] with ``transpose``) for
    rotations RT (3, 3, T) (entry (i, j) of every token's R) and points x, out (3, m, T)."""
    for i in range(3):
        r = [RT[j, i] if transpose else RT[i, j] for j in range(3)]
        torch.mul(x[0], r[0], out=out[i])
        out[i].addcmul_(x[1], r[1])
        out[i].addcmul_(x[2], r[2])
    return out


def ipa_features_first(projT: Tensor, RT: Tensor, pT: Tensor, c: Tensor, mask: Tensor | None,
                        B: int, N: int, Nq: int, dims: tuple[int, int, int, int], a: float,
                        W_out: Tensor, b_out: Tensor, keep: bool = False):
    """:func:`~kinbi.learn.nets.ipa._ipa_core` and ``to_out`` in the feature-major layout,
    for many tokens.

    projT (F, T = B N) is ``to_in`` of the tokens with the token as the last, contiguous
    dimension; RT (3, 3, T) and pT (3, T) the frames likewise. Every elementwise step then
    runs over runs of T (or N) contiguous values, instead of the few values per head and
    coordinate of the token-major layout, and the batched products read their operands in
    place: about 15 % less time than the token-major forward and backward at batch 128.
    Returns out (B, N_q, D) and, with ``keep``, what :class:`IPATrain` needs.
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
    norm.add_(NORM_EPS).sqrt_()
    X2 = X.view(-1, Tq)
    out = torch.addmm(b_out, X2.t(), W_out.t()).view(B, Nq, -1)
    if keep:
        return out, (world, pts, q_aug, k_aug, v_aug, attn, d, loc, norm, X2, RTq)
    return out


def frames_first(R: Tensor, p: Tensor) -> tuple[Tensor, Tensor]:
    """Frames R (B, N, 3, 3), p (B, N, 3) as RT (3, 3, B N), pT (3, B N)."""
    T = R.shape[0] * R.shape[1]
    return R.reshape(T, 9).t().contiguous().view(3, 3, T), p.reshape(T, 3).t().contiguous()


class IPATrain(torch.autograd.Function):
    """IPA after ``to_in`` (and with ``to_out``) in the feature-major layout, with a
    hand-written backward (the same gradients as autograd through the forward, tested
    against finite differences, without its zero-filled slice gradients and layout copies).

    ``apply(projT (F, B N), R, p, c (H,), W_out, b_out, mask, N_q, dims, a) -> (B, N_q, D)``.
    Under autocast (``--precision bf16``)
    :class:`~kinbi.learn.nets.ipa.InvariantPointAttention` runs it in float32 (inputs cast
    up, autocast off inside), on any device.
    """

    @staticmethod
    def forward(ctx, projT, R, p, c, W_out, b_out, mask, Nq, dims, a):
        B, N = R.shape[:2]
        RT, pT = frames_first(R, p)
        out, saved = ipa_features_first(projT.contiguous(), RT, pT, c, mask, B, N, Nq, dims,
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

