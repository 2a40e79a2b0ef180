"""The C sampler of ActionFlow and noIPA (kinbi.learn.native, run through
kinbi.learn.inference): the same chunks as the torch sampler to float32 rounding, identical
on one or two threads, equivariant (ActionFlow), following new weights, falling back with a
warning, rejecting bad input, and faster than the torch step. ActionFlow runs in both its
attention variants where that is cheap: the thesis's frame attention (``PolicyConfig``'s
default ``ipa="thesis"``) and the point IPA (``ipa="points"``)."""

import shutil
import time

import pytest
import torch
from test_actionflow import (  # _one_thread: the autouse fixture, one torch thread per test
    T_O,
    T_P,
    N,
    _global_transform,
    _one_thread,  # noqa: F401
    _scene,
    _transform_poses,
    _transform_scene,
)

from kinbi.errors import ConfigError, InvalidTargetError
from kinbi.learn.inference import SamplerOptions, make_sampler, sampler_in_use
from kinbi.learn.inference import native as native_sampler
from kinbi.learn.inference.native import NativeFallbackWarning
from kinbi.learn.lie_torch import quat_to_matrix
from kinbi.learn.native import build
from kinbi.learn.native.actionflow import NativeSampler, pack_linear
from kinbi.learn.policies.actionflow import ActionFlowPolicy
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.policies.registry import build_policy

pytestmark = pytest.mark.skipif(not build.cpu_supported() or shutil.which("cc") is None,
                                reason="the C sampler needs x86-64 with AVX2/FMA and a cc")
F32 = torch.float32


def _policy(seed: int = 0, kind: str = "actionflow", **options) -> ActionFlowPolicy:
    """A float32 ActionFlow whose weights are moved away from their initial values (the
    zero-ish initial head would make every chunk nearly the noise)."""
    base = dict(kind=kind, obs_horizon=T_O, pred_horizon=T_P, d_emb=64, heads=4,
                layers=2, inference_steps=10)
    torch.manual_seed(seed)
    policy = build_policy(PolicyConfig(**{**base, **options}), {"poses": N, "features": 1})
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for t in policy.parameters():
            t.add_(0.05 * torch.randn(t.shape, generator=g))
    return policy.eval()


def _obs(B: int, seed: int = 0) -> dict[str, torch.Tensor]:
    scene = _scene(B, seed, dtype=F32)
    del scene["action_poses"]
    return scene


def _chunk(sampler, scene, seed: int = 4) -> torch.Tensor:
    return sampler.sample(scene, torch.Generator().manual_seed(seed))["action_poses"]


def _native(policy, threads: int = 1):
    sampler = make_sampler(policy, "cpu", SamplerOptions(native_threads=threads))
    assert sampler_in_use(sampler) == "native", "the C sampler was not chosen"
    return sampler


def _torch(policy):
    return make_sampler(policy, "cpu", SamplerOptions(native=False))


def test_pack_linear_layout():
    W = torch.arange(20 * 3, dtype=F32).view(20, 3)  # (N, K): 2 panels, the second padded
    packed = pack_linear(W)
    assert packed.shape == (2, 3, 16)
    assert torch.equal(packed[0], W[:16].t()) and torch.equal(packed[1, :, :4], W[16:].t())
    assert not packed[1, :, 4:].any()


# the pose kinds and ActionFlow's two attentions
VARIANTS = [{"kind": "actionflow"}, {"kind": "actionflow", "ipa": "points"}, {"kind": "noipa"}]
VARIANT_IDS = ["thesis", "points", "noipa"]


@pytest.mark.parametrize("options", [{}, {"ipa": "points"},
                                     {"d_emb": 32, "layers": 3, "inference_steps": 25},
                                     {"d_emb": 32, "layers": 3, "inference_steps": 25,
                                      "ipa": "points"},
                                     {"kind": "noipa"}],
                         ids=["thesis", "points", "thesis-small", "points-small", "noipa"])
def test_native_chunks_match_the_torch_sampler(options):
    policy, scene = _policy(**options), _obs(3)
    native = _chunk(_native(policy), scene)
    eager = _torch(policy)
    assert sampler_in_use(eager) == "eager"
    torch_chunk = _chunk(eager, scene)
    err = (native - torch_chunk).abs().max()
    assert err <= 2e-5, f"C vs torch sampler: {float(err):.2e}"
    # ... and the flow moved the poses well away from the noise (a non-trivial check)
    noise_p, _ = policy.initial_poses(
        policy.encode_observations(scene["obs_poses"], scene["obs_features"]),
        torch.Generator().manual_seed(4))
    assert (native[..., :3] - noise_p).abs().max() > 1e-2


@pytest.mark.parametrize("options", VARIANTS, ids=VARIANT_IDS)
def test_one_and_two_threads_give_identical_chunks(options):
    policy, scene = _policy(**options), _obs(2)
    one = _chunk(_native(policy, 1), scene)
    assert torch.equal(_chunk(_native(policy, 2), scene), one)
    assert torch.get_num_threads() == 1  # torch's thread count is restored


@pytest.mark.parametrize("ipa", ["thesis", "points"])
def test_native_sampler_is_equivariant(ipa):
    """With the TCP-attached prior (``noise="tcp"``, the default; the thesis's prior,
    which stays in the world frame, is not equivariant: test_actionflow.py)."""
    B = 2
    policy, scene = _policy(ipa=ipa, noise="tcp"), _obs(B)
    sampler = _native(policy)
    Rd, pd = _global_transform(B, dtype=F32)
    chunk = _chunk(sampler, scene, 5)
    moved = _chunk(sampler, _transform_scene(scene, Rd, pd), 5)
    expected = _transform_poses(chunk, Rd, pd)
    p_err = (moved[..., :3] - expected[..., :3]).abs().max()
    R_err = (quat_to_matrix(moved[..., 3:7]) - quat_to_matrix(expected[..., 3:7])).abs().max()
    g_err = (moved[..., 7] - chunk[..., 7]).abs().max()
    # float32 with ~1 m translations: the torch sampler itself is equivariant to ~1e-5 here
    assert p_err <= 5e-5 and R_err <= 5e-5 and g_err <= 5e-5, (p_err, R_err, g_err)


@pytest.mark.parametrize("options", VARIANTS, ids=VARIANT_IDS)
def test_native_sampler_follows_new_weights(options):
    policy, other, scene = _policy(0, **options), _policy(1, **options), _obs(2)
    sampler = _native(policy)
    before = _chunk(sampler, scene)
    policy.load_state_dict(other.state_dict())  # in place: the packed copy is stale
    after = _chunk(sampler, scene)
    assert torch.equal(after, _chunk(_native(other), scene))
    assert (after - before).abs().max() > 1e-3
    policy.double()  # replaced tensors of another dtype: refused, not silently wrong
    with pytest.raises(ConfigError, match="float32 policy on the CPU"):
        _chunk(sampler, scene)


def test_falls_back_with_a_warning_when_unavailable(monkeypatch):
    def unavailable(*args, **kwargs):
        raise build.NativeUnavailableError("actionflow_sampler: no C compiler")

    monkeypatch.setattr(native_sampler, "NativeSampler", unavailable)
    policy, scene = _policy(), _obs(2)
    with pytest.warns(NativeFallbackWarning, match="no C compiler"):
        sampler = make_sampler(policy)
    assert sampler_in_use(sampler) == "eager"
    assert torch.equal(_chunk(sampler, scene), _chunk(_torch(policy), scene))


@pytest.mark.parametrize("options", [{"ipa": "points"}, {"heads": 2}],
                         ids=["points", "thesis"])  # (the thesis's needs 4 | D / H)
def test_unsupported_sizes_fall_back(options):
    policy, scene = _policy(d_emb=24, **options), _obs(1)  # d_emb not a multiple of 16
    with pytest.warns(NativeFallbackWarning, match="not used for this model"):
        sampler = make_sampler(policy)
    chunk = _chunk(sampler, scene)
    assert chunk.shape == (1, T_P, 2, 8) and sampler_in_use(sampler) == "eager"


def test_run_rejects_wrong_shapes():
    policy = _policy(ipa="points")  # F = 384: the point IPA's projection
    sampler = NativeSampler(policy.encoder, 2 * T_P, 2 * T_P + T_O * N, 10, 10.0)
    z = sampler.sizes
    with pytest.raises(InvalidTargetError, match=r"s_fixed must be \(14, 64\)"):
        sampler.run(torch.zeros(13, 64), torch.zeros(8, 3, 3), torch.zeros(8, 3),
                    torch.zeros(14, 384), torch.zeros(10, 384), torch.zeros(10, 64),
                    torch.zeros(10), torch.zeros(z["n_action"], 3),
                    torch.zeros(z["n_action"], 3, 3))


def test_encoder_and_pose_embedding_must_agree():
    af, noipa = _policy(), _policy(kind="noipa")
    with pytest.raises(ConfigError, match="IPA blocks without a pose embedding"):
        NativeSampler(af.encoder, 2 * T_P, 2 * T_P + T_O * N, 10, 10.0, noipa.pose_in)
    with pytest.raises(ConfigError, match="attention blocks with one"):
        NativeSampler(noipa.encoder, 2 * T_P, 2 * T_P + T_O * N, 10, 10.0)


def test_a_failed_build_is_a_typed_error(monkeypatch, tmp_path):
    monkeypatch.setenv("KINBI_NATIVE_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")  # a "compiler" that always fails
    # (each compiler and cache directory is a new attempt; the real build stays cached)
    with pytest.raises(build.NativeUnavailableError, match="false failed") as first:
        build.load("actionflow_sampler")
    with pytest.raises(build.NativeUnavailableError) as again:  # remembered, not rebuilt
        build.load("actionflow_sampler")
    assert again.value is first.value
    monkeypatch.setenv("CC", "no-such-compiler")
    with pytest.raises(build.NativeUnavailableError, match="no C compiler"):
        build.load("actionflow_sampler")
    assert not list(tmp_path.iterdir())  # no partial library left behind


@pytest.mark.parametrize("options", VARIANTS, ids=VARIANT_IDS)
def test_native_is_much_faster_than_the_torch_step(options):
    policy = _policy(**options, layers=4, inference_steps=25)
    scene = _obs(1)

    def median_ms(sampler) -> float:
        _chunk(sampler, scene)  # packs
        times = []
        for _ in range(5):
            start = time.perf_counter()
            _chunk(sampler, scene)
            times.append(time.perf_counter() - start)
        return 1e3 * sorted(times)[2]

    native = median_ms(_native(policy))
    eager = median_ms(_torch(policy))
    assert native < 0.5 * eager, f"C sampler {native:.1f} ms vs torch {eager:.1f} ms"


def test_eval_runs_the_c_sampler_unless_told_not_to(tmp_path):
    """`kinbi eval` of an ActionFlow checkpoint: the C sampler by default, the torch sampler
    with --no-native; the JSON says which ran."""
    import json

    from kinbi.cli import main
    from kinbi.data.collect import CollectConfig, collect
    from kinbi.learn.train import TrainConfig, train

    collect(CollectConfig("lift", 2, tmp_path / "lift.hdf5"), progress=False)
    config = PolicyConfig(kind="actionflow", d_emb=16, heads=2, layers=1, inference_steps=2)
    train(TrainConfig(tmp_path / "lift.hdf5", tmp_path / "af", config, epochs=1,
                      batch_size=32, ema_decay=0.0), progress=False)
    for flag, sampler in (([], "native"), (["--no-native"], "eager")):
        out = tmp_path / f"{sampler}.json"
        assert main(["eval", "--checkpoint", str(tmp_path / "af"), "--episodes", "1",
                     "--json", str(out), *flag]) == 0
        assert json.loads(out.read_text())["sampler"] == sampler
