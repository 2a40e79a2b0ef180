"""The scripted bimanual expert solves quad-insert: a bracket onto four pins, 1 mm clearance.

Runs a few seeded episodes headless and prints, per episode, success, length and wall time;
exits non-zero if any episode fails. With ``--view`` it opens the browser viewer on the same
expert instead (http://127.0.0.1:8080; the waypoints, targets and both TCP frames drawn over
the live scene; Ctrl-C stops).

    python demos/expert_quad_insert.py [--episodes 5] [--seed 0] [--backend osc|ik]
    python demos/expert_quad_insert.py --view [--port 8080]
"""

from __future__ import annotations

from dataclasses import dataclass

from kinbi.sim.render import default_offscreen_gl

default_offscreen_gl()  # before mujoco is imported: the viewer's MP4 button renders offscreen

import numpy as np  # noqa: E402

from kinbi.scripts import run_script  # noqa: E402
from kinbi.tasks import make_task  # noqa: E402
from kinbi.tasks.expert import WaypointExpert  # noqa: E402


@dataclass(frozen=True)
class Args:
    episodes: int = 5
    seed: int = 0
    backend: str = "osc"
    arm: str = "panda"
    view: bool = False
    """open the browser viewer on the expert instead of running headless"""
    port: int = 8080


def view(args: Args) -> int:
    from kinbi.viewer.app import Viewer, ViewerConfig

    viewer = Viewer(ViewerConfig(task="quad_insert", source="expert", seed=args.seed,
                                 backend=args.backend, arm=args.arm, port=args.port))
    print(f"quad_insert expert at http://127.0.0.1:{args.port}  (Ctrl-C stops)", flush=True)
    viewer.serve()
    return 0


def main(args: Args) -> int:
    if args.view:
        return view(args)
    env = make_task("quad_insert", backend=args.backend, arm=args.arm)
    expert = WaypointExpert(env)
    d = env.task.dims
    print(f"quad_insert with 2 x {args.arm} ({args.backend}): pins {2e3 * d.pin_radius:.0f} mm, "
          f"holes {2e3 * d.hole_half:.0f} mm ({1e3 * d.clearance:.0f} mm clearance)")
    print(" seed  success  steps  sim [s]  wall [s]  bracket offset on the stand [mm]")
    results = []
    for seed in range(args.seed, args.seed + args.episodes):
        episode = expert.rollout(seed)
        rel = env.task.relative(env.model, env.data).translation
        offset = 1e3 * np.array([rel[0], rel[1], rel[2] - d.seated_z])
        print(f" {seed:4d}  {'yes' if episode.success else 'NO ':7s} {episode.length:6d} "
              f"{0.05 * episode.length:8.2f} {episode.seconds:9.2f}  "
              f"x {offset[0]:+.2f}  y {offset[1]:+.2f}  z {offset[2]:+.2f}"
              + ("" if episode.success else f"   {episode.reason}"))
        results.append(episode)
    n_ok = sum(r.success for r in results)
    total = sum(r.seconds for r in results)
    steps = sum(r.length for r in results)
    print(f"{n_ok}/{len(results)} inserted; {steps / total:.0f} env steps/s, "
          f"{60 * len(results) / total:.0f} episodes/min on one core")
    return 0 if n_ok == len(results) else 1


if __name__ == "__main__":
    run_script(main, Args)
