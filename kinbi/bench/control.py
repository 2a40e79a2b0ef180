"""``kinbi bench control``: bimanual control steps per second, with a per-substep breakdown.

One control step is what a 20 Hz policy pays per action: ``PoseTracker.step`` with new
PoseTargets (validation, gripper update, the backend's per-step work such as the IK solve)
and 25 × (backend torques + ``mj_step``) on the two-arm scene with a table. Both arms follow
figure-eight targets (5 cm, ±15°), so the arms really move. A clean pass gives the rate; a
second, instrumented pass splits the time into controller, physics and per-step overhead.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import mujoco
import numpy as np

from kinbi.ik.backend import TrackerBackend
from kinbi.ik.targets import ArmTarget, PoseTargets
from kinbi.ik.tracker import PoseTracker, make_backend
from kinbi.ik.trajectories import figure_eight
from kinbi.limits import check_count
from kinbi.robots.rig import SIDES, BimanualRig
from kinbi.sim.scene import build_scene
from kinbi.sim.timing import CONTROL_DT, SUBSTEPS

MAX_STEPS = 1_000_000
"""Upper bound of timed control steps (~10 min at the slowest backend; the targets of all
steps are made up front, 2 x 7 floats each)."""


@dataclass(frozen=True)
class ControlBenchConfig:
    arm: str = "panda"
    backend: str = "osc"
    solver: str = "daqp"
    steps: int = 400
    warmup: int = 20
    dynamics_period: int = 25


def _make(config: ControlBenchConfig
          ) -> tuple[mujoco.MjModel, mujoco.MjData, PoseTracker, list[PoseTargets]]:
    rig = BimanualRig.make(config.arm)
    model = build_scene(rig).compile()
    data = mujoco.MjData(model)
    kin = rig.build_kinematics()
    backend: TrackerBackend
    if config.backend == "ik":
        from kinbi.ik.diffik import DiffIKBackend, DiffIKConfig

        backend = DiffIKBackend(kin, DiffIKConfig(solver=config.solver))
    elif config.backend == "osc":
        from kinbi.ik.osc import OperationalSpaceController, OSCConfig

        backend = OperationalSpaceController(kin, OSCConfig(
            dynamics_period=config.dynamics_period))
    else:
        backend = make_backend(config.backend, kin)
    tracker = PoseTracker(model, kin, backend)
    tracker.binding.set_q(data, kin.home_q())
    mujoco.mj_forward(model, data)
    tracker.reset(data)
    home = kin.tcp_poses(kin.home_q())
    n = config.warmup + 2 * config.steps
    targets = [PoseTargets(*(ArmTarget(figure_eight(home[s], i * CONTROL_DT), -1.0)
                             for s in SIDES)) for i in range(n)]
    return model, data, tracker, targets


def bench_control(config: ControlBenchConfig = ControlBenchConfig()) -> dict:
    """Run the benchmark; returns a JSON-ready dict (``steps_per_second`` and breakdown).
    ``steps`` in [1, :data:`MAX_STEPS`], ``dynamics_period`` in [1, 10^4]."""
    check_count("--steps", config.steps, 1, MAX_STEPS)
    check_count("--dynamics-period", config.dynamics_period, 1, 10_000)
    check_count("warmup", config.warmup, 0, MAX_STEPS)
    model, data, tracker, targets = _make(config)
    for i in range(config.warmup):
        tracker.step(data, targets[i])
    errors = []
    start = time.perf_counter()
    for i in range(config.warmup, config.warmup + config.steps):
        result = tracker.step(data, targets[i])
        errors.append((result.position_error, result.rotation_error))
    elapsed = time.perf_counter() - start
    # instrumented pass: where the time goes
    t_targets = t_control = t_physics = 0.0
    clock = time.perf_counter
    for i in range(config.warmup + config.steps, config.warmup + 2 * config.steps):
        t0 = clock()
        tracker.set_targets(targets[i], data)
        t_targets += clock() - t0
        for _ in range(SUBSTEPS):
            t0 = clock()
            tracker.apply(data)
            t1 = clock()
            mujoco.mj_step(model, data)
            t_control += t1 - t0
            t_physics += clock() - t1
    n_sub = config.steps * SUBSTEPS
    pos = np.array([e[0] for e in errors])
    rot = np.array([e[1] for e in errors])
    warnings = int(sum(w.number for w in data.warning))
    return {
        "arm": config.arm,
        "backend": config.backend,
        "solver": config.solver if config.backend == "ik" else None,
        "dynamics_period": config.dynamics_period if config.backend == "osc" else None,
        "steps": config.steps,
        "substeps_per_step": SUBSTEPS,
        "steps_per_second": config.steps / elapsed,
        "real_time_factor": config.steps * CONTROL_DT / elapsed,
        "per_step_us": {"set_targets": 1e6 * t_targets / config.steps},
        "per_substep_us": {"controller": 1e6 * t_control / n_sub,
                           "physics": 1e6 * t_physics / n_sub},
        "tracking_error": {"position_mean_mm": 1e3 * float(pos.mean()),
                           "position_max_mm": 1e3 * float(pos.max()),
                           "rotation_mean_deg": float(np.rad2deg(rot.mean())),
                           "rotation_max_deg": float(np.rad2deg(rot.max()))},
        "mujoco_warnings": warnings,
    }
