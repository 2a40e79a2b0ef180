"""``kinbi bench``: control, task, collection, policy and rollout speed."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kinbi.bench.control import ControlBenchConfig
from kinbi.cli.base import write_json
from kinbi.cli.flags import build, flags_of
from kinbi.errors import ConfigError, KinbiError, UnknownNameError

CONTROL_FLAGS: Any = flags_of(  # Any to mypy: its fields are made at run time
    ControlBenchConfig, exclude=("warmup",),
    help={"backend": "osc or ik", "solver": "QP solver of the ik backend: daqp or osqp",
          "dynamics_period": "osc: substeps between exact re-evaluations of the law (1: "
                             "textbook OSC)"})
"""ControlBenchConfig's flags (its warm-up stays the benchmark's)."""


@dataclass(frozen=True)
class BenchControl(CONTROL_FLAGS):
    """Bimanual control steps per second (two arms, a table, 25 substeps per step)."""

    json: Path | None = None
    overwrite: bool = False
    """replace existing output files (atomically) instead of refusing them"""

    def run(self) -> int:
        from kinbi.bench.control import bench_control
        from kinbi.ik.diffik import SOLVERS
        from kinbi.ik.tracker import BACKENDS
        from kinbi.robots.spec import get_arm

        if self.backend not in BACKENDS:
            raise UnknownNameError("tracker backend", self.backend, BACKENDS)
        if self.solver not in SOLVERS:
            raise UnknownNameError("QP solver", self.solver, SOLVERS)
        get_arm(self.arm)
        if self.steps < 1 or self.dynamics_period < 1:
            raise KinbiError("--steps and --dynamics-period must be >= 1")
        result = bench_control(build(self, ControlBenchConfig))
        label = self.backend + (f" ({self.solver})" if self.backend == "ik" else "")
        sub = result["per_substep_us"]
        err = result["tracking_error"]
        print(f"{self.arm} x2, {label}: {result['steps_per_second']:.0f} control steps/s "
              f"({result['real_time_factor']:.1f}x real time)")
        print(f"  per substep: controller {sub['controller']:.1f} us, "
              f"physics {sub['physics']:.1f} us; per step: targets "
              f"{result['per_step_us']['set_targets']:.0f} us")
        print(f"  tracking a moving figure eight: {err['position_mean_mm']:.2f} mm, "
              f"{err['rotation_mean_deg']:.2f} deg mean lag")
        write_json(self.json, result)
        return 0


@dataclass(frozen=True)
class BenchTasks:
    """Env steps/s (observations included) and expert episodes per minute, per task."""

    task: str | None = None
    """one task (default: all)"""
    backend: str = "osc"
    env_steps: int = 300
    episodes: int = 5
    json: Path | None = None
    overwrite: bool = False
    """replace existing output files (atomically) instead of refusing them"""

    def run(self) -> int:
        from kinbi.bench.tasks import bench_task
        from kinbi.tasks import list_tasks

        names = list_tasks() if self.task is None else [self.task]
        for name in names:
            if name not in list_tasks():
                raise UnknownNameError("task", name, list_tasks())
        results = {}
        for name in names:
            r = bench_task(name, backend=self.backend, env_steps=self.env_steps,
                           episodes=self.episodes)
            results[name] = r
            print(f"{name:14s} {r['env_steps_per_second']:6.0f} env steps/s  "
                  f"{r['episodes_per_minute']:6.1f} expert episodes/min  "
                  f"(expert success {r['expert_success']:.0%})")
        write_json(self.json, results)
        return 0


@dataclass(frozen=True)
class BenchCollect:
    """Collection speed (episodes/min) and peak memory for 1..W workers."""

    task: str = "lift"
    episodes: int = 40
    workers: tuple[int, ...] = (1, 2)
    backend: str = "osc"
    executor: str = "local"
    """local (process pools) or ray (Ray tasks; Ray's start-up is timed apart)"""
    ray_address: str | None = None
    """Ray cluster: HOST:PORT of its head, or auto (default: a private Ray on 127.0.0.1)"""
    json: Path | None = None
    overwrite: bool = False
    """replace existing output files (atomically) instead of refusing them"""

    def run(self) -> int:
        from kinbi.bench.collect import bench_collect
        from kinbi.bench.executors import ray_started

        results = []
        with ray_started(self.executor, max(self.workers), self.ray_address) as startup:
            if self.executor == "ray":
                print(f"ray started in {startup:.1f} s (not in the rows)")
            for w in self.workers:
                r = bench_collect(self.task, self.episodes, w, backend=self.backend,
                                  executor=self.executor, ray_address=self.ray_address)
                r["startup_s"] = startup
                results.append(r)
                print(f"{self.task} ({self.backend}, {self.executor}) {w} worker(s): "
                      f"{r['episodes']} episodes in {r['seconds']:.1f} s = "
                      f"{r['episodes_per_minute']:.1f} episodes/min, peak RSS "
                      f"{r['peak_rss_parent_mb']:.0f} MB writer + "
                      f"{r['peak_rss_worker_mb']:.0f} MB per worker, file "
                      f"{r['file_mb']:.1f} MB, {r['overhead_ms_per_task']:.2f} ms overhead "
                      "per task")
        if len(results) > 1:
            base = results[0]["episodes_per_minute"]
            for r in results[1:]:
                print(f"  speed-up {r['workers']} vs {results[0]['workers']} worker(s): "
                      f"{r['episodes_per_minute'] / base:.2f}x")
        write_json(self.json, {"runs": results})
        return 0


@dataclass(frozen=True)
class BenchPolicy:
    """Train-step time (batch 128) and chunk latency (batch 1) per policy vs a bare encoder."""

    policies: tuple[str, ...] = ("dp", "fm", "actionflow", "actionflow[ipa=points]", "noipa")
    """kinds, or variants as the studies name them (actionflow[ipa=points])"""
    repeats: int = 5
    threads: int = 1
    """torch threads (ActionFlow's C sampler: the same, at most 2)"""
    compile: bool = False
    """time chunks with the sampler compiled by torch.compile (actionflow, noipa; only where
    their C sampler cannot be built)"""
    device: str = "cpu"
    """auto, cpu, cuda, cuda:N or mps"""
    train_batch: int = 128
    """batch of the timed train steps"""
    chunk_batch: int = 1
    """observation windows per timed chunk"""
    json: Path | None = None
    overwrite: bool = False
    """replace existing output files (atomically) instead of refusing them"""

    def run(self) -> int:
        from kinbi.bench.policy import bench_policies

        results = bench_policies(self.policies, repeats=self.repeats, threads=self.threads,
                                 compile_sampler=self.compile, device=self.device,
                                 train_batch=self.train_batch, chunk_batch=self.chunk_batch)
        for kind, r in results.items():
            ratio = r["train_step_ms"] / r["bare_train_step_ms"]
            print(f"{kind:22s} train step {r['train_step_ms']:7.1f} ms (bare "
                  f"{r['bare_train_step_ms']:6.1f} ms, {ratio:.2f}x)  chunk "
                  f"{r['chunk_latency_ms']:6.1f} ms (bare {r['bare_chunk_latency_ms']:6.1f} ms"
                  f"; first chunk {r['first_chunk_s']:.1f} s)")
        write_json(self.json, results)
        return 0


@dataclass(frozen=True)
class BenchTrain:
    """Training speed per policy: samples/s, FLOPs per sample, share of the fp32 peak."""

    policies: tuple[str, ...] = ("dp", "fm", "actionflow", "noipa")
    """kinds, or variants as the studies name them (actionflow[ipa=points])"""
    batch: tuple[int, ...] = (128,)
    """train batches to time"""
    repeats: int = 10
    threads: int = 1
    compile: bool = False
    """also time each step with the loss compiled by torch.compile"""
    seeds: int = 1
    """also time this many seeds trained together (kinbi train --seeds) against one"""
    device: str = "cpu"
    """auto, cpu, cuda, cuda:N or mps"""
    json: Path | None = None
    overwrite: bool = False
    """replace existing output files (atomically) instead of refusing them"""

    def run(self) -> int:
        from kinbi.bench.train import bench_seeds, bench_train
        from kinbi.learn.policies.base import config_from_name

        for kind in self.policies:  # every name checked before the first is timed
            config_from_name(kind)
        results = []
        for kind in self.policies:
            for batch in self.batch:
                for compiled in (False, True) if self.compile else (False,):
                    r = bench_train(kind, batch, self.repeats, self.threads, compiled,
                                    self.device)
                    results.append(r)
                    share = "" if r["peak_share"] is None else \
                        f", {100 * r['peak_share']:.0f} % of peak"
                    print(f"{kind:22s} batch {batch:4d}{' compiled' if compiled else ''}: "
                          f"{r['step_ms']:7.1f} ms/step, {r['samples_per_s']:7.0f} samples/s, "
                          f"{r['mflop_per_sample']:.1f} MFLOP/sample, "
                          f"{r['achieved_gflops']:.1f} GFLOP/s{share}", flush=True)
        together = []
        for kind in self.policies if self.seeds > 1 else ():
            for batch in self.batch:
                for compiled in (False, True) if self.compile else (False,):
                    r = bench_seeds(kind, self.seeds, batch, self.repeats, compiled,
                                    self.device)
                    together.append(r)
                    print(f"{kind:22s} batch {batch:4d}{' compiled' if compiled else ''}, "
                          f"{self.seeds} seeds together: {r['samples_per_s']:7.0f} samples/s "
                          f"against {r['single_samples_per_s']:.0f} one after the other "
                          f"({r['speedup']:.2f}x)", flush=True)
        if results and results[0]["peak"].get("peak_gflops"):
            peak = results[0]["peak"]
            print(f"peak: {peak['clock_ghz']:.2f} GHz x {peak['flops_per_cycle']} FLOP/cycle "
                  f"({peak['isa']}) = {peak['peak_gflops']:.1f} GFLOP/s per core; measured "
                  f"GEMM {results[0]['gemm_gflops']:.1f} GFLOP/s")
        write_json(self.json, {"runs": results, "seeds_together": together})
        return 0


@dataclass(frozen=True)
class BenchEval:
    """Batched rollouts: episodes/min, policy and simulation ms per control step per batch."""

    policy: tuple[str, ...] = ("fm",)
    """dp, fm, actionflow, noipa (random weights, the real shapes, lift observations)"""
    episodes: int = 100
    batch: tuple[int, ...] = (1, 8, 32, 100)
    """lockstep batch sizes to time (the first is the speed-up's reference)"""
    device: str = "cpu"
    """auto, cpu, cuda, cuda:N or mps"""
    horizon: int = 100
    """control steps per episode (random weights never succeed: every episode runs all)"""
    workers: tuple[int, ...] = (1,)
    """worker counts to time (several: the speed-up against the first)"""
    executor: str = "local"
    """local (process pools) or ray (Ray tasks; Ray's start-up is timed apart)"""
    ray_address: str | None = None
    """Ray cluster: HOST:PORT of its head, or auto (default: a private Ray on 127.0.0.1)"""
    json: Path | None = None
    overwrite: bool = False
    """replace existing output files (atomically) instead of refusing them"""

    def run(self) -> int:
        from kinbi.bench.rollouts import bench_eval
        from kinbi.learn.devices import resolve_device
        from kinbi.learn.policies.registry import policy_kind

        resolve_device(self.device)
        for kind in self.policy:
            policy_kind(kind)  # UnknownNameError lists the registered kinds
        if self.episodes < 1 or self.horizon < 1 or not self.batch or min(self.batch) < 1:
            raise ConfigError("episodes, horizon and every batch must be >= 1")
        from kinbi.bench.executors import ray_started

        results = {}
        with ray_started(self.executor, max(self.workers), self.ray_address) as startup:
            if self.executor == "ray":
                print(f"ray started in {startup:.1f} s (not in the rows)")
            for kind in self.policy:
                def say(row, kind=kind):
                    print(f"{kind:11s} {row['workers']} worker(s) batch {row['batch']:4d}: "
                          f"{row['episodes_per_minute']:7.1f} episodes/min, policy "
                          f"{row['policy_ms_per_step']:6.2f} ms + sim "
                          f"{row['sim_ms_per_step']:5.2f} ms per control step "
                          f"({row['sampler']}, {row['device']}, {row['shards']} shards on "
                          f"{self.executor})", flush=True)
                by_workers = [bench_eval(kind, self.episodes, self.batch, device=self.device,
                                         horizon=self.horizon, workers=w, say=say,
                                         executor=self.executor, ray_address=self.ray_address)
                              for w in self.workers]
                for r in by_workers:
                    runs = r["runs"]
                    print(f"{kind:11s} {r['workers']} worker(s): speed-up batch "
                          f"{runs[-1]['batch']} vs {runs[0]['batch']}: "
                          f"{runs[-1]['speedup']:.2f}x; {r['overhead_ms_per_task']:.2f} ms "
                          "overhead per task")
                for r in by_workers[1:]:
                    ratio = (r["runs"][-1]["episodes_per_minute"]
                             / by_workers[0]["runs"][-1]["episodes_per_minute"])
                    r["speedup_vs_first_workers"] = ratio
                    print(f"{kind:11s} speed-up {r['workers']} vs {by_workers[0]['workers']} "
                          f"worker(s) at batch {r['runs'][-1]['batch']}: {ratio:.2f}x")
                results[kind] = by_workers[0] if len(by_workers) == 1 else \
                    {"policy": kind, "by_workers": by_workers, "startup_s": startup}
        write_json(self.json, results)
        return 0
