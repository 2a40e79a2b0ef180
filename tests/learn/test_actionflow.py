"""ActionFlow / noIPA: shapes, gradients, SE(3) invariance of the velocity model and
equivariance of the whole sampler (float64), overfitting a tiny batch, input checks."""

import math
import os
import warnings

import pytest
import torch

from kinbi.errors import ConfigError, InvalidTargetError
from kinbi.learn.inference import SamplerOptions, make_sampler, sampler_in_use
from kinbi.learn.lie_torch import matrix_to_quat, quat_to_matrix, random_rotation, so3_exp
from kinbi.learn.nets import IPABlock, MHABlock
from kinbi.learn.policies.actionflow import ActionFlowPolicy, ipa_block, tcp_index_from_names
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.policies.registry import build_policy

F64 = torch.float64
T_O, T_P, N, F = 2, 3, 4, 1
DOWN = (math.pi, 0.0, 0.0)  # kinbi's TCPs point down: wxyz ≈ (0, 1, 0, 0)


@pytest.fixture(autouse=True)
def _one_thread():
    """Tiny tensors: one thread avoids spin-waiting on a shared machine (restored after)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _config(kind: str, **options) -> PolicyConfig:
    base = dict(kind=kind, obs_horizon=T_O, pred_horizon=T_P, d_emb=32, heads=4, layers=2,
                inference_steps=10)
    return PolicyConfig(**{**base, **options})


def _policy(kind: str, seed: int = 0, dtype=F64, features: int = F, **options
            ) -> ActionFlowPolicy:
    torch.manual_seed(seed)
    return build_policy(_config(kind, **options), {"poses": N, "features": features}).to(dtype)


def _actionflow(poses: int = N, features: int = F, **kwargs) -> ActionFlowPolicy:
    return ActionFlowPolicy(_config("actionflow"), poses, features, block=ipa_block,
                            pose_embedding=False, **kwargs)


def _poses(R: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    return torch.cat([p, matrix_to_quat(R)], dim=-1)


def _scene(B: int, seed: int = 0, dtype=F64, To: int = T_O, Tp: int = T_P,
           spread: float = 0.3) -> dict[str, torch.Tensor]:
    """A synthetic scene: N poses (the last two are the TCPs, pointing down) that stay put
    but drift 1 cm per step; each arm moves halfway to pose 0 while turning 0.5 rad about
    its z axis; the gripper command is ±1, the TCP features repeat it."""
    g = torch.Generator().manual_seed(seed)
    down = so3_exp(torch.tensor(DOWN, dtype=dtype))
    R = down @ so3_exp(spread * torch.randn(B, 1, N, 3, generator=g, dtype=dtype))
    R = R.expand(B, To, N, 3, 3)
    p = 0.6 * torch.rand(B, 1, N, 3, generator=g, dtype=dtype) - 0.3
    p = p + 0.01 * torch.arange(To, dtype=dtype)[None, :, None, None]
    s = (torch.arange(1, Tp + 1, dtype=dtype) / Tp)[None, :, None, None]
    tcp_p, tcp_R = p[:, -1, -2:], R[:, -1, -2:]
    pa = tcp_p[:, None] + 0.5 * s * (p[:, -1, None, :1] - tcp_p[:, None])
    Ra = tcp_R[:, None] @ so3_exp(s * torch.tensor([0.0, 0.0, 0.5], dtype=dtype))
    grip = torch.where(torch.rand(B, 1, 2, 1, generator=g) < 0.5, -1.0, 1.0).to(dtype)
    feats = torch.zeros(B, To, N, F, dtype=dtype)
    feats[:, :, -2:, 0] = grip[:, :, :, 0]
    return {"obs_poses": _poses(R, p), "obs_features": feats,
            "action_poses": torch.cat([_poses(Ra, pa), grip.expand(B, Tp, 2, 1)], dim=-1)}


def _global_transform(B: int, seed: int = 7, dtype=F64):
    """One random T_δ = (R_δ (B, 3, 3), p_δ (B, 3)) per scene, translations ~1 m."""
    g = torch.Generator().manual_seed(seed)
    return random_rotation((B,), g, dtype=dtype), torch.randn(B, 3, generator=g, dtype=dtype)


def _transform_poses(x: torch.Tensor, Rd: torch.Tensor, pd: torch.Tensor) -> torch.Tensor:
    """T_δ applied to (B, ..., 7+) pose rows (position, wxyz, extra columns untouched)."""
    shape = (x.shape[0],) + (1,) * (x.ndim - 2)
    Rd_b, pd_b = Rd.view(*shape, 3, 3), pd.view(*shape, 3)
    p = (Rd_b @ x[..., :3, None]).squeeze(-1) + pd_b
    R = Rd_b @ quat_to_matrix(x[..., 3:7])
    return torch.cat([p, matrix_to_quat(R), x[..., 7:]], dim=-1)


def _transform_scene(scene, Rd, pd):
    """T_δ · scene: every observed pose and (if present) action pose; features unchanged."""
    return {k: v if k == "obs_features" else _transform_poses(v, Rd, pd)
            for k, v in scene.items()}


def _velocity(policy, scene, t):
    """The velocity model at the (noisy) action poses of ``scene`` (B, T_p, 2, 7)."""
    a = scene["action_poses"]
    obs = policy.encode_observations(scene["obs_poses"], scene["obs_features"])
    v = policy.velocity(a[..., :3], quat_to_matrix(a[..., 3:7]), obs, t)
    return torch.cat([v.u_p, v.u_r, v.grip[..., None]], dim=-1)


def _noisy_scene(B: int, seed: int = 0):
    """A scene whose action poses are far from the targets (a mid-flow state)."""
    scene = _scene(B, seed)
    g = torch.Generator().manual_seed(seed + 100)
    a = scene["action_poses"]
    R = random_rotation(a.shape[:3], g, dtype=F64)
    p = a[..., :3] + 0.2 * torch.randn(*a.shape[:3], 3, generator=g, dtype=F64)
    scene["action_poses"] = torch.cat([_poses(R, p), a[..., 7:]], dim=-1)
    return scene


# ------------------------------------------------------------------ shapes, gradients
@pytest.mark.parametrize("kind", ["actionflow", "noipa"])
def test_loss_and_sample_shapes_and_gradients(kind):
    policy = _policy(kind, dtype=torch.float32)
    assert policy.form == "pose"
    scene = _scene(5, dtype=torch.float32)
    loss = policy(scene, torch.Generator().manual_seed(0))
    assert loss.shape == () and torch.isfinite(loss)
    loss.backward()
    for name, param in policy.named_parameters():
        assert param.grad is not None, name
        assert torch.isfinite(param.grad).all(), name
        assert param.grad.abs().sum() > 0, name
    policy.eval()
    chunk = policy.sample({k: v for k, v in scene.items() if k != "action_poses"},
                          torch.Generator().manual_seed(1))["action_poses"]
    assert chunk.shape == (5, T_P, 2, 8) and chunk.dtype == torch.float32
    q = chunk[..., 3:7]
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(5, T_P, 2))
    assert (q[..., 0] >= 0).all()
    assert (chunk[..., 7].abs() <= 1).all()


def test_no_features_and_seeded_training_loss():
    policy = _policy("actionflow", features=0)
    assert policy.obs_in is None
    scene = _scene(2)
    scene["obs_features"] = scene["obs_features"][..., :0]
    a = policy(scene, torch.Generator().manual_seed(3))
    b = policy(scene, torch.Generator().manual_seed(3))
    assert torch.isfinite(a) and a == b


# ------------------------------------------------------------------ tcp index
def test_tcp_index_rule_and_checkpoint_round_trip():
    lift = ["cup", "handle_left", "handle_right", "left_tcp", "right_tcp"]
    transport = ["cube", "front_box", "hammer", "left_tcp", "lid_handle", "rear_box",
                 "right_tcp"]
    assert tcp_index_from_names(lift) == (3, 4)
    assert tcp_index_from_names(transport) == (3, 6)
    with pytest.raises(ConfigError, match="right_tcp"):
        tcp_index_from_names(["cup", "left_tcp"])
    default = _actionflow()
    assert default.tcp_index.tolist() == [N - 2, N - 1]
    custom = _actionflow(tcp_index=(0, 2))
    assert "tcp_index" in custom.state_dict()
    default.load_state_dict(custom.state_dict())
    assert default.tcp_index.tolist() == [0, 2]


def test_noise_is_drawn_around_the_tcps():
    policy = _policy("actionflow")
    scene = _scene(1)
    obs = policy.encode_observations(scene["obs_poses"], scene["obs_features"])
    big = obs._replace(tcp_p=obs.tcp_p.expand(4000, 2, 3), tcp_R=obs.tcp_R.expand(4000, 2, 3, 3))
    p0, R0 = policy.initial_poses(big, torch.Generator().manual_seed(0))
    tcp_p, tcp_R = scene["obs_poses"][0, -1, -2:, :3], quat_to_matrix(
        scene["obs_poses"][0, -1, -2:, 3:])
    offset = p0 - tcp_p  # (4000, T_p, 2, 3)
    assert offset.mean((0, 1)).abs().max() < 0.01
    assert abs(float(offset.std()) - 0.1) < 0.005
    angle = torch.linalg.matrix_norm(tcp_R.transpose(-1, -2) @ R0 - torch.eye(3, dtype=F64))
    assert float(angle.mean()) < 1.5  # concentrated near R_tcp (uniform: ≈ 2.3)


# ------------------------------------------------------------------ invariance
@pytest.mark.parametrize("ipa", ["thesis", "points"])
def test_actionflow_velocity_is_invariant_and_noipa_is_not(ipa):
    B = 3
    scene = _noisy_scene(B)
    Rd, pd = _global_transform(B)
    moved = _transform_scene(scene, Rd, pd)
    t = torch.tensor([0.0, 0.37, 0.9], dtype=F64)
    af = _policy("actionflow", ipa=ipa).eval()
    ref = _velocity(af, scene, t)
    err = (_velocity(af, moved, t) - ref).abs().max()
    assert ref.abs().max() > 1e-2  # not a trivially constant output
    assert err <= 1e-9, f"ActionFlow not invariant: {float(err):.2e}"
    noipa = _policy("noipa").eval()
    change = (_velocity(noipa, moved, t) - _velocity(noipa, scene, t)).abs().max()
    assert change > 1e-3, f"noIPA unexpectedly invariant: {float(change):.2e}"


@pytest.mark.parametrize("ipa", ["thesis", "points"])
def test_actionflow_sampler_is_equivariant(ipa):
    """With the prior attached to the TCPs (noise="tcp", the default) the whole sampler
    commutes with a global transform, for either attention."""
    B = 2
    scene = _scene(B)
    del scene["action_poses"]
    Rd, pd = _global_transform(B)
    moved = _transform_scene(scene, Rd, pd)
    policy = _policy("actionflow", ipa=ipa, noise="tcp").eval()
    chunk = policy.sample(scene, torch.Generator().manual_seed(5))["action_poses"]
    chunk_moved = policy.sample(moved, torch.Generator().manual_seed(5))["action_poses"]
    expected = _transform_poses(chunk, Rd, pd)
    p_err = (chunk_moved[..., :3] - expected[..., :3]).abs().max()
    R_err = (quat_to_matrix(chunk_moved[..., 3:7]) - quat_to_matrix(expected[..., 3:7])).abs().max()
    g_err = (chunk_moved[..., 7] - chunk[..., 7]).abs().max()
    assert p_err <= 1e-9 and R_err <= 1e-9 and g_err <= 1e-9, (p_err, R_err, g_err)


def test_thesis_noise_is_randn_in_the_world_and_breaks_equivariance():
    policy = _policy("actionflow", noise="thesis")
    scene = _scene(1)
    obs = policy.encode_observations(scene["obs_poses"], scene["obs_features"])
    big = obs._replace(tcp_p=obs.tcp_p.expand(4000, 2, 3), tcp_R=obs.tcp_R.expand(4000, 2, 3, 3))
    p0, R0 = policy.initial_poses(big, torch.Generator().manual_seed(0))
    assert p0.mean((0, 1)).abs().max() < 0.05  # N(0, I) in metres about the world origin
    assert abs(float(p0.std()) - 1.0) < 0.02
    assert R0.mean(0).abs().max() < 0.05  # uniform on SO(3): E[R] = 0
    scene = _scene(2)
    del scene["action_poses"]
    Rd, pd = _global_transform(2)
    policy.eval()
    chunk = policy.sample(scene, torch.Generator().manual_seed(5))["action_poses"]
    moved = policy.sample(_transform_scene(scene, Rd, pd),
                          torch.Generator().manual_seed(5))["action_poses"]
    assert (moved[..., :3] - _transform_poses(chunk, Rd, pd)[..., :3]).abs().max() > 1e-3


def test_noipa_sampler_is_not_equivariant():
    B = 2
    scene = _scene(B)
    del scene["action_poses"]
    Rd, pd = _global_transform(B)
    moved = _transform_scene(scene, Rd, pd)
    policy = _policy("noipa").eval()
    chunk = policy.sample(scene, torch.Generator().manual_seed(5))["action_poses"]
    chunk_moved = policy.sample(moved, torch.Generator().manual_seed(5))["action_poses"]
    expected = _transform_poses(chunk, Rd, pd)
    assert (chunk_moved[..., :3] - expected[..., :3]).abs().max() > 1e-3


@pytest.mark.parametrize("kind", ["actionflow", "noipa"])
def test_graph_samplers_cache_per_shape_and_follow_new_weights(kind, monkeypatch):
    """The compiled sampler's cache of one graph per input shape, with an identity
    "compiler" (a real compile takes a minute: the test below): one graph per shape,
    in-place weight updates reach the cached graph, replaced tensors drop it."""
    import kinbi.learn.inference.compiled as compiled

    monkeypatch.setattr(compiled, "compile_for_inference", lambda module, args: module)
    scene = _scene(2)
    del scene["action_poses"]
    policy = _policy(kind)

    def chunk(sampler, scene=scene):
        return sampler.sample(scene, torch.Generator().manual_seed(4))["action_poses"]

    eager = policy.eval().sample(scene, torch.Generator().manual_seed(4))["action_poses"]
    default = make_sampler(policy, "cpu")  # float64: the C sampler does not apply
    assert sampler_in_use(default) == "eager" and (chunk(default) - eager).abs().max() == 0
    sampler = make_sampler(policy, "cpu", SamplerOptions(compile=True))
    assert sampler_in_use(sampler) == "compiled"
    assert (chunk(sampler) - eager).abs().max() <= 1e-12 and sampler.graphs == 1
    chunk(sampler, {k: v[:1] for k, v in scene.items()})  # another batch: another graph
    assert sampler.graphs == 2
    other = _policy(kind, seed=1).eval()
    policy.load_state_dict(other.state_dict())  # in place: the cached graphs see it
    assert (chunk(sampler) - other.sample(scene, torch.Generator().manual_seed(4))[
        "action_poses"]).abs().max() <= 1e-12
    assert sampler.graphs == 2
    policy.float()  # new tensors: the cache is dropped and rebuilt
    scene = {k: v.float() for k, v in scene.items()}
    assert chunk(sampler, scene).dtype == torch.float32 and sampler.graphs == 1


# ------------------------------------------------------------------ learning
@pytest.mark.parametrize("kind", ["actionflow", "noipa"])
def test_overfits_a_tiny_batch(kind):
    scene = _scene(8, dtype=torch.float32)
    policy = _policy(kind, dtype=torch.float32)
    optimiser = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    eval_batch = {k: v.repeat(16, 1, 1, 1) for k, v in scene.items()}

    def eval_loss() -> float:
        with torch.no_grad():
            return float(policy(eval_batch, torch.Generator().manual_seed(2)))

    before = eval_loss()
    g = torch.Generator().manual_seed(1)
    for _ in range(300):
        optimiser.zero_grad()
        policy(scene, g).backward()
        optimiser.step()
    after = eval_loss()
    assert after < before / 10, f"{kind}: loss {before:.3f} -> {after:.3f}"


# ------------------------------------------------------------------ invalid inputs
def test_invalid_inputs_raise():
    policy = _policy("actionflow")
    scene = _scene(2)
    bad = {**scene, "obs_poses": scene["obs_poses"][:, :1]}
    with pytest.raises(InvalidTargetError, match=r"obs_poses must be \(B, T_o, N, 7\)"):
        policy(bad)
    bad = {**scene, "obs_poses": scene["obs_poses"][..., :6]}
    with pytest.raises(InvalidTargetError, match="obs_poses"):
        policy.sample(bad)
    bad = {**scene, "obs_features": scene["obs_features"][:, :, :2]}
    with pytest.raises(InvalidTargetError, match="obs_features must be"):
        policy(bad)
    bad = {**scene, "action_poses": scene["action_poses"][..., :7]}
    with pytest.raises(InvalidTargetError, match=r"action_poses must be \(B, T_p, 2, 8\)"):
        policy(bad)
    with pytest.raises(InvalidTargetError, match="lacks 'action_poses'"):
        policy({k: v for k, v in scene.items() if k != "action_poses"})
    with pytest.raises(InvalidTargetError, match="lacks 'obs_features'"):
        policy.sample({"obs_poses": scene["obs_poses"]})
    nan = scene["obs_poses"].clone()
    nan[0, 0, 0, 0] = float("nan")
    with pytest.raises(InvalidTargetError, match="finite"):
        policy.sample({**scene, "obs_poses": nan})


def test_invalid_construction_raises():
    with pytest.raises(ConfigError, match="two TCP poses"):
        _actionflow(poses=1)
    with pytest.raises(ConfigError, match="features"):
        _actionflow(features=-1)
    for bad in [(1, 1), (0, N), (0,)]:
        with pytest.raises(ConfigError, match="tcp_index"):
            _actionflow(tcp_index=bad)


def test_the_builders_choose_the_blocks_and_the_pose_embedding():
    """ActionFlow: IPA blocks of its ``ipa``, no pose embedding; noIPA: plain attention
    blocks and the pose embedding; the same class and the same parameter names otherwise."""
    for ipa in ("thesis", "points"):
        af = _policy("actionflow", ipa=ipa)
        assert all(type(b) is IPABlock for b in af.encoder.blocks) and af.pose_in is None
        assert len(af.encoder.blocks) == 2
    noipa = _policy("noipa")
    assert all(type(b) is MHABlock for b in noipa.encoder.blocks)
    assert noipa.pose_in is not None and type(noipa) is ActionFlowPolicy
    shared = {k.split(".")[0] for k in noipa.state_dict()} - {"pose_in"}
    assert shared == {k.split(".")[0] for k in af.state_dict()}


# ------------------------------------------------------------------ compiled sampler
def test_compile_sampler_falls_back_to_the_eager_step(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("no compiler here")

    monkeypatch.setattr(torch, "compile", broken)
    scene = _scene(2)
    del scene["action_poses"]
    policy = _policy("actionflow").eval()
    expected = policy.sample(scene, torch.Generator().manual_seed(4))["action_poses"]
    sampler = make_sampler(policy, "cpu", SamplerOptions(compile=True))
    assert sampler_in_use(sampler) == "compiled"
    with pytest.warns(RuntimeWarning, match="running the eager step instead"):
        chunk = sampler.sample(scene, torch.Generator().manual_seed(4))["action_poses"]
    assert (chunk - expected).abs().max() <= 1e-12
    assert sampler_in_use(sampler) == "eager"  # says what runs now
    chunk = sampler.sample(scene, torch.Generator().manual_seed(4))["action_poses"]
    assert (chunk - expected).abs().max() <= 1e-12  # and keeps running it


@pytest.mark.skipif(os.environ.get("KINBI_TEST_COMPILE") != "1",
                    reason="compiles for about a minute; set KINBI_TEST_COMPILE=1")
@pytest.mark.parametrize("kind", ["actionflow", "noipa"])
def test_compiled_sampler_matches_the_eager_step(kind):
    scene = _scene(2)
    del scene["action_poses"]
    policy = _policy(kind).eval()
    eager = make_sampler(policy).sample(scene, torch.Generator().manual_seed(4))[
        "action_poses"]
    sampler = make_sampler(policy, "cpu", SamplerOptions(compile=True))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no fallback
        compiled = sampler.sample(scene, torch.Generator().manual_seed(4))["action_poses"]
    assert (compiled - eager).abs().max() <= 1e-9
