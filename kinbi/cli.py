"""The ``kinbi`` command.

    kinbi robots list
    kinbi robots check NAME | --urdf PATH --ee FRAME   [--json FILE]
    kinbi bench control [--backend osc|ik] [--arm NAME] [--solver daqp|osqp] [--json FILE]
    kinbi bench tasks [--task NAME] [--json FILE]
    kinbi bench collect [--task NAME] [--episodes N] [--workers 1 2] [--executor local|ray]
                        [--json FILE]
    kinbi expert --task NAME --episodes N --seed S [--backend osc|ik] [--json FILE]
    kinbi collect --task NAME --episodes N --out FILE [--workers W] [--seed S]
                  [--backend osc|ik] [--arm panda|z1] [--executor local|ray]
                  [--ray-address ADDR]
    kinbi dataset info FILE [--json OUT]
    kinbi dataset verify FILE
    kinbi dataset extract FILE --out NEW --view poses|images
    kinbi dataset export FILE --format lerobot --out DIR [--images]
    kinbi dataset import DIR --task NAME --out FILE
    kinbi train --dataset FILE --policy dp|fm|actionflow|noipa [--epochs E] [--out DIR]
    kinbi eval --checkpoint DIR --episodes N [--task T] [--transform "x y z yaw"]
               [--video FILE.mp4] [--executor local|ray] [--ray-address ADDR]
    kinbi experiment sanity|sample_efficiency|invariance --preset ci|cpu|thesis [--out DIR]
                     [--workers W] [--transform "x y z yaw_deg" ...]
                     [--executor local|ray] [--ray-address ADDR]
                     [--tasks T ...] [--policies P ...]
    kinbi view --task NAME [--expert | --checkpoint DIR | --dataset FILE | --teleop]
               [--seed S] [--host 127.0.0.1] [--port 8080] [--screenshot PNG]

User errors (unknown names, bad files, impossible settings) print one line on stderr and exit
with status 2; a failed check exits with status 1.
"""

from __future__ import annotations

import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import tyro

from kinbi.errors import ConfigError, KinbiError, UnknownNameError
from kinbi.outputs import OutputError, check_output, check_writable_dir, write_json_atomic
from kinbi.scripts import run_script  # noqa: F401 (kinbi.cli.run_script: the demos' entry point)

EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
"""128 + SIGINT, as a shell reports Ctrl-C."""
EXIT_TERMINATED = 143
"""128 + SIGTERM."""


def _write_json(path: Path | None, payload: dict) -> None:
    if path is not None:
        write_json_atomic(path, payload)  # an existing file is never left half-written


FILE_OUTPUT_FIELDS = ("json", "video", "stats", "screenshot")
"""Fields that name a file a command writes; checked before the command does any work."""


def check_outputs(command) -> None:
    """Every output of ``command`` writable before it runs (:func:`kinbi.outputs.check_output`):
    its file outputs (:data:`FILE_OUTPUT_FIELDS` and the class's ``FILE_OUTPUTS``) absent
    unless ``--overwrite``; a resumable output (``RESUMABLE``: (field, is a directory), a
    dataset or run that the same command continues) of the right kind, in a writable
    directory."""
    overwrite = bool(getattr(command, "overwrite", False))
    for name in (*FILE_OUTPUT_FIELDS, *getattr(type(command), "FILE_OUTPUTS", ())):
        check_output(getattr(command, name, None), overwrite, f"--{name.replace('_', '-')}")
    for name, is_dir in getattr(type(command), "RESUMABLE", ()):
        path = getattr(command, name, None)
        if path is None:
            continue
        path = Path(path)
        if path.exists() and path.is_dir() != is_dir:
            kind = "a directory" if path.is_dir() else "a file"
            raise OutputError(f"{path}: --{name} exists and is {kind}; choose another path")
        check_writable_dir(path.parent)


MAX_COUNT = 10_000_000
"""Upper bound of episode, epoch and repeat counts (far beyond any study; catches typos
such as 1e20 before a run that would never end)."""
WORKER_MEMORY_MB = 200
"""Resident memory of one collection / evaluation worker (measured: about 170 MB)."""


MAX_RAY_WORKERS = 100_000
"""Upper bound of ``--workers`` with ``--executor ray`` (shards running at once on a
cluster)."""


def max_workers() -> int:
    """Worker processes this machine can hold: 4 per core, and no more than the available
    memory allows at :data:`WORKER_MEMORY_MB` each."""
    import os

    cores = os.cpu_count() or 1
    try:
        with open("/proc/meminfo") as f:
            avail = next(int(line.split()[1]) for line in f if line.startswith("MemAvailable"))
        by_memory = max(1, avail // 1024 // WORKER_MEMORY_MB)
    except (OSError, StopIteration, ValueError):
        by_memory = 4 * cores
    return int(min(4 * cores, by_memory))


def check_arguments(command) -> None:
    """Ranges of the arguments every command shares by name, before it does any work:
    seeds in [0, 2**63), counts in [1, MAX_COUNT], workers in [1, :func:`max_workers`]
    (with ``--executor ray``: [1, :data:`MAX_RAY_WORKERS`], Ray installed),
    ports in [1, 65535], image sizes in [1, 4096] px."""
    def value(name):
        return getattr(command, name, None)

    seed = value("seed")
    if seed is not None and not 0 <= seed < 2**63:
        raise ConfigError(f"--seed must be in [0, 2**63), got {seed}")
    for name in ("episodes", "epochs", "repeats", "batch_size", "env_steps", "horizon"):
        n = value(name)
        if isinstance(n, int) and not 1 <= n <= MAX_COUNT:
            raise ConfigError(f"--{name.replace('_', '-')} must be in [1, {MAX_COUNT}], "
                              f"got {n}")
    workers = value("workers")
    on_ray = value("executor") == "ray"  # a cluster's size is not this machine's
    for w in workers if isinstance(workers, tuple) else (workers,):
        if isinstance(w, int) and on_ray and not 1 <= w <= MAX_RAY_WORKERS:
            raise ConfigError(f"--workers must be in [1, {MAX_RAY_WORKERS}] with --executor "
                              f"ray, got {w}")
        if isinstance(w, int) and not on_ray and not 1 <= w <= max_workers():
            raise ConfigError(f"--workers must be in [1, {max_workers()}] on this machine "
                              f"(cores and memory at ~{WORKER_MEMORY_MB} MB a worker), got {w}")
    if value("executor") is not None:
        from kinbi.exec import check_executor

        check_executor(value("executor"), value("ray_address"))
    port = value("port")
    if isinstance(port, int) and not 1 <= port <= 65535:
        raise ConfigError(f"--port must be in [1, 65535], got {port}")
    size = value("size")
    if isinstance(size, int) and not 1 <= size <= 4096:
        raise ConfigError(f"--size must be in [1, 4096] px, got {size}")


@dataclass(frozen=True)
class RobotsList:
    """List the registered arms."""

    def run(self) -> int:
        from kinbi.robots.gripper import get_gripper, list_grippers
        from kinbi.robots.spec import get_arm, list_arms

        for name in list_arms():
            spec = get_arm(name)
            mount = spec.gripper_mount
            where = (f"{mount.gripper.name} on {mount.flange}" if mount is not None
                     else f"tcp on {spec.ee_parent}")
            print(f"{name:8s} {len(spec.arm_joints)} joints, {where}: {spec.description}")
        for name in list_grippers():
            print(f"gripper {name}: {get_gripper(name).description} "
                  f"(mount on any arm: robots check --urdf PATH --ee FLANGE --gripper {name})")
        return 0


@dataclass(frozen=True)
class RobotsCheck:
    """Pinocchio-vs-MuJoCo parity: FK of every link, Jacobian vs finite differences, gravity."""

    name: tyro.conf.Positional[str | None] = None
    """registered arm name (or use --urdf and --ee)"""
    urdf: Path | None = None
    """any URDF (example-robot-data meshes are resolved)"""
    ee: str | None = None
    """end-effector frame of --urdf (with --gripper: the flange link the gripper is bolted
    to)"""
    gripper: str | None = None
    """mount this registered gripper (e.g. panda_hand) on --ee of --urdf"""
    all: bool = False
    """check every registered arm (composites with mounted grippers included)"""
    base_poses: int = 4
    configurations: int = 10
    seed: int = 0
    json: Path | None = None
    overwrite: bool = False
    """replace existing output files (atomically) instead of refusing them"""

    def run(self) -> int:
        from kinbi.robots.gripper import get_gripper
        from kinbi.robots.loader import spec_from_urdf
        from kinbi.robots.spec import get_arm, list_arms

        if self.all:
            if self.name is not None or self.urdf is not None:
                raise KinbiError("--all checks every registered arm; drop NAME / --urdf")
        elif (self.name is None) == (self.urdf is None):
            raise KinbiError("give either a registered arm NAME or --urdf PATH --ee FRAME "
                             "(or --all)")
        if self.gripper is not None and self.urdf is None:
            raise KinbiError("--gripper goes with --urdf PATH --ee FLANGE")
        if self.base_poses < 1 or self.configurations < 1:
            raise KinbiError("--base-poses and --configurations must be >= 1")
        if self.urdf is not None:
            if self.ee is None:
                raise KinbiError("--urdf needs --ee FRAME (the end-effector frame)")
            spec = spec_from_urdf(self.urdf, self.ee)
            if self.gripper is not None:
                spec = spec.with_gripper(get_gripper(self.gripper))
            specs = [spec]
        else:
            specs = [get_arm(n) for n in (list_arms() if self.all else [self.name])]
        reports = []
        for spec in specs:
            reports.append(self._check(spec))
        ok = all(r.ok for r in reports)
        _write_json(self.json, reports[0].to_dict() if len(reports) == 1 else
                    {"ok": bool(ok), "arms": [r.to_dict() for r in reports]})
        return 0 if ok else EXIT_FAILED

    def _check(self, spec):
        from kinbi.robots.check import FK_TOL, GRAVITY_TOL, JACOBIAN_TOL, check_arm

        report = check_arm(spec, self.base_poses, self.configurations, self.seed)
        n = report.base_poses * report.configurations
        print(f"{spec.name}: {n} configurations x {report.links} links, random base poses")
        print(f"  FK (every link) max error      {report.fk_error:.2e}  (tol {FK_TOL:.0e})")
        print(f"  Jacobian vs finite differences {report.jacobian_fd_error:.2e}  "
              f"(tol {JACOBIAN_TOL:.0e})")
        print(f"  Jacobian Pinocchio vs MuJoCo   {report.jacobian_mujoco_error:.2e}")
        print(f"  gravity torque vs qfrc_bias    {report.gravity_error:.2e}  "
              f"(tol {GRAVITY_TOL:.0e})")
        print(f"  mass matrix vs mj_fullM        {report.mass_matrix_error:.2e}")
        print("  OK" if report.ok else "  FAILED")
        return report


@dataclass(frozen=True)
class BenchControl:
    """Bimanual control steps per second (two arms, a table, 25 substeps per step)."""

    backend: str = "osc"
    """osc or ik"""
    arm: str = "panda"
    solver: str = "daqp"
    """QP solver of the ik backend: daqp or osqp"""
    dynamics_period: int = 25
    """osc: substeps between exact re-evaluations of the law (1: textbook OSC)"""
    steps: int = 400
    json: Path | None = None
    overwrite: bool = False
    """replace existing output files (atomically) instead of refusing them"""

    def run(self) -> int:
        from kinbi.bench.control import ControlBenchConfig, bench_control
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
        result = bench_control(ControlBenchConfig(
            arm=self.arm, backend=self.backend, solver=self.solver, steps=self.steps,
            dynamics_period=self.dynamics_period))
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
        _write_json(self.json, result)
        return 0


@dataclass(frozen=True)
class Expert:
    """Run a task's waypoint expert on seeded episodes; report success and speed."""

    task: str
    episodes: int = 10
    seed: int = 0
    backend: str = "osc"
    arm: str = "panda"
    json: Path | None = None
    overwrite: bool = False
    """replace existing output files (atomically) instead of refusing them"""

    def run(self) -> int:
        from kinbi.tasks import list_tasks
        from kinbi.tasks.run_expert import run_expert

        if self.task not in list_tasks():
            raise UnknownNameError("task", self.task, list_tasks())
        if self.episodes < 1:
            raise KinbiError("--episodes must be >= 1")
        r = run_expert(self.task, self.episodes, self.seed, self.backend, self.arm)
        print(f"{self.task} ({self.backend}): success {r['success_rate']:.2%} of "
              f"{r['episodes']} episodes, mean length {r['mean_length']:.1f} steps, "
              f"{r['seconds_per_episode']:.2f} s/episode")
        for reason, count in r["failure_reasons"].items():
            print(f"  {count} x {reason}")
        if r["mujoco_warnings"]:
            print(f"  MuJoCo warnings: {r['mujoco_warnings']}")
        _write_json(self.json, r)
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
            r = bench_task(name, self.backend, self.env_steps, self.episodes)
            results[name] = r
            print(f"{name:14s} {r['env_steps_per_second']:6.0f} env steps/s  "
                  f"{r['episodes_per_minute']:6.1f} expert episodes/min  "
                  f"(expert success {r['expert_success']:.0%})")
        _write_json(self.json, results)
        return 0


@dataclass(frozen=True)
class Collect:
    """Collect expert demonstrations into an HDF5 dataset (crash-safe, resumable)."""

    task: str
    episodes: int
    """successful demonstrations the file holds at the end"""
    out: Path
    workers: int = 1
    seed: int = 0
    """first episode seed (seeds S, S+1, ...; failed seeds are skipped)"""
    backend: str = "osc"
    arm: str = "panda"
    executor: str = "local"
    """where the episodes run: local (a pool of --workers processes) or ray (--workers Ray
    tasks at once); this process alone writes the file either way"""
    ray_address: str | None = None
    """Ray cluster: HOST:PORT of its head, or auto (the cluster this machine joined with
    ray start); default: a private Ray on this machine, on 127.0.0.1 only"""
    quiet: bool = False
    RESUMABLE = (("out", False),)

    def run(self) -> int:
        from kinbi.data.collect import CollectConfig, collect

        config = CollectConfig(self.task, self.episodes, self.out, self.workers, self.seed,
                               self.backend, self.arm, self.executor, self.ray_address)
        try:
            r = collect(config, progress=not self.quiet)
        except KeyboardInterrupt as exc:
            print(f"kinbi: interrupted: {self.out} keeps every finished episode; run the same "
                  "command again to continue", file=sys.stderr)
            return EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED
        for part in r.damaged:
            print(f"{self.out}: damaged part {part} skipped; its seed ran again",
                  file=sys.stderr)
        if r.retried:
            print(f"{self.out}: {r.retried} episode(s) ran again after their worker died",
                  file=sys.stderr)
        print(f"{self.out}: {r.kept} demonstrations ({r.failures} failed of {r.tried} "
              f"tried), {r.new_episodes} new in {r.seconds:.1f} s "
              f"({r.episodes_per_minute:.1f} episodes/min)")
        return 0


@dataclass(frozen=True)
class DatasetInfo:
    """Episodes, steps, failures, keys and env args of a dataset."""

    file: tyro.conf.Positional[Path]
    json: Path | None = None
    overwrite: bool = False
    """replace existing output files (atomically) instead of refusing them"""

    def run(self) -> int:
        from kinbi.data.replay import info

        r = info(self.file)
        a = r["env_args"]
        print(f"{r['file']}: task {a['task']} ({a['backend']}, {a['arm']}), "
              f"{r['episodes']} episodes, {r['steps']} steps (mean {r['mean_length']:.1f}), "
              f"{r['failures']} failed of {r['tried']} tried")
        print(f"  kinbi {a['kinbi_version']}, MuJoCo {a['mujoco_version']}; masks "
              + ", ".join(f"{k} {n}" for k, n in r["masks"].items()))
        print(f"  per demo: {', '.join(r['datasets'])}; obs: {', '.join(r['obs_keys'])}")
        for reason, count in r["failure_reasons"].items():
            print(f"  {count} x {reason}")
        _write_json(self.json, r)
        return 0


@dataclass(frozen=True)
class DatasetVerify:
    """Replay every stored state and action; fail on any mismatch above 1e-12."""

    file: tyro.conf.Positional[Path]

    def run(self) -> int:
        from kinbi.data.replay import TOLERANCE, verify

        checks = verify(self.file)
        bad = [c for c in checks if not c.ok()]
        for c in bad:
            if max(c.obs_error, c.state_error) > TOLERANCE:
                print(f"{self.file}: {c.name}: observation error {c.obs_error:.3g}, state "
                      f"error {c.state_error:.3g} (tolerance {TOLERANCE:g})")
            for problem in c.problems:
                print(f"{self.file}: {c.name}: {problem}")
        demos = [c for c in checks if c.name != "file"]
        steps = sum(c.steps for c in demos)
        worst = max((max(c.obs_error, c.state_error) for c in demos), default=0.0)
        print(f"{self.file}: {sum(c.ok() for c in demos)} of {len(demos)} demos replay "
              f"exactly ({steps} steps, largest difference {worst:.3g})"
              + ("; the file's index disagrees with its demos" if any(
                  c.name == "file" for c in bad) else ""))
        return EXIT_FAILED if bad else 0


@dataclass(frozen=True)
class DatasetExtract:
    """Compute another observation set (poses or images) from stored states into a new file."""

    file: tyro.conf.Positional[Path]
    out: Path
    view: str = "poses"
    """poses (per-step SE(3) of every observed pose) or images (offscreen RGB)"""
    camera: str = "overview"
    size: int = 84
    """image height and width [px]"""
    overwrite: bool = False
    """replace an existing --out (atomically, after the new file is complete)"""
    FILE_OUTPUTS = ("out",)

    def run(self) -> int:
        from kinbi.data.extract import extract

        n = extract(self.file, self.out, self.view, self.camera, self.size,
                    overwrite=self.overwrite)
        print(f"{self.out}: {n} demos with the {self.view} view")
        return 0


@dataclass(frozen=True)
class DatasetExport:
    """Write a dataset as a LeRobotDataset v3.0 directory (parquet, mp4 with --images)."""

    file: tyro.conf.Positional[Path]
    out: Path
    """the new dataset directory"""
    format: str = "lerobot"
    """lerobot (LeRobotDataset v3.0)"""
    images: bool = False
    """also videos: the file's obs/<camera>_image frames, else rendered from its states"""
    camera: str = "overview"
    size: int = 84
    """rendered image height and width [px]"""
    data_file_size_mb: float = 100.0
    """start the next parquet file beyond this size [MB]"""
    video_file_size_mb: float = 200.0
    """start the next mp4 file beyond this size [MB]"""
    overwrite: bool = False
    """replace an existing --out directory (once the new one is complete)"""

    def run(self) -> int:
        from kinbi.data.lerobot import export

        r = export(self.file, self.out, self.format, self.images, self.camera, self.size,
                   self.overwrite, self.data_file_size_mb, self.video_file_size_mb)
        print(f"{r.out}: LeRobot v3.0, {r.episodes} episodes, {r.frames} frames in "
              f"{r.data_files} data file(s)"
              + (f", {r.video_files} video file(s)" if r.video_files else "")
              + f" ({r.seconds:.1f} s)")
        return 0


@dataclass(frozen=True)
class DatasetImport:
    """Read a LeRobot v3.0 export of kinbi data back into a kinbi dataset (no states)."""

    directory: tyro.conf.Positional[Path]
    task: str
    out: Path
    backend: str = "osc"
    """recorded in env_args when the export has no meta/kinbi.json"""
    arm: str = "panda"
    """recorded in env_args when the export has no meta/kinbi.json"""
    overwrite: bool = False
    """replace an existing --out (atomically, after the new file is complete)"""
    FILE_OUTPUTS = ("out",)

    def run(self) -> int:
        from kinbi.data.lerobot_import import import_lerobot

        r = import_lerobot(self.directory, self.task, self.out, self.overwrite, self.backend,
                           self.arm)
        print(f"{r.out}: {r.episodes} demos, {r.frames} steps from {self.directory} "
              "(no states: trains vector policies, cannot be replayed)")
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
                r = bench_collect(self.task, self.episodes, w, self.backend, self.executor,
                                  self.ray_address)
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
        _write_json(self.json, {"runs": results})
        return 0


@dataclass(frozen=True)
class Train:
    """Train a policy (dp, fm, actionflow, noipa) on a dataset; resumable.

    Data-parallel on several processes with the same arguments:
    ``torchrun --nproc-per-node N -m kinbi.cli train ...`` (--batch-size is the global batch).
    """

    dataset: Path
    policy: str = "fm"
    out: Path | None = None
    """checkpoint directory (default: runs/<policy>-<dataset name>)"""
    epochs: int = 100
    batch_size: int = 128
    lr: float = 1e-4
    seed: int = 0
    demos: int | None = None
    obs_horizon: int = 4
    pred_horizon: int = 8
    action_horizon: int = 1
    eval_every: int = 0
    eval_episodes: int = 10
    ipa: str = "thesis"
    """actionflow's attention: thesis (section 8.4.4) or points (AlphaFold2's point IPA)"""
    noise: str = "tcp"
    """actionflow / noipa flow prior: tcp (around each TCP: equivariant) or thesis
    (RANDN(R³, SO(3)): N(0, I) m in the world, uniform rotations)"""
    device: str = "auto"
    """auto (CUDA when available, else CPU), cpu, cuda, cuda:N or mps"""
    precision: str = "fp32"
    """fp32, or bf16 (bfloat16 autocast, float32 master weights)"""
    allow_other_dataset: bool = False
    """resume a run although the dataset's content changed since it began"""
    quiet: bool = False
    RESUMABLE = (("out", True),)

    def run(self) -> int:
        from kinbi.learn.policies.base import PolicyConfig
        from kinbi.learn.train import TrainConfig, train

        pc = PolicyConfig(kind=self.policy, obs_horizon=self.obs_horizon,
                          pred_horizon=self.pred_horizon, action_horizon=self.action_horizon,
                          ipa=self.ipa, noise=self.noise)
        out = self.out or Path("runs") / f"{self.policy}-{self.dataset.stem}"
        r = train(TrainConfig(self.dataset, out, pc, self.epochs, self.batch_size, self.lr,
                              demos=self.demos, seed=self.seed, eval_every=self.eval_every,
                              eval_episodes=self.eval_episodes, device=self.device,
                              precision=self.precision), progress=not self.quiet,
                  allow_other_dataset=self.allow_other_dataset)
        if r["rank"] != 0:  # under torchrun: rank 0 reports
            return 0
        print(f"{out}: {r['steps']} steps, final loss {r['final_loss']:.4f}"
              + (f", best eval {r['best']['success_rate']:.2f} at epoch {r['best']['epoch']}"
                 if r["best"]["epoch"] else ""))
        return 0


@dataclass(frozen=True)
class Eval:
    """Roll out a checkpoint: success rate with a Wilson 95 % interval."""

    checkpoint: Path
    episodes: int = 50
    workers: int = 1
    seed: int = 0
    task: str | None = None
    """evaluate on another task (e.g. lift_rotated for a policy trained on lift)"""
    transform: str | None = None
    """global scene transform 'x y z yaw_deg'"""
    backend: str | None = None
    """tracker backend, osc or ik (default: the training data's)"""
    arm: str | None = None
    """arm type of the rig, e.g. ur5, or a mixed rig panda+ur5 (default: the training
    data's): actions are TCP poses, so a policy runs on any registered arm"""
    action_horizon: int | None = None
    """actions executed per predicted chunk, T_a (default: the checkpoint's)"""
    video: Path | None = None
    """record the first episode (seed --seed) as this mp4 (overview camera, 20 frames/s)"""
    video_size: tuple[int, int] = (640, 480)
    """video frame width and height [px]"""
    compile: bool = False
    """torch.compile the sampler step (actionflow, noipa) where their C sampler cannot be
    built: ~2x faster chunks than the trace, ~1 min compile"""
    native: bool = True
    """sample actionflow / noipa chunks with their C sampler where it can be built
    (--no-native: the torch sampler, e.g. to compare with runs made before it)"""
    batch: int | None = None
    """episodes run in lockstep per worker, one policy call per control step for all of
    them (default: all, up to 32); per-episode results do not depend on it"""
    device: str = "auto"
    """where the policy runs: auto (CUDA when available), cpu, cuda, cuda:N or mps"""
    horizon: int | None = None
    """episode length in control steps (default: the task's)"""
    pose_limits: str = "thesis"
    """actionflow / noipa targets per control step: thesis (moved into the delta action's
    ±5 cm / ±0.5 rad around the TCP) or none (as predicted)"""
    executor: str = "local"
    """where the rollouts run: local (--workers processes, one shard of seeds each) or ray
    (shards of at most --batch episodes as Ray tasks, --workers at once; the checkpoint on
    storage every node reads); the results are gathered here and do not depend on it"""
    ray_address: str | None = None
    """Ray cluster: HOST:PORT of its head, or auto (default: a private Ray on 127.0.0.1)"""
    json: Path | None = None
    overwrite: bool = False
    """replace existing output files (atomically) instead of refusing them"""

    def run(self) -> int:
        from kinbi.learn.evaluate import evaluate, parse_transform
        from kinbi.learn.inference import SamplerOptions

        r = evaluate(self.checkpoint, self.episodes, self.seed, self.task, self.backend,
                     parse_transform(self.transform), self.workers, self.action_horizon,
                     self.video, self.video_size,
                     SamplerOptions(native=self.native, compile=self.compile),
                     self.device, self.batch, self.horizon, self.pose_limits, self.arm,
                     self.executor, self.ray_address)
        lo, hi = r["ci95"]
        print(f"{self.checkpoint}: success {r['success_rate']:.2%} of {r['episodes']} "
              f"episodes (95 % CI {lo:.2f}-{hi:.2f}), {r['seconds']:.0f} s "
              f"({r['sampler']} sampler on {r['device']}, batch {r['batch']})"
              + (f"; video of seed {self.seed}: {self.video}" if self.video else ""))
        _write_json(self.json, r)
        return 0


@dataclass(frozen=True)
class Experiment:
    """Rerun a thesis study (sanity, sample_efficiency, invariance) or transfer: JSON + figure;
    cached."""

    name: tyro.conf.Positional[str]
    """sanity (9.1), sample_efficiency (9.2), invariance (9.3) or transfer (across arms and
    controllers)"""
    preset: str
    """ci (seconds), cpu (hours on 2 cores) or thesis (the thesis's protocol)"""
    out: Path | None = None
    """step cache and results (default runs/experiments/<preset>; studies share it)"""
    workers: int = 1
    """collection and evaluation processes, and models trained at once (one torch thread
    each)"""
    transform: tyro.conf.UseAppendAction[tuple[str, ...]] = ()
    """invariance: evaluate on global transform 'x y z yaw_deg' (repeatable; replaces the
    preset's extra transforms)"""
    tasks: tuple[str, ...] = ()
    """run only these tasks of the study (default: all; the rest can follow later, cached)"""
    policies: tuple[str, ...] = ()
    """run only these policies of the study (default: all)"""
    device: str = "cpu"
    """where models train and run (auto, cpu, cuda, cuda:N, mps); cpu and auto without a
    GPU share the cache, other devices get their own steps (other bits)"""
    executor: str = "local"
    """where the steps run: local (--workers processes) or ray (every collect, train and
    evaluate step a Ray task, --workers at once, a GPU per train step with --device cuda;
    --out on storage every node reads); the cache keys and results do not depend on it"""
    ray_address: str | None = None
    """Ray cluster: HOST:PORT of its head, or auto (default: a private Ray on 127.0.0.1)"""
    quiet: bool = False

    def run(self) -> int:
        from kinbi.experiments import run_study
        from kinbi.experiments.presets import check_preset
        from kinbi.experiments.studies import get_study

        get_study(self.name)
        check_preset(self.preset)
        out = self.out or Path("runs") / "experiments" / self.preset
        say = None if self.quiet else (lambda line: print(line, flush=True))
        try:
            r = run_study(self.name, self.preset, out, self.workers, self.transform, say,
                          self.tasks, self.policies, device=self.device,
                          executor=self.executor, ray_address=self.ray_address)
        except KeyboardInterrupt as exc:
            print(f"kinbi: interrupted: {out} keeps every finished step; run the same command "
                  "again to continue", file=sys.stderr)
            return EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED
        for row in r["results"]:
            ref = row["thesis"]
            lo, hi = row["wilson95"]
            print(f"  {row['policy']:10s} {row['task']:15s} K={row['demos']:<5d} "
                  f"{row['setup']:18s} {row['mean']:.2f} [{row['min']:.2f}-{row['max']:.2f}] "
                  f"({row['successes']}/{row['rollouts']}, 95 % CI {lo:.2f}-{hi:.2f})"
                  + (f"  thesis {ref['mean']:.2f}" if ref else ""))
        return 0


@dataclass(frozen=True)
class ExperimentReport:
    """The studies' tables (the thesis beside kinbi) from their JSONs; every cell measured."""

    results: tyro.conf.Positional[Path] = Path("docs/results")
    """a directory of study JSONs (a study's --out, or docs/results)"""
    preset: str = "cpu"
    doc: Path | None = None
    """rewrite the tables of this markdown file in place (between its kinbi-table markers)"""
    partial: bool = False
    """allow cells without a JSON (they read 'not run yet'); by default they are an error"""
    figures: Path | None = None
    """also draw every study's figure and its training-loss curves into this directory"""

    def run(self) -> int:
        import os

        from kinbi.experiments.presets import check_preset
        from kinbi.experiments.report import (
            missing_cells,
            tables_from,
            update_document,
            write_figures,
        )

        check_preset(self.preset)
        if not self.results.is_dir():
            raise ConfigError(f"{self.results}: not a directory of study JSONs")
        tables = tables_from(self.results, self.preset)
        missing = {name: missing_cells(t) for name, t in tables.items() if missing_cells(t)}
        if missing and not self.partial:
            raise KinbiError(f"{self.results}: cells without a JSON: " + ", ".join(
                f"{name} {n}" for name, n in missing.items()) + "; run them, or pass "
                "--partial to print them as 'not run yet'")
        if self.figures is not None:
            for path in write_figures(self.results, self.figures, self.preset):
                print(path)
        if self.doc is None:
            for name, table in tables.items():
                print(f"<!-- kinbi-table: {name} -->\n{table}\n")
            return 0
        try:
            text = self.doc.read_text()
            tmp = self.doc.with_name(self.doc.name + ".tmp")
            tmp.write_text(update_document(text, tables))
            os.replace(tmp, self.doc)
        except OSError as exc:
            raise KinbiError(f"{self.doc}: cannot rewrite ({exc.strerror})") from None
        print(f"{self.doc}: {len(tables)} tables from {self.results}"
              + (f" ({sum(missing.values())} cells not run yet)" if missing else ""))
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

        results = bench_policies(self.policies, self.repeats, self.threads, self.compile,
                                 self.device, self.train_batch, self.chunk_batch)
        for kind, r in results.items():
            ratio = r["train_step_ms"] / r["bare_train_step_ms"]
            print(f"{kind:22s} train step {r['train_step_ms']:7.1f} ms (bare "
                  f"{r['bare_train_step_ms']:6.1f} ms, {ratio:.2f}x)  chunk "
                  f"{r['chunk_latency_ms']:6.1f} ms (bare {r['bare_chunk_latency_ms']:6.1f} ms"
                  f"; first chunk {r['first_chunk_s']:.1f} s)")
        _write_json(self.json, results)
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
        from kinbi.errors import ConfigError
        from kinbi.learn.devices import resolve_device
        from kinbi.learn.policies.base import KINDS

        resolve_device(self.device)
        for kind in self.policy:
            if kind not in KINDS:
                raise UnknownNameError("policy", kind, KINDS)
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
                by_workers = [bench_eval(kind, self.episodes, self.batch, self.device,
                                         self.horizon, w, say, self.executor,
                                         self.ray_address) for w in self.workers]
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
        _write_json(self.json, results)
        return 0


@dataclass(frozen=True)
class View:
    """Browser viewer (viser): live scene, targets, waypoints, predicted chunks, teleop."""

    task: str | None = None
    """task to show (default: the checkpoint's or dataset's)"""
    expert: bool = False
    """drive the episode with the waypoint expert (the default source)"""
    checkpoint: Path | None = None
    """drive it with a trained policy"""
    dataset: Path | None = None
    """play back a stored demo (scrub through it in the GUI)"""
    episode: int = 0
    """dataset episode index"""
    teleop: bool = False
    """drive it yourself: a gizmo per end-effector; demos are recorded to --out"""
    out: Path | None = None
    """dataset that teleoperated demos are appended to (default data/teleop-TASK.hdf5)"""
    seed: int = 0
    backend: str | None = None
    """osc or ik (default: the checkpoint's or dataset's, else osc)"""
    arm: str = "panda"
    host: str = "127.0.0.1"
    """interface to listen on; other machines can connect only with an explicit --host and
    --expose"""
    expose: bool = False
    """allow a --host beyond loopback (anyone who reaches it can drive the episode and
    write videos and teleoperated demos on this machine)"""
    port: int = 8080
    speed: float = 1.0
    """simulated seconds per wall second (inf: as fast as possible)"""
    update_rate: float = 40.0
    """scene updates pushed to the browser per second [Hz]"""
    video_dir: Path = Path("videos")
    stats: Path | None = None
    """write live figures (update rate, real-time factor, memory, scene nodes) as JSON"""
    shadows: bool = True
    """shadows in the browser (--no-shadows: faster software rendering)"""
    screenshot: Path | None = None
    """save a headless-Chromium screenshot at step --screenshot-step as PNG and exit"""
    screenshot_step: int = 60
    overwrite: bool = False
    """replace an existing --stats / --screenshot file instead of refusing it"""
    device: str = "cpu"
    """where a --checkpoint's policy runs: auto (CUDA when available), cpu, cuda, cuda:N,
    mps"""

    def run(self) -> int:
        import ipaddress
        import signal

        from kinbi.sim.render import default_offscreen_gl as ensure_offscreen_gl

        try:
            loopback = self.host == "localhost" or ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            loopback = False
        if not loopback and not self.expose:
            raise KinbiError(f"--host {self.host} serves the viewer beyond this machine, with "
                             "its recording and teleoperation controls; add --expose to "
                             "mean it")
        token = None
        if not loopback:  # MP4 recording (and --teleop) write here: a token in the URL
            from kinbi.viewer.server import new_token

            token = new_token()
            print(f"kinbi view: warning: listening on {self.host}: whoever has the URL with "
                  "its token can drive episodes and write files here", file=sys.stderr)
        ensure_offscreen_gl()  # before mujoco is imported: MP4 recording renders offscreen
        from kinbi.viewer.app import Viewer, ViewerConfig

        # a --dataset can go with another source (then it is one choice of the GUI's)
        chosen = [n for n, on in (("--expert", self.expert), ("--teleop", self.teleop),
                                  ("--checkpoint", self.checkpoint is not None)) if on]
        if len(chosen) > 1:
            raise KinbiError(f"choose one source: {' or '.join(chosen)}")
        source = ("teleop" if self.teleop else "expert" if self.expert
                  else "policy" if self.checkpoint else "dataset" if self.dataset else "expert")
        viewer = Viewer(ViewerConfig(
            task=self.task, source=source, checkpoint=self.checkpoint, dataset=self.dataset,
            episode=self.episode, seed=self.seed, backend=self.backend, arm=self.arm,
            host=self.host, port=self.port, token=token, speed=self.speed,
            update_rate=self.update_rate,
            teleop_out=self.out, video_dir=self.video_dir, stats=self.stats,
            shadows=self.shadows, device=self.device))
        if self.screenshot is not None:
            from kinbi.viewer.snapshot import take_screenshot

            try:
                std = take_screenshot(viewer, self.screenshot, self.screenshot_step)
            except KeyboardInterrupt:
                return 0
            finally:
                viewer.close()
            print(f"{self.screenshot}: screenshot (canvas grey-level std {std:.1f})")
            return 0
        signal.signal(signal.SIGTERM, lambda *_: viewer.stop())
        from kinbi.viewer.server import viewer_url

        print(f"kinbi view: {viewer.task} ({viewer.source.kind}, {viewer.backend}) at "
              f"{viewer_url(self.host, self.port, token)}  (Ctrl-C stops)", flush=True)
        viewer.serve()
        return 0


COMMANDS: dict[tuple[str, ...], type] = {
    ("robots", "list"): RobotsList,
    ("robots", "check"): RobotsCheck,
    ("expert",): Expert,
    ("collect",): Collect,
    ("dataset", "info"): DatasetInfo,
    ("dataset", "verify"): DatasetVerify,
    ("dataset", "extract"): DatasetExtract,
    ("dataset", "export"): DatasetExport,
    ("dataset", "import"): DatasetImport,
    ("train",): Train,
    ("eval",): Eval,
    ("experiment",): Experiment,
    ("experiment", "report"): ExperimentReport,
    ("view",): View,
    ("bench", "control"): BenchControl,
    ("bench", "tasks"): BenchTasks,
    ("bench", "collect"): BenchCollect,
    ("bench", "policy"): BenchPolicy,
    ("bench", "eval"): BenchEval,
}


def _usage() -> str:
    lines = ["usage: kinbi COMMAND [OPTIONS]   (kinbi COMMAND --help for options)", ""]
    for words, cls in COMMANDS.items():
        doc = (cls.__doc__ or "").strip().splitlines()[0]
        lines.append(f"  kinbi {' '.join(words):16s} {doc}")
    return "\n".join(lines)


def _resolve(argv: list[str]) -> tuple[tuple[str, ...], list[str]]:
    for n in (2, 1):
        words = tuple(argv[:n])
        if words in COMMANDS:
            return words, argv[n:]
    known = sorted({" ".join(w) for w in COMMANDS})
    raise UnknownNameError("command", " ".join(argv[:2]), known)


def _group_usage(word: str) -> str | None:
    """Usage of a command group (``kinbi dataset``), or None if ``word`` is not one."""
    group = [(w, c) for w, c in COMMANDS.items() if len(w) == 2 and w[0] == word]
    if not group:
        return None
    lines = [f"usage: kinbi {word} COMMAND [OPTIONS]   (kinbi {word} COMMAND --help)", ""]
    for words, cls in group:
        lines.append(f"  kinbi {' '.join(words):16s} {(cls.__doc__ or '').strip().splitlines()[0]}")
    return "\n".join(lines)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C so that every command stops the same
    way (workers ended, files consistent) and exits with 143."""


def _on_sigterm(signum, frame):
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``kinbi`` console script; returns the exit status."""
    import signal

    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else EXIT_USAGE
    group = _group_usage(argv[0])
    if group is not None and (len(argv) == 1 or argv[1] in ("-h", "--help")):
        print(group)
        return 0 if len(argv) > 1 else EXIT_USAGE
    warnings.filterwarnings("ignore", module="qpsolvers")
    from kinbi.sim.render import default_offscreen_gl

    default_offscreen_gl()  # headless: render offscreen through OSMesa (videos, images)
    if threading_main():
        signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        words, rest = _resolve(argv)
        command = tyro.cli(COMMANDS[words], args=rest, prog=f"kinbi {' '.join(words)}")
        check_arguments(command)
        check_outputs(command)
        return command.run()
    except KinbiError as exc:
        print(f"kinbi: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as exc:
        code = EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED
        print(f"kinbi: {'terminated' if code == EXIT_TERMINATED else 'interrupted'}: "
              "files written so far are complete; run the same command again to continue",
              file=sys.stderr)
        return code
    except BrokenPipeError:  # `kinbi ... | head`: the reader left; say nothing more
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_FAILED


def threading_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


if __name__ == "__main__":
    sys.exit(main())
