"""IPA: SE(3) invariance in float64, masking, shapes, gradients; MHA (noIPA) is not invariant."""

import pytest
import torch
from torch import nn

from kinbi.errors import ConfigError, InvalidTargetError
from kinbi.learn.lie_torch import matrix_to_quat, random_rotation, se3_compose
from kinbi.learn.nets import InvariantPointAttention, IPABlock, MHABlock

F64 = torch.float64
B, N, D = 3, 10, 32


def _inputs(seed: int = 0):
    """s (B, N, D), R (B, N, 3, 3), p (B, N, 3) in float64."""
    g = torch.Generator().manual_seed(seed)
    s = torch.randn(B, N, D, generator=g, dtype=F64)
    R = random_rotation((B, N), g, dtype=F64)
    p = torch.randn(B, N, 3, generator=g, dtype=F64)
    return s, R, p


def _global_transform(R, p, seed: int = 1, scale: float = 2.0):
    """Apply one random T_δ per batch element to every frame: T_i ↦ T_δ T_i."""
    g = torch.Generator().manual_seed(seed)
    Rd = random_rotation((B, 1), g, dtype=F64)
    pd = scale * torch.randn(B, 1, 3, generator=g, dtype=F64)
    return se3_compose(Rd, pd, R, p)


def _model(cls, seed: int = 0, **options):
    torch.manual_seed(seed)
    m = cls(**options).to(F64).eval()
    # non-trivial point weights per head (softplus(γ̂) ≠ 1)
    for mod in m.modules():
        if isinstance(mod, InvariantPointAttention):
            with torch.no_grad():
                mod.point_weight.copy_(torch.linspace(-1.0, 1.0, mod.heads, dtype=F64))
    return m


IPA_OPTIONS = {"d_emb": D, "heads": 4, "qk_points": 4, "v_points": 8}


@pytest.mark.parametrize("cls", [InvariantPointAttention, IPABlock])
def test_ipa_is_invariant_to_a_global_se3_transform(cls):
    m = _model(cls, **IPA_OPTIONS)
    s, R, p = _inputs()
    R2, p2 = _global_transform(R, p)
    with torch.no_grad():
        out, out2 = m(s, R, p), m(s, R2, p2)
    assert out.shape == (B, N, D)
    assert (out - out2).abs().max() <= 1e-9
    # but it does see the relative frames: moving one token changes the others' outputs
    p3 = p.clone()
    p3[:, 0] += 0.5
    with torch.no_grad():
        out3 = m(s, R, p3)
    assert (out3[:, 1:] - out[:, 1:]).abs().max() > 1e-3


def test_mha_block_with_pose_features_is_not_invariant():
    """noIPA: (p, wxyz quaternion) embedded upstream into the tokens, then plain MHA."""
    torch.manual_seed(0)
    embed = nn.Linear(7, D).to(F64)
    m = _model(MHABlock, d_emb=D, heads=4)
    s, R, p = _inputs()
    R2, p2 = _global_transform(R, p)

    def run(R, p):
        tokens = s + embed(torch.cat([p, matrix_to_quat(R)], dim=-1))
        return m(tokens, R, p)

    with torch.no_grad():
        out, out2 = run(R, p), run(R2, p2)
    assert out.shape == (B, N, D)
    assert (out - out2).abs().max() > 1e-3
    # and the block itself ignores the frames
    with torch.no_grad():
        assert torch.equal(m(s, R, p), m(s, R2, p2))


@pytest.mark.parametrize("cls,options", [(InvariantPointAttention, IPA_OPTIONS),
                                         (IPABlock, IPA_OPTIONS),
                                         (MHABlock, {"d_emb": D, "heads": 4})])
def test_masked_tokens_do_not_influence_the_others(cls, options):
    m = _model(cls, **options)
    s, R, p = _inputs()
    mask = torch.zeros(B, N, dtype=torch.bool)
    mask[:, -3:] = True  # last three tokens are padding
    mask[1, 2] = True  # and one in the middle of sequence 1
    g = torch.Generator().manual_seed(5)
    s2, R2, p2 = s.clone(), R.clone(), p.clone()
    s2[mask] = torch.randn(int(mask.sum()), D, generator=g, dtype=F64) * 10
    R2[mask] = random_rotation((int(mask.sum()),), g, dtype=F64)
    p2[mask] = torch.randn(int(mask.sum()), 3, generator=g, dtype=F64) * 10
    with torch.no_grad():
        out, out2 = m(s, R, p, mask), m(s2, R2, p2, mask)
        unmasked = m(s, R, p)
    valid = ~mask
    assert (out[valid] - out2[valid]).abs().max() <= 1e-12
    assert (out[valid] - unmasked[valid]).abs().max() > 1e-3  # the mask does something
    # same as running on the valid tokens alone (sequence 0: first N − 3)
    with torch.no_grad():
        short = m(s[:1, :-3], R[:1, :-3], p[:1, :-3])
    assert (short[0] - out[0, :-3]).abs().max() <= 1e-12
    assert torch.isfinite(out).all()


@pytest.mark.parametrize("cls,options", [(InvariantPointAttention, IPA_OPTIONS),
                                         (IPABlock, IPA_OPTIONS),
                                         (MHABlock, {"d_emb": D, "heads": 4})])
def test_gradients_flow_to_every_parameter_and_input(cls, options):
    m = _model(cls, **options).train()
    s, R, p = _inputs()
    s.requires_grad_(True)
    p.requires_grad_(True)
    m(s, R, p).square().sum().backward()
    for name, param in m.named_parameters():
        assert param.grad is not None and torch.isfinite(param.grad).all(), name
        assert param.grad.abs().max() > 0, name
    assert torch.isfinite(s.grad).all() and s.grad.abs().max() > 0
    if cls is not MHABlock:
        assert torch.isfinite(p.grad).all() and p.grad.abs().max() > 0


def test_float32_default_shapes_and_errors():
    m = InvariantPointAttention()  # d_emb=64, heads=4, qk_points=4, v_points=8
    s = torch.randn(2, 5, 64)
    R = random_rotation((2, 5))
    p = torch.randn(2, 5, 3)
    assert m(s, R, p).shape == (2, 5, 64) and m(s, R, p).dtype == torch.float32
    assert IPABlock()(s, R, p).shape == (2, 5, 64)
    assert MHABlock(64, 4)(s, R, p).shape == (2, 5, 64)
    with pytest.raises(ConfigError):
        InvariantPointAttention(d_emb=30, heads=4)
    with pytest.raises(ConfigError):
        MHABlock(30, 4)
    with pytest.raises(ConfigError):
        InvariantPointAttention(qk_points=0)
    with pytest.raises(InvalidTargetError):
        m(s, R[:, :4], p)
    with pytest.raises(InvalidTargetError):
        m(s, R, p, torch.ones(2, 5, dtype=torch.bool))  # every token padded
    with pytest.raises(InvalidTargetError):
        m(s, R, p, torch.zeros(2, 5))  # not bool
