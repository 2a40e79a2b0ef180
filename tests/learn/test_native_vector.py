"""The C sampler of Diffusion Policy and Flow Matching (kinbi.learn.native.vector): the same
chunks as the torch sampler to float32 rounding on either instruction set and thread count;
scene b of a batch bitwise the chunk it gets alone (any batch, group, thread count, and both
instruction sets alike); deterministic; following new weights; rejecting what it does not
implement with ConfigError (callers fall back to a torch sampler) and bad input with
InvalidTargetError; faster than the eager torch sampler."""

import copy
import shutil
import time

import pytest
import torch

from kinbi.errors import ConfigError, InvalidTargetError
from kinbi.learn.checkpoint import build_policy
from kinbi.learn.inference import EagerSampler, Sampler
from kinbi.learn.native import build
from kinbi.learn.native.vector import CVectorSampler
from kinbi.learn.policies.base import PolicyConfig

pytestmark = pytest.mark.skipif(not build.cpu_supported() or shutil.which("cc") is None,
                                reason="the C sampler needs x86-64 with AVX2/FMA and a cc")
SIZES = {"obs_dim": 35, "action_dim": 14, "poses": 5, "features": 1}  # lift's vector form
T_O, T_P = 4, 8
KINDS = ("dp", "fm")
TOLERANCE = 2e-5
"""|C − torch| per chunk entry, plus (DP) a multiple of the float32 torch sampler's own
distance to float64 (:func:`_float64_chunks`). FM measured up to 1e-6; DP mostly 2e-6 to
7e-6, but up to 8e-4 where an entry of the predicted clean chunk escapes the clamp in
DDIM's first steps, whose 1 / √ᾱ_t (up to 2000) amplifies the network's rounding: there
the float32 torch sampler is as far from float64 (measured 1e-4 to 8e-4, the C sampler
alike), so the bound is on the problem's float32 conditioning, not on the kernel."""
ISAS = ("avx2", "avx512")


@pytest.fixture(autouse=True)
def _one_thread():
    """Tiny tensors: one torch thread avoids spin-waiting on a shared machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _policy(kind: str, seed: int = 0, **options):
    """An eval-mode float32 DP or FM policy whose weights are moved away from their initial
    values (the near-zero initial head would make every chunk nearly its noise)."""
    base = dict(kind=kind, obs_horizon=T_O, pred_horizon=T_P, d_emb=64, heads=4, layers=2,
                inference_steps=10)
    torch.manual_seed(seed)
    policy = build_policy(PolicyConfig(**{**base, **options}), SIZES)
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for t in policy.parameters():
            t.add_(0.05 * torch.randn(t.shape, generator=g))
    return policy.eval()


def _obs(B: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {"obs": torch.rand(B, T_O, SIZES["obs_dim"], generator=g) * 2 - 1}


def _gens(B: int, first: int = 0) -> list[torch.Generator]:
    return [torch.Generator().manual_seed(first + b) for b in range(B)]


def _chunk(sampler, obs, first: int = 0) -> torch.Tensor:
    return sampler.sample(obs, _gens(obs["obs"].shape[0], first))["action"]


def _skip_without(isa: str, sampler: CVectorSampler) -> None:
    if isa == "avx512" and sampler.kernel.isa != "avx512":
        pytest.skip("this CPU has no AVX-512F")


def _float64_chunks(policy, obs, B: int) -> torch.Tensor:
    """The torch sampler's chunks in float64 from the float32 sampler's noise (its draws, in
    float32 and widened: torch.randn of float64 draws other numbers)."""
    randn = torch.randn

    def float32_randn(*args, dtype=None, **kwargs):
        return randn(*args, dtype=torch.float32, **kwargs).to(dtype or torch.float32)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(torch, "randn", float32_randn)
        sampler = EagerSampler(copy.deepcopy(policy).double(), "cpu")
        return _chunk(sampler, {"obs": obs["obs"].double()})


@pytest.fixture(scope="module", params=[("dp", 4, 1), ("fm", 4, 1), ("dp", 8, 1),
                                        ("fm", 2, 1), ("dp", 2, 0)],
                ids=["dp", "fm", "dp-8heads", "fm-2heads", "dp-2heads-conditioned"])
def case(request):
    """A policy (4 heads of 16; 8 heads of 8: the padded-head path; 2 heads of 32, on
    scenes where DP's float32 chunks are 6e-4 from float64), its C sampler, 7 scenes, and
    the torch sampler's chunks of them in float32 and in float64."""
    kind, heads, scenes = request.param
    policy = _policy(kind, heads=heads)
    obs = _obs(7, seed=scenes)
    torch_chunks = _chunk(EagerSampler(policy, "cpu"), obs), _float64_chunks(policy, obs, 7)
    return kind, policy, CVectorSampler(policy), obs, torch_chunks


@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("threads", [1, 2])
def test_matches_the_torch_sampler(case, isa, threads):
    kind, policy, sampler, obs, (expected, exact) = case
    _skip_without(isa, sampler)
    sampler.threads, sampler.kernel.isa = threads, isa
    try:
        chunk = _chunk(sampler, obs)
    finally:
        sampler.threads, sampler.kernel.isa = 1, "avx512" if sampler.kernel._avx512 else "avx2"
    assert chunk.shape == expected.shape == (7, T_P, SIZES["action_dim"])
    err = float((chunk - expected).abs().max())
    torch_err = float((expected - exact).abs().max())  # float32 torch vs float64
    own_err = float((chunk - exact).abs().max())
    slack = 0.0 if kind == "fm" else 3 * torch_err
    assert err <= TOLERANCE + slack, f"{kind}: C vs torch sampler {err:.2e}, torch vs " \
                                     f"float64 {torch_err:.2e}"
    assert own_err <= TOLERANCE + 2 * torch_err, f"{kind}: C vs float64 {own_err:.2e}"
    noise = torch.stack([torch.randn(T_P, SIZES["action_dim"], generator=g) for g in _gens(7)])
    assert (chunk - noise).abs().max() > 0.1, "the chunk did not move from its noise"


def test_a_scenes_chunk_is_bitwise_the_same_alone_and_in_any_batch(case):
    """Alone vs in a batch of 7, on 1 and 2 threads, in groups of 1, 3 (a last group of 1)
    and 7 scenes, and with the AVX2 and the AVX-512 products."""
    kind, policy, sampler, obs, _ = case
    alone = torch.cat([_chunk(sampler, {"obs": obs["obs"][b:b + 1]}, first=b)
                       for b in range(7)])
    isas = ISAS if sampler.kernel.isa == "avx512" else ISAS[:1]
    for isa in isas:
        for threads in (1, 2):
            for group in (None, 1, 3, 7):
                sampler.kernel.isa, sampler.threads, sampler.kernel.group = isa, threads, group
                try:
                    batch = _chunk(sampler, obs)
                finally:
                    sampler.kernel.isa, sampler.threads, sampler.kernel.group = isas[-1], 1, None
                assert torch.equal(batch, alone), (kind, isa, threads, group)
    assert not torch.equal(alone[0], alone[1])


@pytest.mark.parametrize("kind", KINDS)
def test_deterministic_and_the_noise_is_the_torch_samplers(kind):
    """The same seeds give the same chunk, bitwise; other seeds another; one generator for
    the batch (or the global one) draws the noise as the torch sampler draws it."""
    policy, obs = _policy(kind), _obs(3)
    sampler, eager = CVectorSampler(policy), EagerSampler(policy, "cpu")
    assert torch.equal(_chunk(sampler, obs), _chunk(sampler, obs))
    assert not torch.allclose(_chunk(sampler, obs), _chunk(sampler, obs, first=10))
    one = sampler.sample(obs, torch.Generator().manual_seed(5))["action"]
    expected = eager.sample(obs, torch.Generator().manual_seed(5))["action"]
    assert float((one - expected).abs().max()) <= TOLERANCE
    torch.manual_seed(6)
    shared = sampler.sample(obs)["action"]
    torch.manual_seed(6)
    assert float((shared - eager.sample(obs)["action"]).abs().max()) <= TOLERANCE


def test_is_a_sampler_of_the_inference_interface():
    policy = _policy("fm")
    sampler = CVectorSampler(policy, threads=2)
    assert isinstance(sampler, Sampler) and sampler.policy is policy
    assert (sampler.name, sampler.device, sampler.dtype) == ("native", torch.device("cpu"),
                                                             torch.float32)
    empty = sampler.sample({"obs": torch.zeros(0, T_O, SIZES["obs_dim"])})["action"]
    assert empty.shape == (0, T_P, SIZES["action_dim"])


@pytest.mark.parametrize("kind", KINDS)
def test_follows_new_weights(kind):
    policy, other, obs = _policy(kind, 0), _policy(kind, 1), _obs(2)
    sampler = CVectorSampler(policy)
    before = _chunk(sampler, obs)
    policy.load_state_dict(other.state_dict())  # in place: the packed copy is stale
    after = _chunk(sampler, obs)
    assert torch.equal(after, _chunk(CVectorSampler(other), obs))
    assert (after - before).abs().max() > 1e-3
    policy.load_state_dict(_policy(kind, 2).state_dict(), assign=True)  # new tensors
    assert torch.equal(_chunk(sampler, obs), _chunk(CVectorSampler(_policy(kind, 2)), obs))
    policy.double()  # replaced tensors of another dtype: refused, not silently wrong
    with pytest.raises(ConfigError, match="float32 policy on the CPU"):
        _chunk(sampler, obs)


@pytest.mark.parametrize("options", [{"d_emb": 24, "heads": 2}, {"d_emb": 24, "heads": 3},
                                     {"d_emb": 8, "heads": 2}],
                         ids=["24-wide", "24-wide-3heads", "8-wide"])
@pytest.mark.parametrize("kind", KINDS)
def test_unsupported_sizes_are_a_config_error(kind, options):
    """Widths that are not a multiple of 16: ConfigError, on which callers fall back."""
    with pytest.raises(ConfigError, match="does not support these sizes"):
        CVectorSampler(_policy(kind, **options))


def test_other_policies_and_dtypes_are_a_config_error():
    with pytest.raises(ConfigError, match="runs vector policies of the updates ddim / euler, "
                                          "not ActionFlowPolicy"):
        CVectorSampler(build_policy(PolicyConfig(kind="actionflow", d_emb=32, heads=2,
                                                 layers=1), SIZES))
    with pytest.raises(ConfigError, match="float32 policy on the CPU"):
        CVectorSampler(_policy("dp").double())
    with pytest.raises(ConfigError, match="1 or 2 threads"):
        CVectorSampler(_policy("dp"), threads=3)
    policy = _policy("fm").train()
    with pytest.raises(ConfigError, match="eval-mode"):
        CVectorSampler(policy).sample(_obs(1), _gens(1))


def test_wrong_observations_are_rejected():
    sampler = CVectorSampler(_policy("fm"))
    with pytest.raises(InvalidTargetError, match=r"obs must be \(B, 4, 35\), got \(2, 3, 35\)"):
        sampler.sample({"obs": torch.zeros(2, 3, SIZES["obs_dim"])}, _gens(2))
    with pytest.raises(InvalidTargetError, match=r"a0 must be \(2, 8, 14\), got \(2, 8, 13\)"):
        plan = sampler._plan
        plan.kernel.run(torch.zeros(2, T_O, 35), torch.zeros(2, T_P, 13), plan.time_kv,
                        plan.coef)


@pytest.mark.parametrize("kind", KINDS)
def test_much_faster_than_the_eager_sampler(kind):
    """At the lift sizes (4 layers, 25 steps), batch 1, in CPU time of this thread (measured
    here: 0.7 against 19 ms; the traced sampler 12 ms)."""
    policy, obs = _policy(kind, layers=4, inference_steps=25), _obs(1)

    def median_ms(sampler) -> float:
        _chunk(sampler, obs)
        times = []
        for _ in range(5):
            start = time.thread_time()
            _chunk(sampler, obs)
            times.append(time.thread_time() - start)
        return 1e3 * sorted(times)[2]

    native, eager = median_ms(CVectorSampler(policy)), median_ms(EagerSampler(policy, "cpu"))
    assert native < eager / 4, f"C sampler {native:.1f} ms vs eager {eager:.1f} ms"
