"""The GPU check: policy speed and batched rollouts on a CUDA device, in one JSON.

Run it on a machine with a GPU and kinbi installed against a CUDA build of torch::

    python bench/gpu_check.py --json gpu_check.json [--device cuda:0] [--episodes 50]

It runs ``kinbi bench policy --device cuda`` at train batches 128 and 1024 and chunk
batches 1 and 256, ``kinbi bench train --device cuda`` (eager and compiled, batches 128
and 1024; from which the thesis preset's GPU-hours follow), five seeds trained together
against one (``kinbi train --seeds``), then ``kinbi bench eval
--device cuda`` for every policy at lockstep batches 1, 32 and 100, and writes
everything with the device's name, torch and CUDA versions. A few minutes on an H100 with
the defaults. Without CUDA it stops with one line.
"""

from __future__ import annotations

import json
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro

from kinbi.bench.policy import POLICIES, bench_policies
from kinbi.bench.rollouts import bench_eval
from kinbi.bench.train import bench_seeds, bench_train
from kinbi.learn.policies.base import KINDS


@dataclass(frozen=True)
class Args:
    json: Path = Path("gpu_check.json")
    device: str = "cuda"
    episodes: int = 50
    """episodes per batch size in the rollout benchmark"""
    horizon: int = 40
    batches: tuple[int, ...] = (1, 32, 100)
    repeats: int = 10


def thesis_gpu_hours(train: list[dict]) -> dict[str, float]:
    """Hours of optimiser steps the thesis preset's trainings take at batch 128 with each
    policy's fastest measured step (eager or compiled), per policy and in all
    (:func:`kinbi.experiments.compute.thesis_steps`)."""
    from kinbi.experiments.compute import thesis_steps

    best: dict[str, float] = {}
    for r in train:
        if r["batch"] == 128:
            best[r["policy"]] = min(best.get(r["policy"], float("inf")), r["step_ms"] / 1e3)
    steps = thesis_steps()
    hours = {k: steps[k] * s / 3600 for k, s in best.items() if k in steps}
    return hours | {"total": sum(hours.values())}


def main(args: Args) -> int:
    if not torch.cuda.is_available():
        print("gpu_check: no CUDA device here (torch.cuda.is_available() is False)",
              file=sys.stderr)
        return 2
    start = time.perf_counter()
    device = torch.device(args.device)
    out = {"device": args.device, "card": torch.cuda.get_device_name(device),
           "torch": torch.__version__, "cuda": torch.version.cuda,
           "python": platform.python_version(), "policy": {}, "eval": {}}
    for train_batch, chunk_batch in ((128, 1), (1024, 256)):
        key = f"train{train_batch}_chunk{chunk_batch}"
        out["policy"][key] = bench_policies(POLICIES, args.repeats, 1, False, args.device,
                                            train_batch, chunk_batch)
        print(key, {k: (round(v["train_step_ms"], 2), round(v["chunk_latency_ms"], 2))
                    for k, v in out["policy"][key].items()}, flush=True)
    out["train"] = []  # the trainer's step, eager and compiled: the thesis preset's GPU-hours
    for kind in KINDS:
        for batch in (128, 1024):
            for compiled in (False, True):
                r = bench_train(kind, batch, args.repeats, 1, compiled, args.device)
                out["train"].append(r)
                print(f"train {kind} batch {batch}{' compiled' if compiled else ''}: "
                      f"{r['step_ms']:.2f} ms/step, {r['samples_per_s']:.0f} samples/s",
                      flush=True)
    out["seeds_together"] = []  # kinbi train --seeds: 5 seeds in one batched step
    for kind in KINDS:
        for compiled in (False, True):
            r = bench_seeds(kind, 5, 128, args.repeats, compiled, args.device)
            out["seeds_together"].append(r)
            print(f"train {kind} 5 seeds together{' compiled' if compiled else ''}: "
                  f"{r['samples_per_s']:.0f} samples/s, {r['speedup']:.2f}x one after the "
                  "other", flush=True)
    out["thesis_gpu_hours"] = thesis_gpu_hours(out["train"])
    print("thesis preset on this card (best step per policy, batch 128):",
          {k: round(v, 1) for k, v in out["thesis_gpu_hours"].items()}, flush=True)
    for kind in KINDS:
        out["eval"][kind] = bench_eval(kind, args.episodes, args.batches, args.device,
                                       args.horizon, say=lambda row: print(row, flush=True))
    out["seconds"] = time.perf_counter() - start
    args.json.write_text(json.dumps(out, indent=1))
    print(f"{args.json}: {out['card']}, {out['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args)))
