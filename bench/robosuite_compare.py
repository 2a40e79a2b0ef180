"""kinbi's ``lift`` next to robosuite's TwoArmLift: env steps per second, same machine, one run.

    .venv/bin/python bench/robosuite_compare.py [--venv /tmp/robosuite-venv] [--steps 400]
                                                [--json docs/bench/robosuite_compare.json]

robosuite is not a kinbi dependency and none of its code is in this repository: the script
creates its own virtual environment (``--venv``; reused when it already has robosuite),
installs robosuite 1.5 with MuJoCo 3.3.x from the package index there (robosuite 1.5 does
not run on MuJoCo 4), and times robosuite in that environment through a subprocess.

Both sides do the same thing: two Panda arms opposed across a table, operational-space
control (robosuite's default BASIC composite controller, whose arm part is OSC_POSE; kinbi's
``osc`` backend), 20 Hz control over 500 Hz physics, observations computed every step,
actions drawn uniformly from [-0.3, 0.3] of the normalised delta-action range (the same
±5 cm / ±0.5 rad scale on both; the gripper command in the same range), seed 0. After
``--warmup`` untimed steps, only ``env.step`` calls are timed (resets happen outside the
timed calls, and robosuite's horizon is set above the step count so it never resets).
No rendering on either side. Prints both figures and the ratio kinbi / robosuite; with
``--json`` writes them (and versions, machine, load average) to a file.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

from kinbi.errors import ConfigError
from kinbi.scripts import run_script

ROBOSUITE = "robosuite>=1.5,<1.6"
MUJOCO = "mujoco>=3.3,<3.4"
ACTION_SCALE = 0.3

ROBOSUITE_TIMER = textwrap.dedent("""
    import json, sys, time
    import numpy as np
    import mujoco
    import robosuite as suite
    from robosuite.controllers import load_composite_controller_config

    steps, warmup, scale = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    config = load_composite_controller_config(controller="BASIC")
    env = suite.make("TwoArmLift", robots=["Panda", "Panda"], env_configuration="opposed",
                     controller_configs=config, has_renderer=False,
                     has_offscreen_renderer=False, use_camera_obs=False, use_object_obs=True,
                     control_freq=20, horizon=steps + warmup + 10, ignore_done=True)
    env.reset()
    arm = env.robots[0].part_controllers["right"]
    low, high = env.action_spec
    rng = np.random.default_rng(0)
    actions = rng.uniform(-scale, scale, size=(steps + warmup, low.shape[0]))
    for a in actions[:warmup]:
        env.step(a)
    elapsed = 0.0
    for a in actions[warmup:]:
        t0 = time.perf_counter()
        env.step(a)
        elapsed += time.perf_counter() - t0
    print(json.dumps({"steps": steps, "seconds": elapsed, "steps_per_second": steps / elapsed,
                      "robosuite": suite.__version__, "mujoco": mujoco.__version__,
                      "arm_controller": type(arm).__name__, "action_dim": int(low.shape[0]),
                      "control_freq": env.control_freq,
                      "physics_hz": 1.0 / env.model_timestep}))
""")


def ensure_venv(venv: Path) -> Path:
    """The venv's python, with robosuite 1.5 and MuJoCo 3.3.x installed (once)."""
    python = venv / "bin" / "python"
    if not python.exists():
        print(f"creating {venv}", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    probe = subprocess.run([str(python), "-c", "import robosuite, mujoco"],
                           capture_output=True)
    if probe.returncode != 0:
        print(f"installing {ROBOSUITE} {MUJOCO} into {venv} (from the package index)",
              flush=True)
        subprocess.run([str(python), "-m", "pip", "install", "--quiet", "--upgrade", "pip"],
                       check=True)
        subprocess.run([str(python), "-m", "pip", "install", "--quiet", ROBOSUITE, MUJOCO],
                       check=True)
    return python


def time_robosuite(python: Path, steps: int, warmup: int) -> dict:
    env = dict(os.environ, MUJOCO_GL="disable", PYTHONWARNINGS="ignore")
    out = subprocess.run([str(python), "-c", ROBOSUITE_TIMER, str(steps), str(warmup),
                          str(ACTION_SCALE)], capture_output=True, text=True, env=env)
    if out.returncode != 0:
        raise SystemExit(f"robosuite timing failed:\n{out.stderr[-4000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def time_kinbi(steps: int, warmup: int) -> dict:
    import mujoco
    import numpy as np

    import kinbi
    from kinbi.sim.timing import CONTROL_DT
    from kinbi.tasks import make_task

    env = make_task("lift", backend="osc")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-ACTION_SCALE, ACTION_SCALE,
                          size=(steps + warmup, *env.action_space.shape))
    elapsed, resets = 0.0, 0
    for i, a in enumerate(actions):
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(a)
        if i >= warmup:
            elapsed += time.perf_counter() - t0
        if terminated or truncated:
            env.reset(seed=0)
            resets += 1
    return {"steps": steps, "seconds": elapsed, "steps_per_second": steps / elapsed,
            "kinbi": kinbi.__version__, "mujoco": mujoco.__version__, "task": "lift",
            "backend": "osc", "action_dim": int(env.action_space.shape[0]),
            "control_freq": 1.0 / CONTROL_DT, "resets_outside_timing": resets}


@dataclass(frozen=True)
class Args:
    venv: Path = Path("/tmp/robosuite-venv")
    """virtual environment for robosuite (created, or reused when it has robosuite)"""
    steps: int = 400
    """timed env steps on each side"""
    warmup: int = 20
    """untimed steps before the timed ones"""
    json: Path | None = None
    """write the figures (and versions, machine, load average) to this file"""


def main(args: Args) -> int:
    if args.steps < 1 or args.warmup < 0:
        raise ConfigError("--steps must be >= 1 and --warmup >= 0")
    python = ensure_venv(args.venv)
    load_before = os.getloadavg()
    robosuite = time_robosuite(python, args.steps, args.warmup)
    kinbi = time_kinbi(args.steps, args.warmup)
    ratio = kinbi["steps_per_second"] / robosuite["steps_per_second"]
    result = {"robosuite": robosuite, "kinbi": kinbi, "ratio_kinbi_over_robosuite": ratio,
              "action_scale": ACTION_SCALE, "warmup_steps": args.warmup,
              "machine": {"cpus": os.cpu_count(), "processor": platform.processor()
                          or platform.machine(), "python": platform.python_version(),
                          "load_average_before": load_before,
                          "load_average_after": os.getloadavg()},
              "time": time.strftime("%Y-%m-%d %H:%M:%S")}
    print(f"robosuite {robosuite['robosuite']} TwoArmLift, {robosuite['arm_controller']} "
          f"(MuJoCo {robosuite['mujoco']}): {robosuite['steps_per_second']:.1f} env steps/s")
    print(f"kinbi {kinbi['kinbi']} lift, osc (MuJoCo {kinbi['mujoco']}): "
          f"{kinbi['steps_per_second']:.1f} env steps/s")
    print(f"ratio kinbi / robosuite: {ratio:.1f}x  (load average {load_before[0]:.1f} before, "
          f"{result['machine']['load_average_after'][0]:.1f} after)")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    run_script(main, Args)
