"""Policy speed: train-step time (batch 128 by default) and chunk latency (batch 1 by
default), per policy, next to a bare ``torch.nn.TransformerEncoder`` of the same width,
depth and token count, on any torch device (CUDA timings synchronise the device).

Inputs are synthetic with the shapes of the ``lift`` task (T_o = 4, T_p = 8; vector form:
35 observation values (quaternions as 6-D rotation codes) and 14 actions; pose form: 5
observed poses with 1 feature). The bare encoder's "chunk" is as many forward passes as
the policy's inference steps.
Chunks run in the sampler :func:`~kinbi.learn.inference.make_sampler` chooses: on the
CPU every kind's C sampler on ``threads`` threads (1 or 2), else the eager step, or with
``compile_sampler`` the step compiled by ``torch.compile``. ``sampler`` says which ran;
``first_chunk_s`` is the first chunk's time, packing or compiling included.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import torch
from torch import nn

from kinbi.learn.checkpoint import build_policy
from kinbi.learn.devices import resolve_device
from kinbi.learn.forms import VECTOR
from kinbi.learn.inference import SamplerOptions, make_sampler, sampler_in_use
from kinbi.learn.lie_torch import matrix_to_quat, random_rotation
from kinbi.learn.policies.base import PolicyConfig, config_from_name
from kinbi.learn.policies.registry import data_form
from kinbi.limits import MAX_BATCH, check_count, max_threads

POLICIES = ("dp", "fm", "actionflow", "actionflow[ipa=points]", "noipa")
"""What ``kinbi bench policy`` times by default: every kind, and ActionFlow with both IPAs."""

OBS_DIM, ACTION_DIM, POSES, FEATURES = 35, 14, 5, 1


def _batch(kind: str, config: PolicyConfig, B: int, g: torch.Generator) -> dict:
    T_o, T_p = config.obs_horizon, config.pred_horizon
    if data_form(kind) is VECTOR:
        return {"obs": torch.randn(B, T_o, OBS_DIM, generator=g),
                "action": torch.rand(B, T_p, ACTION_DIM, generator=g) * 2 - 1}

    def poses(*shape: int) -> torch.Tensor:
        q = matrix_to_quat(random_rotation(shape, g))
        return torch.cat([torch.randn(*shape, 3, generator=g) * 0.3, q], -1)
    grip = torch.rand(B, T_p, 2, 1, generator=g) * 2 - 1
    return {"obs_poses": poses(B, T_o, POSES),
            "obs_features": torch.rand(B, T_o, POSES, FEATURES, generator=g),
            "action_poses": torch.cat([poses(B, T_p, 2), grip], -1)}


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


CPU = torch.device("cpu")


def _time(fn: Callable[[], object], repeats: int, device: torch.device = CPU) -> float:
    fn()  # warm-up (packing or compiling)
    _sync(device)
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    _sync(device)
    return (time.perf_counter() - start) / repeats * 1e3


def _on(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device) for k, v in batch.items()}


def check_bench_policy(repeats: int, threads: int, train_batch: int, chunk_batch: int
                       ) -> None:
    """The benchmark's counts in range (:mod:`kinbi.limits`), else ConfigError."""
    check_count("--repeats", repeats)
    check_count("--threads", threads, 1, max_threads())
    check_count("--train-batch", train_batch, 1, MAX_BATCH)
    check_count("--chunk-batch", chunk_batch, 1, MAX_BATCH)


def bench_policy(kind: str, repeats: int = 5, threads: int = 1,
                 compile_sampler: bool = False, device: str = "cpu",
                 train_batch: int = 128, chunk_batch: int = 1) -> dict:
    """Train step (``train_batch``) and chunk latency (``chunk_batch`` windows) of ``kind``
    (a kind, or a variant: ``actionflow[ipa=points]``) and its bare twin, on ``device``.
    ``repeats`` in [1, 10^7], ``threads`` in [1, cores], batches in [1, 65536]."""
    check_bench_policy(repeats, threads, train_batch, chunk_batch)
    torch.set_num_threads(threads)
    dev = resolve_device(device)
    config = config_from_name(kind)
    kind = config.kind
    sizes = {"obs_dim": OBS_DIM, "action_dim": ACTION_DIM, "poses": POSES,
             "features": FEATURES}
    g = torch.Generator().manual_seed(0)
    policy = build_policy(config, sizes).to(dev)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    batch = _on(_batch(kind, config, train_batch, g), dev)

    def step() -> None:
        loss = policy(batch, g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    train_ms = _time(step, repeats, dev)
    policy.eval()
    # the C sampler on as many threads as torch
    sampler = make_sampler(policy, dev, SamplerOptions(compile=compile_sampler,
                                                       native_threads=min(threads, 2)))
    one = _on(_batch(kind, config, chunk_batch, g), dev)
    gens = [torch.Generator().manual_seed(i) for i in range(chunk_batch)]
    start = time.perf_counter()
    sampler.sample(one, gens)  # packs, traces or compiles
    _sync(dev)
    first_chunk_s = time.perf_counter() - start
    chunk_ms = _time(lambda: sampler.sample(one, gens), repeats, dev)

    tokens = policy.token_count()
    layer = nn.TransformerEncoderLayer(config.d_emb, config.heads, 4 * config.d_emb, 0.0,
                                       batch_first=True)
    bare = nn.TransformerEncoder(layer, config.layers, enable_nested_tensor=False).to(dev)
    bare_opt = torch.optim.AdamW(bare.parameters(), lr=1e-4)
    x = torch.randn(max(train_batch, chunk_batch), tokens, config.d_emb, generator=g).to(dev)
    x_train = x[:train_batch]

    def bare_step() -> None:
        loss = bare(x_train).square().mean()
        bare_opt.zero_grad()
        loss.backward()
        bare_opt.step()
    bare_train_ms = _time(bare_step, repeats, dev)
    bare.eval()
    x1 = x[:chunk_batch]

    @torch.no_grad()
    def bare_chunk() -> None:
        for _ in range(config.inference_steps):
            bare(x1)
    bare_chunk_ms = _time(bare_chunk, repeats, dev)
    return {"policy": kind, "config": config.model_fields(), "train_step_ms": train_ms,
            "chunk_latency_ms": chunk_ms,
            "first_chunk_s": first_chunk_s, "compile_sampler": compile_sampler,
            "sampler": sampler_in_use(sampler), "device": str(dev),
            "train_batch": train_batch, "chunk_batch": chunk_batch,
            "bare_train_step_ms": bare_train_ms, "bare_chunk_latency_ms": bare_chunk_ms,
            "tokens": tokens, "inference_steps": config.inference_steps, "threads": threads,
            "parameters": sum(p.numel() for p in policy.parameters())}


def bench_policies(kinds: tuple[str, ...] = POLICIES, repeats: int = 5, threads: int = 1,
                   compile_sampler: bool = False, device: str = "cpu", train_batch: int = 128,
                   chunk_batch: int = 1) -> dict[str, dict]:
    check_bench_policy(repeats, threads, train_batch, chunk_batch)  # before the first kind
    return {k: bench_policy(k, repeats, threads, compile_sampler, device, train_batch,
                            chunk_batch) for k in kinds}
