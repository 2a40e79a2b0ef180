"""``kinbi eval``: the success rate of a checkpoint."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from kinbi.cli.base import write_json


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
        write_json(self.json, r)
        return 0
