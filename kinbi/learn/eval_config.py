"""What an evaluation is asked: :class:`EvalConfig`, one object from ``kinbi eval`` (its
flags are the config's fields) through the executor to the rollouts
(:mod:`kinbi.learn.evaluate` shards it, :mod:`kinbi.learn.rollouts` runs a shard).

A scene transform is given as text, ``"x y z yaw_deg"`` (:func:`parse_transform`), or as a
``pin.SE3``; :func:`scene_transform` turns either into the SE(3) the task applies, and
:func:`transform_entries` into the 12 numbers a journal entry keeps (the rotation row by
row, then the translation).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError
from kinbi.learn.inference.base import DEFAULT_OPTIONS, SamplerOptions

DEFAULT_BATCH = 32
"""Episodes run in lockstep per process unless ``batch`` says otherwise."""


def parse_transform(text: str | None) -> pin.SE3:
    """"x y z yaw_deg" → SE(3) (a translation [m] and a rotation about the vertical)."""
    if not text:
        return pin.SE3.Identity()
    try:
        x, y, z, yaw = (float(v) for v in text.split())
    except ValueError:
        raise ConfigError(f"--transform must be 'x y z yaw_deg', got {text!r}") from None
    from kinbi.limits import check_transform
    from kinbi.robots.rig import yaw_pose

    check_transform(text, (x, y, z, yaw))

    return yaw_pose(x, y, z, np.deg2rad(yaw))


def scene_transform(transform: str | pin.SE3 | None) -> pin.SE3:
    """The scene's SE(3) of a config's ``transform`` (None: the identity; a given SE(3) is
    copied)."""
    if transform is None:
        return pin.SE3.Identity()
    return parse_transform(transform) if isinstance(transform, str) else transform.copy()


def transform_entries(transform: str | pin.SE3 | None) -> tuple[float, ...] | None:
    """The 12 entries of a config's ``transform`` (rotation row-major, translation [m]);
    None when none was given."""
    if transform is None:
        return None
    T = scene_transform(transform)
    return (*T.rotation.ravel(), *T.translation)


@dataclass(frozen=True)
class EvalConfig:
    """What an evaluation runs: ``kinbi eval``'s flags, the argument of
    :func:`~kinbi.learn.evaluate.run_evaluation`, and what every shard of it carries.

    Attributes:
        checkpoint: the checkpoint directory (``kinbi train`` output), or
            ``pretrained:NAME``.
        episodes: rollouts, with seeds ``seed, seed + 1, …``.
        seed: the first episode seed.
        task: evaluate on another task (e.g. lift_rotated for a policy trained on lift;
            ``None``: the checkpoint's).
        backend: tracker backend, osc or ik (default: the training data's).
        transform: global scene transform 'x y z yaw_deg' [m, m, m, deg] (``None``: none).
        workers: local worker processes, one shard of seeds each (with the ray executor:
            Ray tasks at once).
        action_horizon: actions executed per predicted chunk, T_a (default: the
            checkpoint's).
        video: record the first episode (the first seed's) as this mp4 (overview camera,
            20 frames/s).
        video_size: video frame width and height [px].
        options: what the sampler may be (the C sampler, torch.compile).
        device: where the policy runs: auto (CUDA when available), cpu, cuda, cuda:N or
            mps.
        batch: episodes run in lockstep per worker, one policy call per control step for
            all of them (default: all, up to 32); per-episode results do not depend on it.
        horizon: episode length in control steps (default: the task's).
        pose_limits: actionflow / noipa targets per control step: thesis (moved into the
            delta action's ±5 cm / ±0.5 rad around the TCP) or none (as predicted).
        arm: arm type of the rig, e.g. ur5, or a mixed rig panda+ur5 (default: the
            training data's): actions are TCP poses, so a policy runs on any registered
            arm.
        executor: where the rollouts run: local (``workers`` processes, one shard of
            seeds each) or ray (shards of at most ``batch`` episodes as Ray tasks,
            ``workers`` at once; the checkpoint on storage every node reads); the results
            are gathered here and do not depend on it.
        ray_address: Ray cluster: HOST:PORT of its head, or auto (default: a private Ray
            on 127.0.0.1).
        journal: a directory keeping every finished shard, so that an interrupted
            evaluation run again rolls out only the seeds it had not finished (``None``:
            none).

    From Python, ``transform`` may also be a ``pin.SE3`` (:func:`scene_transform`);
    ``video_size`` None is 640 x 480 (:data:`kinbi.learn.video.DEFAULT_SIZE`).
    """

    checkpoint: Path
    episodes: int
    seed: int = 0
    task: str | None = None
    backend: str | None = None
    transform: str | pin.SE3 | None = None
    workers: int = 1
    action_horizon: int | None = None
    video: Path | None = None
    video_size: tuple[int, int] | None = None
    options: SamplerOptions = DEFAULT_OPTIONS
    device: str = "cpu"
    batch: int | None = None
    horizon: int | None = None
    pose_limits: str = "thesis"
    arm: str | None = None
    executor: str = "local"
    ray_address: str | None = None
    journal: Path | None = None

    @property
    def seeds(self) -> list[int]:
        """The episodes' seeds: ``seed, seed + 1, …`` (``episodes`` of them)."""
        return list(range(self.seed, self.seed + self.episodes))
