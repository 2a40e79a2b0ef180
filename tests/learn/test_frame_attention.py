"""The thesis's IPA (FrameAttention): its equations term by term, SE(3) invariance in float64,
plain MHA at identity frames, gradients, refused sizes."""

import math

import pytest
import torch
from torch import nn

from kinbi.errors import ConfigError, InvalidTargetError, UnknownNameError
from kinbi.learn.lie_torch import random_rotation, se3_compose
from kinbi.learn.nets import IPABlock
from kinbi.learn.nets.frame_attention import FrameAttention

F64 = torch.float64
B, N, D, H = 2, 7, 32, 2


def _inputs(seed: int = 0, scale: float = 3.0):
    g = torch.Generator().manual_seed(seed)
    s = torch.randn(B, N, D, generator=g, dtype=F64)
    R = random_rotation((B, N), g, dtype=F64)
    p = scale * torch.randn(B, N, 3, generator=g, dtype=F64)
    return s, R, p


def _model(seed: int = 0) -> FrameAttention:
    torch.manual_seed(seed)
    return FrameAttention(D, H).to(F64)


def _homogeneous(R, p):
    T = torch.zeros(*R.shape[:-2], 4, 4, dtype=R.dtype)
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, p, 1.0
    return T


def _by_the_equations(m: FrameAttention, s, R, p):
    """Section 8.4.4 written out with 4x4 matrices, token by token and chunk by chunk:
    logit_ij = Σ_c q_icᵀ T_i⁻¹ T_j k_jc / √C, s'_i = Σ_j a_ij T_j v_j, s_i = T_i⁻¹ s'_i."""
    C = D // H
    q, k, v = m.to_in(s).split(D, dim=-1)
    T = _homogeneous(R, p)
    Ti = torch.linalg.inv(T)
    out = torch.zeros(B, N, D, dtype=F64)
    for b in range(B):
        for h in range(H):
            heads = [x[b, :, h * C:(h + 1) * C].reshape(N, C // 4, 4) for x in (q, k, v)]
            qh, kh, vh = heads
            logits = torch.tensor([[sum(qh[i, c] @ Ti[b, i] @ T[b, j] @ kh[j, c]
                                        for c in range(C // 4)) / math.sqrt(C)
                                    for j in range(N)] for i in range(N)], dtype=F64)
            a = logits.softmax(-1)
            for i in range(N):
                mixed = sum(a[i, j] * (T[b, j] @ vh[j].T).T for j in range(N))  # (C/4, 4)
                out[b, i, h * C:(h + 1) * C] = (Ti[b, i] @ mixed.T).T.reshape(-1)
    return m.to_out(out)


def test_matches_the_thesis_equations():
    m = _model()
    s, R, p = _inputs()
    with torch.no_grad():
        assert (m(s, R, p) - _by_the_equations(m, s, R, p)).abs().max() <= 1e-12


@pytest.mark.parametrize("queries", [None, 3])
def test_invariant_to_a_global_se3_transform(queries):
    m = _model()
    s, R, p = _inputs()
    g = torch.Generator().manual_seed(1)
    R2, p2 = se3_compose(random_rotation((B, 1), g, dtype=F64),
                         2.0 * torch.randn(B, 1, 3, generator=g, dtype=F64), R, p)
    mask = torch.zeros(B, N, dtype=torch.bool)
    mask[:, -2:] = True
    with torch.no_grad():
        for kw in ({}, {"mask": mask}):
            out, out2 = m(s, R, p, queries=queries, **kw), m(s, R2, p2, queries=queries, **kw)
            assert out.shape == (B, queries or N, D)
            assert (out - out2).abs().max() <= 1e-9
        # it does see relative frames: moving one token changes the others' outputs
        p3 = p.clone()
        p3[:, 0] += 0.5
        assert (m(s, R, p3)[:, 1:] - m(s, R, p)[:, 1:]).abs().max() > 1e-3


def test_identity_frames_give_multi_head_attention():
    m = _model()
    s, _, _ = _inputs()
    mha = nn.MultiheadAttention(D, H, batch_first=True).to(F64)
    with torch.no_grad():
        mha.in_proj_weight.copy_(m.to_in.weight)
        mha.in_proj_bias.copy_(m.to_in.bias)
        mha.out_proj.weight.copy_(m.to_out.weight)
        mha.out_proj.bias.copy_(m.to_out.bias)
        eye = torch.eye(3, dtype=F64).expand(B, N, 3, 3)
        out = m(s, eye, torch.zeros(B, N, 3, dtype=F64))
        assert (out - mha(s, s, s, need_weights=False)[0]).abs().max() <= 1e-12


def test_gradients_and_the_given_projection():
    m = _model()
    s, R, p = _inputs(scale=0.5)
    s.requires_grad_(True)
    p.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda s, p: m(s, R, p, queries=4), (s, p))
    with torch.no_grad():
        assert (m(s, R, p, proj=m.to_in(s)) - m(s, R, p)).abs().max() <= 1e-12


def test_block_variants_and_refused_sizes():
    assert isinstance(IPABlock(D, H, ipa="thesis").attn, FrameAttention)
    with pytest.raises(ConfigError, match="multiple of 4"):
        FrameAttention(24, 4)  # head width 6
    with pytest.raises(UnknownNameError, match="IPA variant"):
        IPABlock(D, H, ipa="axial")
    m = _model()
    s, R, p = _inputs()
    with pytest.raises(InvalidTargetError, match="proj"):
        m(s, R, p, proj=torch.zeros(B, N, D, dtype=F64))
