"""Training speed per policy: samples/s, FLOPs per sample and the share of the hardware's peak.

A step is what :func:`kinbi.learn.train.train` runs: the weight-free inputs
(:meth:`~kinbi.learn.policies.base.Policy.training_inputs`: noise, targets), the loss
(eager or through ``torch.compile``), its gradient and the fused AdamW update, on synthetic
batches with the ``lift`` task's shapes (:mod:`kinbi.bench.policy`). Times are the process's
CPU time (``time.thread_time``) on the CPU, so a loaded machine slows them little; wall time
with the device synchronised on an accelerator.

FLOPs are counted by ``torch.utils.flop_counter.FlopCounterMode`` over one step (matrix
products and attention, forward and backward: what dominates; elementwise work is not
counted). The CPU's nominal fp32 peak of one core is its clock times the FLOPs per cycle
of its widest FMA units (:func:`cpu_peak_gflops`); the measured GEMM rate of a large
single-thread product is given beside it, the roof a training step could reach.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import torch

from kinbi.bench.policy import ACTION_DIM, FEATURES, OBS_DIM, POSES, _batch
from kinbi.learn.checkpoint import build_policy
from kinbi.learn.devices import resolve_device
from kinbi.learn.policies.base import config_from_name
from kinbi.learn.policies.policy import Policy
from kinbi.limits import MAX_BATCH, check_count, max_threads

FLOPS_PER_CYCLE = (("avx512f", 64), ("avx2", 32), ("avx", 16), ("sse2", 8))
"""Nominal fp32 FLOPs per cycle of one core by its widest vector ISA: two FMA units of
16 (AVX-512), 8 (AVX2 + FMA) or 4 (SSE) lanes, two FLOPs per FMA lane; AVX without FMA
counts separate multiply and add units. (Cores that split 512-bit operations in two, e.g.
Zen 4, reach half the AVX-512 figure.)"""


def _cpu_flags_and_mhz() -> tuple[set[str], float | None]:
    flags: set[str] = set()
    mhz = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key == "flags" and not flags:
                flags = set(value.split())
            elif key == "cpu MHz" and mhz is None:
                mhz = float(value)
    except (OSError, ValueError):
        pass
    try:  # the rated maximum where the kernel exposes it (kHz)
        mhz = max(mhz or 0.0, float(Path(
            "/sys/devices/system/cpu/cpu0/cpufreq/cpuinfo_max_freq").read_text()) / 1e3)
    except (OSError, ValueError):
        pass
    return flags, mhz


def cpu_peak_gflops() -> dict:
    """One core's nominal fp32 peak [GFLOP/s] = clock [GHz] x FLOPs per cycle
    (:data:`FLOPS_PER_CYCLE`), with the clock and the ISA it was computed from (``None``
    where /proc/cpuinfo gives no clock)."""
    flags, mhz = _cpu_flags_and_mhz()
    isa, per_cycle = next(((name, n) for name, n in FLOPS_PER_CYCLE if name in flags),
                          ("scalar", 2))
    if isa == "avx2" and "fma" not in flags:
        per_cycle = 16
    ghz = None if mhz is None else mhz / 1e3
    return {"isa": isa, "flops_per_cycle": per_cycle, "clock_ghz": ghz,
            "peak_gflops": None if ghz is None else ghz * per_cycle}


def gemm_gflops(n: int = 1024, repeats: int = 4) -> float:
    """Measured fp32 rate of an (n x n) @ (n x n) product on this thread [GFLOP/s]."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    start = time.thread_time()
    for _ in range(repeats):
        a @ b
    return 2 * n ** 3 * repeats / max(1e-9, time.thread_time() - start) / 1e9


def step_flops(policy: Policy, batch: dict, generator: torch.Generator) -> int:
    """FLOPs of one training step's loss and gradient (FlopCounterMode)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        loss = policy.training_loss(policy.training_inputs(batch, generator))
        loss.backward()
    policy.zero_grad(set_to_none=True)
    return int(counter.get_total_flops())


def time_step(step: Callable[[], object], repeats: int, device: torch.device
              ) -> tuple[float, float]:
    """(wall seconds of the first call, which compiles or warms up; seconds per call over
    ``repeats`` after one more warm-up call): the process's CPU time on the CPU, wall time
    with the device synchronised elsewhere."""
    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize(device)
    clock = time.thread_time if device.type == "cpu" else time.perf_counter
    start = time.perf_counter()
    step()
    sync()
    first = time.perf_counter() - start
    step()
    sync()
    start = clock()
    for _ in range(repeats):
        step()
    sync()
    return first, (clock() - start) / repeats


def bench_train(kind: str, batch_size: int = 128, repeats: int = 10, threads: int = 1,
                compile_step: bool = False, device: str = "cpu",
                network: dict[str, int] | None = None) -> dict:
    """Train-step speed of ``kind`` (a kind or a variant, ``actionflow[ipa=points]``) at
    ``batch_size`` on ``threads`` torch threads: ms per step, samples/s, FLOPs per sample,
    achieved GFLOP/s and its share of :func:`cpu_peak_gflops` (CPU only) and of the
    measured GEMM rate. ``compile_step``: the loss through ``torch.compile`` (its compile
    time reported apart as ``first_step_s``). ``network``: PolicyConfig fields in place of
    the thesis's sizes (e.g. a tiny network for tests)."""
    from kinbi.learn.train import make_optimizer

    check_count("--batch", batch_size, 1, MAX_BATCH)
    check_count("--repeats", repeats)
    check_count("--threads", threads, 1, max_threads())
    torch.set_num_threads(threads)
    dev = resolve_device(device)
    config = config_from_name(kind, **(network or {}))
    sizes = {"obs_dim": OBS_DIM, "action_dim": ACTION_DIM, "poses": POSES,
             "features": FEATURES}
    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    policy = build_policy(config, sizes).to(dev)
    opt = make_optimizer(policy, 1e-4, dev)
    batch = {k: v.to(dev) for k, v in _batch(config.kind, config, batch_size, g).items()}
    flops = step_flops(policy, batch, g)
    loss_of = torch.compile(policy.training_loss) if compile_step else policy.training_loss
    cpu = dev.type == "cpu"

    def step() -> None:
        loss = loss_of(policy.training_inputs(batch, g))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    first, seconds = time_step(step, repeats, dev)
    achieved = flops / seconds / 1e9
    peak = cpu_peak_gflops() if cpu else {"peak_gflops": None}
    gemm = gemm_gflops() if cpu else None
    return {"policy": kind, "batch": batch_size, "threads": threads, "device": str(dev),
            "compiled": compile_step, "step_ms": seconds * 1e3,
            "samples_per_s": batch_size / seconds, "steps_per_s": 1.0 / seconds,
            "first_step_s": first, "flops_per_step": flops,
            "mflop_per_sample": flops / batch_size / 1e6, "achieved_gflops": achieved,
            "peak": peak,
            "peak_share": achieved / peak["peak_gflops"] if peak["peak_gflops"] else None,
            "gemm_gflops": gemm, "gemm_share": achieved / gemm if gemm else None,
            "parameters": sum(p.numel() for p in policy.parameters()),
            "clock": "thread_time" if cpu else "wall"}


def bench_seeds(kind: str, seeds: int = 3, batch_size: int = 128, repeats: int = 5,
                compile_step: bool = False, device: str = "cpu",
                network: dict[str, int] | None = None) -> dict:
    """The several-seeds step (:mod:`kinbi.learn.multiseed`: ``seeds`` stacked copies of
    ``kind``, one vmapped gradient, one fused AdamW) against the single-seed step timed in
    the same call: aggregate samples/s of each and their ratio (``speedup``: > 1 when
    training the seeds together beats training them one after the other)."""
    from kinbi.learn.multiseed import MAX_SEEDS, stacked_step

    check_count("--seeds", seeds, 1, MAX_SEEDS)
    single = bench_train(kind, batch_size, repeats, 1, compile_step, device, network)
    dev = resolve_device(device)
    config = config_from_name(kind, **(network or {}))
    sizes = {"obs_dim": OBS_DIM, "action_dim": ACTION_DIM, "poses": POSES,
             "features": FEATURES}
    policies = []
    for s in range(seeds):
        torch.manual_seed(s)
        policies.append(build_policy(config, sizes).to(dev))
    params, step_fn = stacked_step(policies, compile_step)
    opt = torch.optim.AdamW(list(params.values()), lr=1e-4, fused=dev.type in ("cpu", "cuda")
                            or None)
    g = torch.Generator().manual_seed(0)
    batches = [{k: v.to(dev) for k, v in _batch(config.kind, config, batch_size, g).items()}
               for _ in range(seeds)]

    def step() -> None:
        inputs = [policies[0].training_inputs(b, g) for b in batches]
        grads, _ = step_fn(params, {k: torch.stack([i[k] for i in inputs]) for k in inputs[0]})
        for n, leaf in params.items():
            leaf.grad = grads[n]
        opt.step()

    first, seconds = time_step(step, repeats, dev)
    together = seeds * batch_size / seconds
    return {"policy": kind, "seeds": seeds, "batch": batch_size, "device": str(dev),
            "compiled": compile_step, "step_ms": seconds * 1e3, "first_step_s": first,
            "samples_per_s": together, "single_step_ms": single["step_ms"],
            "single_samples_per_s": single["samples_per_s"],
            "speedup": together / single["samples_per_s"]}
