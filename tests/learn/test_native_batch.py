"""Batched C sampling (NativeSampler.run_batch): scene b of a batch gets bitwise the chunk it
gets alone, for any batch size, group size, thread count and instruction set, for ActionFlow
(the thesis's frame attention and the point IPA) and noIPA; the chunks agree with the torch
sampler; wrong shapes are rejected."""

import shutil

import pytest
import torch
from test_actionflow import (  # _one_thread: the autouse fixture, one torch thread per test
    T_O,
    T_P,
    N,
    _one_thread,  # noqa: F401
    )
from test_native_sampler import _obs, _policy

from kinbi.errors import ConfigError, InvalidTargetError
from kinbi.learn.inference import SamplerOptions, make_sampler
from kinbi.learn.native import build
from kinbi.learn.native.actionflow import NativeSampler
from kinbi.learn.policies.actionflow import ARMS, LENGTH_SCALE, ActionFlowPolicy

pytestmark = pytest.mark.skipif(not build.cpu_supported() or shutil.which("cc") is None,
                                reason="the C sampler needs x86-64 with AVX2/FMA and a cc")
F32 = torch.float32
SIZES = (1, 2, 3, 7, 32)


@torch.no_grad()
def _sampler_and_inputs(policy: ActionFlowPolicy, obs: dict, seed: int = 4
                        ) -> tuple[NativeSampler, dict[str, torch.Tensor | None]]:
    """The C sampler of `policy` and run_batch's inputs for the scenes of `obs`, prepared as
    the policy's samplers prepare them (the initial poses drawn from `seed`)."""
    config = policy.config
    n_action = ARMS * config.pred_horizon
    sampler = NativeSampler(policy.encoder, n_action, n_action + config.obs_horizon * N,
                            config.inference_steps, LENGTH_SCALE, policy.pose_in)
    tokens, p, R = policy.prepare_flow(obs, torch.Generator().manual_seed(seed))
    B = p.shape[0]
    s_fixed = torch.cat([policy.action_pos.expand(B, -1, -1), tokens.s], dim=1)
    times = policy.flow_times()
    t_emb = policy.time_in(times[:-1])
    base0 = time0 = None
    if policy.pose_in is None:  # ActionFlow: the first IPA's projection, split
        to_in = policy.encoder.blocks[0].attn.to_in
        base0, time0 = to_in(s_fixed), torch.nn.functional.linear(t_emb, to_in.weight)
    inputs = dict(s_fixed=s_fixed, R_obs=tokens.R, p_obs=tokens.p, base0=base0, time0=time0,
                  t_emb=t_emb, dt=times[1:] - times[:-1], p0=p.reshape(B, -1, 3),
                  R0=R.reshape(B, -1, 3, 3))
    return sampler, inputs


def _scene_inputs(inputs: dict, b: int) -> dict:
    """run's inputs for scene b of run_batch's."""
    return {k: v if v is None or k in ("time0", "t_emb", "dt") else v[b]
            for k, v in inputs.items()}


def _first(inputs: dict, B: int) -> dict:
    return {k: v if v is None or k in ("time0", "t_emb", "dt") else v[:B]
            for k, v in inputs.items()}


@pytest.fixture(scope="module", params=[("actionflow", "thesis", 64, 4),
                                        ("actionflow", "points", 64, 4), ("noipa", None, 64, 4),
                                        ("actionflow", "thesis", 32, 2),
                                        ("actionflow", "points", 32, 2), ("noipa", None, 32, 2)],
                ids=["thesis", "points", "noipa", "thesis-2heads", "points-2heads",
                     "noipa-2heads"])
def case(request):
    """A policy's sampler (4 heads of 16: the kernel's unrolled preparation; 2 heads: the
    general one), inputs for 32 scenes, and each scene's chunk run alone (one thread)."""
    kind, ipa, d_emb, heads = request.param
    policy = _policy(kind=kind, d_emb=d_emb, heads=heads, **({"ipa": ipa} if ipa else {}))
    sampler, inputs = _sampler_and_inputs(policy, _obs(max(SIZES), seed=1))
    alone = [sampler.run(**_scene_inputs(inputs, b)) for b in range(max(SIZES))]
    return f"{kind}, {heads} heads", sampler, inputs, alone


@pytest.mark.parametrize("threads", [1, 2])
def test_batch_rows_are_bitwise_the_scenes_alone(case, threads):
    kind, sampler, inputs, alone = case
    for B in SIZES:
        p, R, chunk = sampler.run_batch(**_first(inputs, B), threads=threads)
        assert p.shape == (B, 2 * T_P, 3) and R.shape == (B, 2 * T_P, 3, 3)
        assert chunk.shape == (B, 2 * T_P, 8)
        for b in range(B):
            assert torch.equal(chunk[b], alone[b][2]), f"{kind}, B={B}, scene {b}"
            assert torch.equal(p[b], alone[b][0]) and torch.equal(R[b], alone[b][1])


@pytest.mark.parametrize("group", [1, 3, 32])
def test_group_size_changes_no_result(case, group):
    """Scenes per group (32: the linear layers over all B N_t token rows at once; 3: a last
    group of 2) and a workspace grown from one group to another."""
    kind, sampler, inputs, alone = case
    sampler.group = group
    try:
        chunk = sampler.run_batch(**inputs, threads=2 if group == 3 else 1)[2]
    finally:
        sampler.group = None
    assert all(torch.equal(chunk[b], alone[b][2]) for b in range(len(alone))), (kind, group)


def test_avx2_and_avx512_kernels_agree_bitwise(case):
    kind, sampler, inputs, alone = case
    if sampler.isa != "avx512":
        pytest.skip("this CPU has no AVX-512F")
    sampler.isa = "avx2"
    try:
        chunk = sampler.run_batch(**_first(inputs, 7))[2]
    finally:
        sampler.isa = "avx512"
    assert all(torch.equal(chunk[b], alone[b][2]) for b in range(7)), kind


def test_isa_must_be_known():
    sampler, _ = _sampler_and_inputs(_policy(kind="actionflow"), _obs(1))
    with pytest.raises(ConfigError, match="isa must be one of"):
        sampler.isa = "sse2"


@pytest.mark.parametrize("options", [{"kind": "actionflow"},
                                     {"kind": "actionflow", "ipa": "points"},
                                     {"kind": "noipa"}], ids=["thesis", "points", "noipa"])
def test_run_batch_matches_the_torch_sampler(options):
    policy, obs = _policy(**options), _obs(3, seed=2)
    sampler, inputs = _sampler_and_inputs(policy, obs, seed=4)
    chunk = sampler.run_batch(**inputs)[2].view(3, T_P, ARMS, 8)
    reference = make_sampler(policy, "cpu", SamplerOptions(native=False))
    expected = reference.sample(obs, torch.Generator().manual_seed(4))["action_poses"]
    err = (chunk - expected).abs().max()
    assert err <= 2e-5, f"C batch vs torch sampler: {float(err):.2e}"
    assert (chunk[..., :3] - inputs["p0"].view(3, T_P, ARMS, 3)).abs().max() > 1e-2


def test_empty_batch():
    sampler, inputs = _sampler_and_inputs(_policy(kind="actionflow"), _obs(2))
    p, R, chunk = sampler.run_batch(**_first(inputs, 0))
    assert p.shape == (0, 2 * T_P, 3) and R.shape == (0, 2 * T_P, 3, 3)
    assert chunk.shape == (0, 2 * T_P, 8)


def test_run_batch_rejects_wrong_shapes():
    sampler, inputs = _sampler_and_inputs(_policy(kind="actionflow"), _obs(2))
    n_tok = 2 * T_P + T_O * N
    with pytest.raises(InvalidTargetError, match=rf"s_fixed must be \(B, N_t, D\) = "
                                                 rf"\(B, {n_tok}, 64\), got \({n_tok}, 64\)"):
        sampler.run_batch(**{**inputs, "s_fixed": inputs["s_fixed"][0]})
    with pytest.raises(InvalidTargetError, match=rf"p0 must be \(2, {2 * T_P}, 3\)"):
        sampler.run_batch(**{**inputs, "p0": inputs["p0"][:1]})
    with pytest.raises(InvalidTargetError, match=rf"R_obs must be \(2, {T_O * N}, 3, 3\)"):
        sampler.run_batch(**{**inputs, "R_obs": inputs["R_obs"][:, 1:]})
    with pytest.raises(InvalidTargetError, match=r"t_emb must be \(10, 64\)"):  # shared
        sampler.run_batch(**{**inputs, "t_emb": inputs["t_emb"].expand(2, -1, -1)})
    with pytest.raises(InvalidTargetError, match="base0 must be .* got None"):  # ActionFlow
        sampler.run_batch(**{**inputs, "base0": None})
