"""Both arms track moving SE(3) targets under operational-space control.

Each TCP follows a figure eight (5 cm, ±15°, 4 s per lap) for ``--seconds``, then holds the
last target for 2 s. Prints per simulated second the tracking error and the control rate,
and exits non-zero if the arms do not settle on the final targets (2 mm, 1°).

    python demos/kinematics_tracking.py [--arm panda|z1] [--backend osc|ik] [--seconds 8]
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import mujoco
import numpy as np

from kinbi.ik.targets import ArmTarget, PoseTargets
from kinbi.ik.tracker import PoseTracker
from kinbi.ik.trajectories import figure_eight
from kinbi.robots.rig import SIDES, BimanualRig
from kinbi.scripts import run_script
from kinbi.sim.scene import build_scene

CONTROL_HZ = 20


@dataclass(frozen=True)
class Args:
    arm: str = "panda"
    backend: str = "osc"
    seconds: float = 8.0
    settle_seconds: float = 2.0


def main(args: Args) -> int:
    rig = BimanualRig.make(args.arm)
    model = build_scene(rig).compile()
    data = mujoco.MjData(model)
    kin = rig.build_kinematics()
    tracker = PoseTracker(model, kin, args.backend)
    tracker.binding.set_q(data, kin.home_q())
    mujoco.mj_forward(model, data)
    tracker.reset(data)
    home = kin.tcp_poses(kin.home_q())
    print(f"{args.arm} x2, {args.backend}: figure-eight targets for {args.seconds:.0f} s, "
          f"then hold {args.settle_seconds:.0f} s")
    print("   t [s]   pos err L/R [mm]   rot err L/R [deg]   control steps/s")
    steps = int(args.seconds * CONTROL_HZ)
    hold = int(args.settle_seconds * CONTROL_HZ)
    window_start, window_errors = time.perf_counter(), []
    total_start = time.perf_counter()
    for i in range(steps + hold):
        t = min(i, steps) / CONTROL_HZ
        targets = PoseTargets(*(ArmTarget(figure_eight(home[s], t), -1.0) for s in SIDES))
        result = tracker.step(data, targets)
        window_errors.append((result.position_error, result.rotation_error))
        if (i + 1) % CONTROL_HZ == 0:
            rate = CONTROL_HZ / (time.perf_counter() - window_start)
            pos = 1e3 * np.mean([e[0] for e in window_errors], axis=0)
            rot = np.rad2deg(np.mean([e[1] for e in window_errors], axis=0))
            print(f"  {(i + 1) / CONTROL_HZ:6.1f}   {pos[0]:7.2f} {pos[1]:7.2f}      "
                  f"{rot[0]:6.2f} {rot[1]:6.2f}        {rate:8.0f}")
            window_start, window_errors = time.perf_counter(), []
    rate = (steps + hold) / (time.perf_counter() - total_start)
    final_pos, final_rot = 1e3 * result.position_error, np.rad2deg(result.rotation_error)
    print(f"settled: {final_pos.max():.3f} mm, {final_rot.max():.3f} deg; "
          f"{rate:.0f} control steps/s overall ({rate / CONTROL_HZ:.1f}x real time)")
    if final_pos.max() > 2.0 or final_rot.max() > 1.0:
        print("FAILED: the arms did not settle on their targets", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    run_script(main, Args)
