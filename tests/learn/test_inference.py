"""kinbi.learn.inference: which sampler make_sampler chooses, what sampler_in_use says,
and that every sampler computes a row's chunk from that row alone, bit for bit."""

import warnings

import pytest
import torch

from kinbi.errors import ConfigError
from kinbi.learn.checkpoint import build_policy
from kinbi.learn.inference import (
    EagerSampler,
    Sampler,
    SamplerOptions,
    make_sampler,
    sampler_in_use,
)
from kinbi.learn.lie_torch import matrix_to_quat, random_rotation
from kinbi.learn.native import build
from kinbi.learn.policies.base import KINDS, PolicyConfig

SIZES = {"obs_dim": 35, "action_dim": 14, "poses": 5, "features": 1}
HAS_C = build.cpu_supported()


def _policy(kind: str, **options):
    torch.manual_seed(0)
    config = PolicyConfig(kind=kind, d_emb=32, heads=2, layers=2, inference_steps=4,
                          **options)
    policy = build_policy(config, SIZES)
    with torch.no_grad():  # away from the near-zero initial head
        for t in policy.parameters():
            t.add_(0.05 * torch.randn(t.shape))
    return policy.eval()


def _batch(kind: str, B: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    if kind in ("dp", "fm"):
        return {"obs": torch.rand(B, 4, SIZES["obs_dim"], generator=g) * 2 - 1}
    shape = (B, 4, SIZES["poses"])
    q = matrix_to_quat(random_rotation(shape, g))
    return {"obs_poses": torch.cat([torch.randn(*shape, 3, generator=g) * 0.3, q], -1),
            "obs_features": torch.rand(*shape, 1, generator=g)}


def _key(kind: str) -> str:
    return "action" if kind in ("dp", "fm") else "action_poses"


def _gens(seeds):
    return [torch.Generator().manual_seed(s) for s in seeds]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("native", [True, False])
def test_a_rows_chunk_does_not_depend_on_its_batch(kind, native):
    sampler = make_sampler(_policy(kind), "cpu", SamplerOptions(native=native))
    B = 9
    batch = _batch(kind, B)
    full = sampler.sample(batch, _gens(range(10, 10 + B)))[_key(kind)]
    for b in range(B):
        alone = sampler.sample({k: v[b:b + 1] for k, v in batch.items()}, _gens([10 + b]))
        assert torch.equal(alone[_key(kind)][0], full[b]), f"row {b} ({sampler.name})"
    pair = sampler.sample({k: v[[7, 2]] for k, v in batch.items()}, _gens([17, 12]))
    assert torch.equal(pair[_key(kind)], full[[7, 2]])
    assert not torch.equal(full[0], full[1])


@pytest.mark.parametrize("kind", KINDS)
def test_every_sampler_matches_the_eager_reference(kind):
    policy = _policy(kind)
    batch = _batch(kind, 3)
    eager = policy.sample(batch, _gens([1, 2, 3]))[_key(kind)]
    for options in (SamplerOptions(), SamplerOptions(native=False)):
        chunk = make_sampler(policy, "cpu", options).sample(batch, _gens([1, 2, 3]))
        assert (chunk[_key(kind)] - eager).abs().max() <= 2e-5
    assert torch.equal(EagerSampler(policy, torch.device("cpu")).sample(
        batch, _gens([1, 2, 3]))[_key(kind)], eager)


def test_one_generator_per_row_or_one_for_all():
    """For one row both forms draw the same noise; a count that does not match the batch
    is refused."""
    sampler = make_sampler(_policy("fm"))
    batch = _batch("fm", 2)
    one = {k: v[:1] for k, v in batch.items()}
    assert torch.equal(sampler.sample(one, torch.Generator().manual_seed(5))["action"],
                       sampler.sample(one, _gens([5]))["action"])
    with pytest.raises(ConfigError, match="3 generators for a batch of 2 rows"):
        sampler.sample(batch, _gens([1, 2, 3]))


@pytest.mark.parametrize("kind", KINDS)
def test_the_choice_and_what_sampler_in_use_says(kind):
    policy = _policy(kind)
    default = make_sampler(policy)
    assert isinstance(default, Sampler)
    assert sampler_in_use(default) == ("native" if HAS_C else "eager")
    assert default.device == torch.device("cpu") and default.dtype == torch.float32
    assert sampler_in_use(make_sampler(policy, "cpu", SamplerOptions(native=False))) \
        == "eager"
    assert sampler_in_use(make_sampler(policy, "cpu", SamplerOptions(compile=True,
                                                                    native=False))) \
        == "compiled"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        double = make_sampler(policy.double())  # the C sampler is float32 only
    assert sampler_in_use(double) == "eager" and double.dtype == torch.float64
    # switching back: a new sampler, a true name
    assert sampler_in_use(make_sampler(policy.float())) == sampler_in_use(default)


def test_samplers_refuse_a_policy_in_training_mode_or_moved():
    policy = _policy("actionflow")
    for options in (SamplerOptions(), SamplerOptions(native=False)):
        sampler = make_sampler(policy, "cpu", options)
        policy.train()
        with pytest.raises(ConfigError, match="eval-mode"):
            sampler.sample(_batch("actionflow", 1))
        policy.eval()


def test_unknown_or_unavailable_devices_are_refused():
    policy = _policy("fm")
    with pytest.raises(ConfigError, match="unknown device 'gpu'"):
        make_sampler(policy, "gpu")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="'cuda:3' is not available here"):
            make_sampler(policy, "cuda:3")
    with pytest.raises(ConfigError, match="native_threads must be 1 or 2"):
        SamplerOptions(native_threads=4)


def test_the_expected_sampler_is_what_runs(monkeypatch):
    """What a study's DP / FM evaluation names in its key: the C sampler on the CPU where
    the kernel builds, the eager step on a GPU (named, not present) or without a compiler."""
    from kinbi.learn.inference import select
    from kinbi.learn.native import build

    for kind in KINDS:
        expected = select.expected_sampler(kind, "cpu")
        assert expected == ("native" if HAS_C else "eager")
        assert sampler_in_use(make_sampler(_policy(kind))) == expected
        assert select.expected_sampler(kind, "cuda:1") == "eager"

    def unavailable(name):
        raise build.NativeUnavailableError(f"{name}: no C compiler")
    monkeypatch.setattr(build, "load", unavailable)
    assert select.expected_sampler("dp", "cpu") == "eager"
