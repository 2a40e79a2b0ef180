"""The C sampler's frame attention (attention mode FRAME: the thesis's IPA,
``PolicyConfig(kind="actionflow")``'s default ``ipa="thesis"``), at the real sizes and two
small ones: the chunks of the torch eager sampler to float32 rounding, bitwise batch
invariance, identical AVX2 / AVX-512 kernels and thread counts, make_sampler choosing it,
and the sizes it refuses."""

import shutil
import warnings

import pytest
import torch
from test_actionflow import (  # _one_thread: the autouse fixture, one torch thread per test
    _one_thread,  # noqa: F401
    _scene,
)
from test_native_batch import _first, _sampler_and_inputs, _scene_inputs
from test_native_sampler import _policy

from kinbi.errors import ConfigError
from kinbi.learn.inference import SamplerOptions, make_sampler, sampler_in_use
from kinbi.learn.native import build
from kinbi.learn.native.actionflow import _FRAME, NativeSampler
from kinbi.learn.nets.frame_attention import FrameAttention
from kinbi.learn.policies.actionflow import ARMS, LENGTH_SCALE

pytestmark = pytest.mark.skipif(not build.cpu_supported() or shutil.which("cc") is None,
                                reason="the C sampler needs x86-64 with AVX2/FMA and a cc")
F32 = torch.float32
REAL = dict(obs_horizon=4, pred_horizon=8, d_emb=64, heads=4, layers=4, inference_steps=25)
"""PolicyConfig's defaults (thesis appendix B)."""
SMALL = dict(obs_horizon=2, pred_horizon=3, d_emb=32, heads=2, layers=2, inference_steps=10)
"""Two heads of 16: the kernel's general (not unrolled) preparation."""
NARROW = dict(SMALL, d_emb=48, heads=4)
"""Four heads of 12: the values' panel of each head is padded (12 of 16 lanes)."""


def _obs(sizes: dict, B: int, seed: int = 0) -> dict[str, torch.Tensor]:
    scene = _scene(B, seed, dtype=F32, To=sizes["obs_horizon"], Tp=sizes["pred_horizon"])
    del scene["action_poses"]
    return scene


@pytest.fixture(scope="module", params=[REAL, SMALL, NARROW], ids=["real", "small", "narrow"])
def case(request):
    """A thesis-IPA ActionFlow of these sizes (float32, weights moved off their initial
    values), its C sampler and run_batch's inputs for 7 scenes."""
    policy = _policy(kind="actionflow", **request.param)
    assert isinstance(policy.encoder.blocks[0].attn, FrameAttention)
    obs = _obs(request.param, 7, seed=1)
    sampler, inputs = _sampler_and_inputs(policy, obs, seed=4)
    assert sampler.sizes["attention"] == _FRAME
    return request.param, policy, obs, sampler, inputs


def test_chunks_match_the_eager_sampler(case):
    sizes, policy, obs, sampler, inputs = case
    chunk = sampler.run_batch(**inputs)[2].view(7, sizes["pred_horizon"], ARMS, 8)
    with torch.no_grad():  # one generator for the batch, as for the inputs
        expected = policy.sample(obs, torch.Generator().manual_seed(4))["action_poses"]
    err = (chunk - expected).abs().max()
    assert err <= 2e-5, f"C vs eager sampler: {float(err):.2e}"
    # ... and the flow moved the poses well away from the noise (a non-trivial check)
    assert (chunk[..., :3] - inputs["p0"].view_as(chunk[..., :3])).abs().max() > 1e-2


def test_make_sampler_picks_the_c_sampler_without_a_warning(case):
    sizes, policy, obs, _, _ = case
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a NativeFallbackWarning would fail here
        sampler = make_sampler(policy, "cpu", SamplerOptions(native_threads=1))
    assert sampler.name == "native" and sampler_in_use(sampler) == "native"
    chunk = sampler.sample(obs, torch.Generator().manual_seed(4))["action_poses"]
    with torch.no_grad():
        expected = policy.sample(obs, torch.Generator().manual_seed(4))["action_poses"]
    err = (chunk - expected).abs().max()
    assert err <= 2e-5, f"native vs eager sampler: {float(err):.2e}"


@pytest.mark.parametrize("threads", [1, 2])
def test_batch_rows_are_bitwise_the_scenes_alone(case, threads):
    """Batch 1 (each scene alone, one thread) against batch 7, row by row, on 1 and 2
    threads."""
    _, _, _, sampler, inputs = case
    alone = [sampler.run(**_scene_inputs(inputs, b)) for b in range(7)]
    p, R, chunk = sampler.run_batch(**inputs, threads=threads)
    for b in range(7):
        assert torch.equal(chunk[b], alone[b][2]), f"threads {threads}, scene {b}"
        assert torch.equal(p[b], alone[b][0]) and torch.equal(R[b], alone[b][1])
    one = sampler.run_batch(**_first(inputs, 1), threads=threads)[2]
    assert torch.equal(one[0], alone[0][2])


def test_one_and_two_threads_give_identical_chunks(case):
    _, _, _, sampler, inputs = case
    one = sampler.run_batch(**inputs, threads=1)[2]
    assert torch.equal(sampler.run_batch(**inputs, threads=2)[2], one)


def test_group_size_changes_no_result(case):
    _, _, _, sampler, inputs = case
    whole = sampler.run_batch(**inputs)[2]
    sampler.group = 3  # groups of 3, 3 and 1
    try:
        assert torch.equal(sampler.run_batch(**inputs, threads=2)[2], whole)
    finally:
        sampler.group = None


def test_avx2_and_avx512_kernels_agree_bitwise(case):
    _, _, _, sampler, inputs = case
    if sampler.isa != "avx512":
        pytest.skip("this CPU has no AVX-512F")
    wide = sampler.run_batch(**inputs)[2]
    sampler.isa = "avx2"
    try:
        assert torch.equal(sampler.run_batch(**inputs)[2], wide)
    finally:
        sampler.isa = "avx512"


def test_head_width_must_be_whole_4_vectors():
    """The C code refuses D / H not a multiple of 4 ("does not support these sizes", so
    make_sampler falls back), even where FrameAttention's own check was bypassed."""
    policy = _policy(kind="actionflow", d_emb=48, heads=4)  # 4 heads of 12: supported
    n_action = ARMS * policy.config.pred_horizon
    n_tokens = n_action + policy.config.obs_horizon * policy.poses
    steps = policy.config.inference_steps
    NativeSampler(policy.encoder, n_action, n_tokens, steps, LENGTH_SCALE)
    for block in policy.encoder.blocks:
        block.attn.heads = 8  # 8 heads of 6
    with pytest.raises(ConfigError, match="does not support these sizes"):
        NativeSampler(policy.encoder, n_action, n_tokens, steps, LENGTH_SCALE)


def test_blocks_of_mixed_attentions_are_refused():
    policy = _policy(kind="actionflow")
    points = _policy(kind="actionflow", ipa="points")
    policy.encoder.blocks[1] = points.encoder.blocks[1]
    n_action = ARMS * policy.config.pred_horizon
    with pytest.raises(ConfigError, match="one attention for all blocks"):
        NativeSampler(policy.encoder, n_action, n_action + policy.config.obs_horizon
                      * policy.poses, policy.config.inference_steps, LENGTH_SCALE)
