"""Chunk latency of Diffusion Policy and Flow Matching per sampler, in CPU time of the calling
thread, for a machine shared with other work.

The shapes of :mod:`kinbi.bench.policy` (the ``lift`` sizes: T_o = 4 observations of 35
values, T_p = 8 actions of 14, the default model, 25 steps), at batch 1 and 32, per-row
generators as in batched rollouts; one torch thread and one C thread. The samplers are
built directly (not through ``make_sampler``): ``eager``
(:class:`~kinbi.learn.inference.base.EagerSampler`, what runs where no C sampler does) and
``native`` (:class:`~kinbi.learn.native.vector.CVectorSampler`), in one run and interleaved
round by round, so that the machine's load falls on each alike. ``time.thread_time``
counts the core-seconds of this thread only (cache contention from other processes still
inflates it: an upper estimate of the idle figure)::

    PYTHONPATH=. python bench/vector_sampler_latency.py --json out.json [--rounds 30]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import torch

from kinbi.bench.policy import ACTION_DIM, FEATURES, OBS_DIM, POSES, _batch
from kinbi.learn.checkpoint import build_policy
from kinbi.learn.inference.base import EagerSampler
from kinbi.learn.native.vector import CVectorSampler
from kinbi.learn.policies.base import config_from_name

SAMPLERS = {"eager": lambda p: EagerSampler(p, "cpu"),
            "native": lambda p: CVectorSampler(p, threads=1)}


def bench(kind: str, batch: int, rounds: int) -> dict:
    """Median, min and max CPU milliseconds per chunk of each sampler for ``kind``."""
    config = config_from_name(kind)
    sizes = {"obs_dim": OBS_DIM, "action_dim": ACTION_DIM, "poses": POSES,
             "features": FEATURES}
    torch.manual_seed(0)
    policy = build_policy(config, sizes).eval()
    obs = _batch(kind, config, batch, torch.Generator().manual_seed(0))
    obs = {"obs": obs["obs"]}
    samplers = {name: make(policy) for name, make in SAMPLERS.items()}
    times: dict[str, list[float]] = {name: [] for name in samplers}
    chunks = {}
    for name, sampler in samplers.items():  # warm-up: packs
        gens = [torch.Generator().manual_seed(i) for i in range(batch)]
        chunks[name] = sampler.sample(obs, gens)["action"]
    for _ in range(rounds):
        for name, sampler in samplers.items():
            gens = [torch.Generator().manual_seed(i) for i in range(batch)]
            start = time.thread_time()
            sampler.sample(obs, gens)
            times[name].append(1e3 * (time.thread_time() - start))
    out = {name: {"median_ms": statistics.median(ms), "min_ms": min(ms), "max_ms": max(ms),
                  "n": len(ms)} for name, ms in times.items()}
    out["native_vs_eager_max_abs"] = float((chunks["native"] - chunks["eager"]).abs().max())
    return out


def _cpu() -> str:
    """The CPU's model name (/proc/cpuinfo), else the platform's word for it."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        lines = []
    names = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    return names[0] if names else platform.processor() or platform.machine()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", required=True)
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--kinds", nargs="+", default=["dp", "fm"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 32])
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = {f"{kind}-b{B}": bench(kind, B, args.rounds)
               for kind in args.kinds for B in args.batches}
    meta = {"cpu": _cpu(), "cores": os.cpu_count(), "torch": torch.__version__,
            "clock": "time.thread_time", "torch_threads": 1, "native_threads": 1,
            "rounds": args.rounds, "load_average": os.getloadavg()}
    with open(args.json, "w") as f:
        json.dump({"meta": meta, "results": results}, f, indent=1)
    for key, r in results.items():
        print(key, "  ".join(f"{n} {r[n]['median_ms']:.2f}" for n in SAMPLERS),
              f"(native vs eager {r['native_vs_eager_max_abs']:.1e})")


if __name__ == "__main__":
    main()
