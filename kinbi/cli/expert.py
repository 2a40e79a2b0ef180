"""``kinbi expert``: a task's waypoint expert on seeded episodes."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from kinbi.cli.base import write_json
from kinbi.errors import KinbiError, UnknownNameError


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
        r = run_expert(self.task, self.episodes, seed=self.seed, backend=self.backend,
                       arm=self.arm)
        print(f"{self.task} ({self.backend}): success {r['success_rate']:.2%} of "
              f"{r['episodes']} episodes, mean length {r['mean_length']:.1f} steps, "
              f"{r['seconds_per_episode']:.2f} s/episode")
        for reason, count in r["failure_reasons"].items():
            print(f"  {count} x {reason}")
        if r["mujoco_warnings"]:
            print(f"  MuJoCo warnings: {r['mujoco_warnings']}")
        write_json(self.json, r)
        return 0
