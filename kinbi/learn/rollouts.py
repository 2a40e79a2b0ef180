"""One shard of an evaluation: its episodes in lockstep in one process.

:func:`roll_out` runs a :class:`RolloutJob` (the evaluation's :class:`EvalConfig` and the
shard's seeds) in three parts: :func:`set_up` loads the policy and builds ``batch`` equal
envs, each with its :class:`~kinbi.learn.runner.PolicyRunner` (one sampler shared);
:func:`lockstep` runs the episodes: at every control step one sampler call predicts for
all live episodes that need a chunk, and a finished episode's slot takes the next seed;
the :class:`VideoSlot` records slot 0's first episode (the shard's first seed) when the
shard holds the evaluation's first seed. Every episode keeps its own seed and its own
``torch.Generator``, and the samplers compute each row from that row alone, so an
episode's actions, length and outcome do not depend on the batch or on which episodes
share it (:mod:`kinbi.learn.evaluate`).
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from kinbi.learn.devices import resolve_device
from kinbi.learn.eval_config import DEFAULT_BATCH, EvalConfig, scene_transform
from kinbi.learn.inference.base import Sampler


@dataclass(frozen=True)
class RolloutJob:
    """What one process rolls out: the evaluation's ``config``, the shard's ``seeds`` and
    whether it records the config's ``video`` (the shard of the first seed does)."""

    config: EvalConfig
    seeds: tuple[int, ...]
    video: bool = False


@dataclass
class Lockstep:
    """A shard's batch: ``envs`` (equal, compiled once) and a policy runner on each,
    sharing one ``sampler`` (``device``: where it runs)."""

    envs: list
    runners: list
    sampler: Sampler
    device: str


def set_up(config: EvalConfig, episodes: int) -> Lockstep:
    """The batch of ``min(config.batch, episodes)`` envs (at least one) for ``config``'s
    checkpoint, task, arm, tracker, scene transform and horizon."""
    import torch

    from kinbi.learn.checkpoint import load_policy
    from kinbi.learn.forms import get_form
    from kinbi.learn.inference import make_sampler
    from kinbi.learn.runner import PolicyRunner
    from kinbi.tasks import make_task

    # on the CPU one torch thread per process: a batch-1 chunk is as fast on one thread as
    # on two here (fm 46 vs 50 ms), and a second thread waiting for a busy core makes
    # chunks seconds long; several processes (--workers) use the cores instead
    device = resolve_device(config.device)
    if device.type == "cpu":
        torch.set_num_threads(1)
    bundle = load_policy(str(config.checkpoint))
    sampler = make_sampler(bundle.policy, config.device, config.options)
    args = bundle.env_args
    n = max(1, min(config.batch or DEFAULT_BATCH, episodes))
    form = get_form(bundle.policy.form)
    first = make_task(config.task or args["task"], backend=config.backend or args["backend"],
                      arm=config.arm or args["arm"], action_mode=form.action_mode,
                      pose_limits=config.pose_limits if form.limits_poses else "none",
                      global_transform=scene_transform(config.transform),
                      horizon=config.horizon)
    envs = [first, *(first.replica() for _ in range(n - 1))]  # equal envs, compiled once
    runners = [PolicyRunner(bundle, env, action_horizon=config.action_horizon,
                            sampler=sampler) for env in envs]
    return Lockstep(envs, runners, sampler, str(device))


class VideoSlot:
    """The mp4 of slot 0's first episode (:class:`~kinbi.learn.video.EpisodeVideo`; no
    video when ``path`` is None): a frame after its reset and after each of its steps, the
    file written when it ends. A write that fails (a full disk) drops the video and the
    rollouts go on: :attr:`error` then says why."""

    def __init__(self, path: str | None, env, size: tuple[int, int] | None):
        self.error: str | None = None
        self._video = None
        if path is not None:
            from kinbi.learn.video import DEFAULT_SIZE, EpisodeVideo
            from kinbi.tasks.base import CONTROL_DT

            self._video = EpisodeVideo(path, env, 1.0 / CONTROL_DT, size or DEFAULT_SIZE)

    def frame(self, env) -> None:
        """``env``'s scene now (nothing once the episode ended or the video was dropped)."""
        if self._video is not None:
            self._write(lambda video: video.frame(env))

    def finish(self) -> None:
        """The episode ended: write the file."""
        if self._video is not None:
            self._write(lambda video: video.close())
            self._video = None

    def discard(self) -> None:
        """Leave no file of an episode that did not end (the shard stopped)."""
        if self._video is not None:
            self._video.discard()
            self._video = None

    def _write(self, op) -> None:
        from kinbi.learn.video import VideoWriteError

        try:
            op(self._video)
        except VideoWriteError as exc:
            self.error = str(exc)
            self._video = None


def lockstep(batch: Lockstep, seeds: list[int], video: VideoSlot
             ) -> tuple[list[dict], dict]:
    """The episodes of ``seeds`` on ``batch`` (module doc). Returns one row per episode,
    by seed (with the SHA-256 of the actions it executed as float64 bytes,
    ``actions_sha256``, and the task's ``failure`` reason where it failed), and the time
    spent in the policy and in simulation [s] (with ``video_error`` where the video was
    dropped)."""
    from kinbi.learn.runner import predict_chunks

    envs, runners = batch.envs, batch.runners
    pending = list(reversed(seeds))
    live: dict[int, tuple[int, float]] = {}  # slot -> (seed, start time)
    digests = [hashlib.sha256() for _ in envs]  # of each slot's episode's actions
    out: list[dict] = []
    # seconds and counts, and the video's error (text) where it was dropped
    timing: dict[str, Any] = {"policy_s": 0.0, "sim_s": 0.0, "control_steps": 0,
                              "policy_calls": 0}

    def start(slot: int) -> None:
        seed = pending.pop()
        envs[slot].reset(seed=seed)
        runners[slot].reset(seed)
        digests[slot] = hashlib.sha256()
        live[slot] = (seed, time.perf_counter())

    for slot in range(len(envs)):
        start(slot)
    video.frame(envs[0])
    while live:
        slots = sorted(live)
        for i in slots:
            runners[i].observe()
        need = [runners[i] for i in slots if runners[i].needs_chunk]
        if need:  # one policy call for every live episode that needs a chunk
            t0 = time.perf_counter()
            predict_chunks(need)
            timing["policy_s"] += time.perf_counter() - t0
            timing["policy_calls"] += 1
        t0 = time.perf_counter()
        for i in slots:
            action = runners[i].plan.pop(0)
            digests[i].update(np.ascontiguousarray(action, dtype=np.float64).tobytes())
            _, _, terminated, truncated, info = envs[i].step(action)
            timing["control_steps"] += 1
            if i == 0:
                video.frame(envs[0])
            if terminated or truncated:
                seed, began = live.pop(i)
                success = bool(info["success"])
                out.append({"seed": seed, "success": success, "length": envs[i].steps,
                            "failure": None if success else envs[i].failure(),
                            "seconds": time.perf_counter() - began,
                            "sampler": batch.sampler.name, "device": batch.device,
                            "actions_sha256": digests[i].hexdigest()})
                if i == 0:
                    video.finish()
                if pending:
                    start(i)
        timing["sim_s"] += time.perf_counter() - t0
    if video.error is not None:
        timing["video_error"] = video.error
    return sorted(out, key=lambda r: r["seed"]), timing


def roll_out(job: RolloutJob) -> tuple[list[dict], dict]:
    """(A shard.) The episodes of ``job.seeds``, ``job.config.batch`` at a time in lockstep
    (:func:`lockstep`'s rows and timing); with ``job.video``, the first of them recorded to
    the config's mp4."""
    seeds = list(job.seeds)
    batch = set_up(job.config, len(seeds))
    path = None if not (job.video and seeds) or job.config.video is None \
        else str(job.config.video)
    video = VideoSlot(path, batch.envs[0], job.config.video_size)
    try:
        return lockstep(batch, seeds, video)
    finally:
        video.discard()
