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


# ------------------------------------------------------------------ layout, backward
def _reference_ipa(state: dict, s, R, p, heads: int, qk_points: int, v_points: int,
                   mask=None):
    """IPA as first written (separate to_qkv / to_qk_points / to_v_points layers, the
    distance term in full, per-head einsums) on a state dict of that layout."""
    lin = torch.nn.functional.linear
    B, N, D = s.shape
    H, C, P, V = heads, D // heads, qk_points, v_points
    q, k, v = lin(s, state["to_qkv.weight"], state["to_qkv.bias"]).view(B, N, 3, H, C).unbind(2)
    qk = lin(s, state["to_qk_points.weight"], state["to_qk_points.bias"]).view(B, N, 2, H * P, 3)
    vp = lin(s, state["to_v_points.weight"], state["to_v_points.bias"]).view(B, N, H * V, 3)

    def world(x):
        return torch.einsum("bnxy,bnmy->bnmx", R, x) + p[:, :, None]

    qp, kp, vp = world(qk[:, :, 0]).view(B, N, H, P, 3), world(qk[:, :, 1]).view(B, N, H, P, 3), \
        world(vp).view(B, N, H, V, 3)
    dist2 = (qp[:, :, None] - kp[:, None]).square().sum((-1, -2))  # (B, N_i, N_j, H)
    gamma = torch.nn.functional.softplus(state["point_weight"])
    w_c = (2.0 / (9.0 * P)) ** 0.5
    logits = 0.5 ** 0.5 * (torch.einsum("bihc,bjhc->bijh", q, k) / C ** 0.5
                           - 0.5 * w_c * gamma * dist2)
    if mask is not None:
        logits = logits.masked_fill(mask[:, None, :, None], float("-inf"))
    a = logits.softmax(2)
    o_s = torch.einsum("bijh,bjhc->bihc", a, v).reshape(B, N, H * C)
    o_p = torch.einsum("bijh,bjhvx->bihvx", a, vp).reshape(B, N, H * V, 3)
    o_p = torch.einsum("bnyx,bnmy->bnmx", R, o_p - p[:, :, None])
    o_n = torch.sqrt(o_p.square().sum(-1) + 1e-8)
    out = torch.cat([o_s, o_p.reshape(B, N, -1), o_n], dim=-1)
    return lin(out, state["to_out.weight"], state["to_out.bias"])


def test_fused_layout_matches_the_separate_layer_ipa_and_loads_its_checkpoints():
    """The fused to_in / augmented-logit IPA computes the first formulation; a seed gives
    the same network; state dicts of the separate-layer layout load (converted)."""
    H, P, V = 4, 4, 8
    torch.manual_seed(3)  # the separate layers, drawn in the order the old module drew them
    layers = {"to_qkv": nn.Linear(D, 3 * D), "to_qk_points": nn.Linear(D, 2 * H * P * 3),
              "to_v_points": nn.Linear(D, H * V * 3)}
    to_out = nn.Linear(H * (D // H + 4 * V), D)
    old = {f"{n}.{w}": getattr(m, w).detach().to(F64) for n, m in layers.items()
           for w in ("weight", "bias")}
    old.update({"to_out.weight": to_out.weight.detach().to(F64),
                "to_out.bias": to_out.bias.detach().to(F64),
                "point_weight": torch.linspace(-1.0, 1.0, H, dtype=F64)})
    torch.manual_seed(3)
    seeded = InvariantPointAttention(D, H, P, V).to(F64)
    m = InvariantPointAttention(D, H, P, V).to(F64)
    m.load_state_dict(old)
    for name in ("to_in.weight", "to_in.bias", "to_out.weight", "to_out.bias"):
        assert torch.equal(seeded.state_dict()[name], m.state_dict()[name]), name
    s, R, p = _inputs()
    mask = torch.zeros(B, N, dtype=torch.bool)
    mask[0, -2:] = True
    with torch.no_grad():
        for mk in (None, mask):
            ref = _reference_ipa(old, s, R, p, H, P, V, mk)
            assert (m(s, R, p, mk) - ref).abs().max() <= 1e-12


def test_queries_give_the_first_tokens_outputs():
    s, R, p = _inputs()
    for cls, options in ((InvariantPointAttention, IPA_OPTIONS), (IPABlock, IPA_OPTIONS),
                         (MHABlock, {"d_emb": D, "heads": 4})):
        m = _model(cls, **options)
        with torch.no_grad():
            full, first = m(s, R, p), m(s, R, p, queries=4)
        assert first.shape == (B, 4, D)
        assert (first - full[:, :4]).abs().max() <= 1e-12, cls.__name__


def test_ipa_hand_written_backward_passes_gradcheck():
    """The training path (_IPATrain) against numerical gradients, float64: features, frames
    and every parameter, with queries and a key-padding mask."""
    torch.manual_seed(0)
    m = InvariantPointAttention(d_emb=8, heads=2, qk_points=2, v_points=3).to(F64)
    with torch.no_grad():
        m.point_weight.copy_(torch.tensor([-0.5, 0.7], dtype=F64))
    g = torch.Generator().manual_seed(1)
    s = torch.randn(2, 5, 8, generator=g, dtype=F64, requires_grad=True)
    R = random_rotation((2, 5), g, dtype=F64).requires_grad_(True)
    p = torch.randn(2, 5, 3, generator=g, dtype=F64, requires_grad=True)
    mask = torch.zeros(2, 5, dtype=torch.bool)
    mask[1, -2:] = True
    for queries, mk in ((None, None), (3, mask)):  # the parameters are m's own tensors
        assert torch.autograd.gradcheck(
            lambda s, R, p, *params, mk=mk, queries=queries: m(s, R, p, mk, queries),
            (s, R, p, *m.parameters()))


def test_feature_major_and_token_major_ipa_agree():
    """Many tokens run feature-major, few token-major: the same function (float64)."""
    from kinbi.learn.nets.ipa import _ipa_core

    m = _model(InvariantPointAttention, **IPA_OPTIONS)
    g = torch.Generator().manual_seed(4)
    s = torch.randn(40, 30, D, generator=g, dtype=F64)
    R = random_rotation((40, 30), g, dtype=F64)
    p = torch.randn(40, 30, 3, generator=g, dtype=F64)
    mask = torch.zeros(40, 30, dtype=torch.bool)
    mask[::3, -4:] = True
    c = 0.5 * m.w_logits * m.w_points * torch.nn.functional.softplus(m.point_weight)
    dims = (m.heads, m.head_dim, m.qk_points, m.v_points)
    with torch.no_grad():
        for queries, mk in ((None, None), (20, mask)):
            fast = m(s, R, p, mk, queries)
            ref = m.to_out(_ipa_core(m.to_in(s), R, p, c, mk, queries or 30, dims,
                                     m.w_logits / m.head_dim ** 0.5))
            assert (fast - ref).abs().max() <= 1e-12


def test_ipa_training_gradients_match_finite_differences_at_batch_size():
    """The hand-written backward at a training-like size, against a central difference
    along one random direction of the features and all parameters at once (float64)."""
    m = _model(InvariantPointAttention, **IPA_OPTIONS)
    g = torch.Generator().manual_seed(2)
    s = torch.randn(40, 30, D, generator=g, dtype=F64, requires_grad=True)
    R = random_rotation((40, 30), g, dtype=F64)
    p = torch.randn(40, 30, 3, generator=g, dtype=F64)
    params = list(m.parameters())
    grad_out = torch.randn(40, 20, D, generator=g, dtype=F64)
    grads = torch.autograd.grad((m(s, R, p, queries=20) * grad_out).sum(), [s, *params])
    directions = [torch.randn(t.shape, generator=g, dtype=F64) for t in [s, *params]]
    predicted = sum((gr * u).sum() for gr, u in zip(grads, directions, strict=True))

    def loss(eps: float) -> torch.Tensor:
        with torch.no_grad():
            for t, u in zip(params, directions[1:], strict=True):
                t.add_(eps * u)
            value = (m(s + eps * directions[0], R, p, queries=20) * grad_out).sum()
            for t, u in zip(params, directions[1:], strict=True):
                t.sub_(eps * u)
        return value

    eps = 1e-6
    numeric = (loss(eps) - loss(-eps)) / (2 * eps)
    assert abs(float(numeric - predicted)) <= 1e-6 * max(1.0, abs(float(predicted)))
