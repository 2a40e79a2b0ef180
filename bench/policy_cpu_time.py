"""Policy speed in CPU time of the calling thread, for a machine shared with other work.

``kinbi bench policy`` times wall clock, which on a busy machine measures the other
processes as much as the policy. This script times the same things (the shapes of
:mod:`kinbi.bench.policy`: a train step at batch 128 next to a bare
``nn.TransformerEncoder`` of the same width, depth and token count, and a chunk at batch 1
in the sampler ``make_sampler`` picks) in ``time.thread_time`` / ``time.process_time``
seconds, one torch thread and one C-sampler thread: the core-seconds the work takes,
whatever else runs. Cache and memory contention still inflate it, so it is an upper
estimate of the idle figure, not the idle figure. Medians (and the range) of ``--chunks``
chunks and ``--steps`` train steps::

    PYTHONPATH=. python bench/policy_cpu_time.py --json out.json [--policies actionflow ...]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import torch
from torch import nn

from kinbi.bench.policy import ACTION_DIM, FEATURES, OBS_DIM, POSES, _batch
from kinbi.learn.checkpoint import build_policy
from kinbi.learn.inference import SamplerOptions, make_sampler, sampler_in_use
from kinbi.learn.policies.base import POSE_KINDS, config_from_name

POLICIES = ("actionflow", "actionflow[ipa=points]", "noipa")


def _cpu_ms(fn, n: int, clock=time.process_time) -> list[float]:
    fn()  # warm-up (packing, compiling)
    out = []
    for _ in range(n):
        c0 = clock()
        fn()
        out.append(1e3 * (clock() - c0))
    return out


def _summary(ms: list[float]) -> dict:
    return {"median": statistics.median(ms), "min": min(ms), "max": max(ms), "n": len(ms)}


def bench(name: str, chunks: int, steps: int) -> dict:
    """CPU milliseconds of ``name``'s train step, its bare twin's, and its chunk."""
    config = config_from_name(name)
    g = torch.Generator().manual_seed(0)
    sizes = {"obs_dim": OBS_DIM, "action_dim": ACTION_DIM, "poses": POSES,
             "features": FEATURES}
    policy = build_policy(config, sizes)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    batch = _batch(config.kind, config, 128, g)

    def step():
        loss = policy(batch, g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    train = _cpu_ms(step, steps)
    policy.eval()
    sampler = make_sampler(policy, "cpu", SamplerOptions(native_threads=1))
    one = _batch(config.kind, config, 1, g)
    gens = [torch.Generator().manual_seed(0)]
    chunk = _cpu_ms(lambda: sampler.sample(one, gens), chunks, time.thread_time)
    tokens = (2 * config.pred_horizon + POSES * config.obs_horizon if config.kind in POSE_KINDS
              else config.pred_horizon + config.obs_horizon + 1)
    layer = nn.TransformerEncoderLayer(config.d_emb, config.heads, 4 * config.d_emb, 0.0,
                                       batch_first=True)
    bare = nn.TransformerEncoder(layer, config.layers, enable_nested_tensor=False)
    bare_opt = torch.optim.AdamW(bare.parameters(), lr=1e-4)
    x = torch.randn(128, tokens, config.d_emb, generator=g)

    def bare_step():
        loss = bare(x).square().mean()
        bare_opt.zero_grad()
        loss.backward()
        bare_opt.step()
    bare_train = _cpu_ms(bare_step, steps)
    t, b = statistics.median(train), statistics.median(bare_train)
    return {"config": config.model_fields(), "sampler": sampler_in_use(sampler),
            "chunk_cpu_ms": _summary(chunk), "train_step_cpu_ms": _summary(train),
            "bare_train_step_cpu_ms": _summary(bare_train), "train_ratio": t / b}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", nargs="+", default=list(POLICIES))
    ap.add_argument("--chunks", type=int, default=60)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    load_before = os.getloadavg()
    results = {}
    for name in args.policies:
        results[name] = r = bench(name, args.chunks, args.steps)
        print(f"{name:24s} chunk {r['chunk_cpu_ms']['median']:6.1f} ms CPU "
              f"({r['chunk_cpu_ms']['min']:.1f}-{r['chunk_cpu_ms']['max']:.1f})  train step "
              f"{r['train_step_cpu_ms']['median']:7.1f} ms CPU ({r['train_ratio']:.2f}x bare)",
              flush=True)
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo")
                if line.startswith("model name")), platform.processor())
    with open(args.json, "w") as f:
        json.dump({"cpu": cpu, "cpus": os.cpu_count(), "torch": torch.__version__,
                   "threads": 1, "loadavg_before": load_before,
                   "loadavg_after": os.getloadavg(), "results": results}, f, indent=1)


if __name__ == "__main__":
    main()
