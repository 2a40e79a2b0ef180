"""Policy evaluation: batched rollouts, success rate with a Wilson 95 % interval.

Episodes use seeds ``seed, seed + 1, …``; each runs until success or the task's horizon.
A process runs ``batch`` episodes in lockstep, each in its own env: at every control step
one sampler call predicts for all live episodes that need a chunk, and a finished
episode's slot takes the next seed. Every episode keeps its own seed and its own
``torch.Generator``, and the samplers compute each row from that row alone (bit for bit:
:mod:`kinbi.learn.inference`), so an episode's actions, length and outcome do not depend
on ``batch`` or on which episodes share its batch. The seeds are split into shards, each
batched in one process (:mod:`kinbi.exec`: ``workers`` local processes, or Ray tasks on a
cluster), and the one aggregator in the calling process gathers them.
``transform`` moves the whole scene (rig and objects; the world frame stays), for
invariance studies: a policy that only sees world-frame observations must generalise to
it, an equivariant one (ActionFlow's sampler: its chunk moves with the scene) does so by
construction. ``video``: the first episode (seed
``seed``) is recorded as an mp4 (:mod:`kinbi.learn.video`; with several workers by the one
that runs that seed); a video that cannot be written (a full disk) is dropped and the
rollouts go on: the result's ``video`` is then None and ``video_error`` says why.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.ik.targets import POSE_LIMITS
from kinbi.learn.devices import resolve_device
from kinbi.learn.inference.base import DEFAULT_OPTIONS, SamplerOptions


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for z = 1.96)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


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


DEFAULT_BATCH = 32
"""Episodes run in lockstep per process unless ``batch`` says otherwise."""


def _env_transform(transform: tuple[float, ...] | None) -> pin.SE3:
    return pin.SE3.Identity() if transform is None else pin.SE3(
        np.asarray(transform[:9]).reshape(3, 3), np.asarray(transform[9:]))


@dataclass(frozen=True)
class RolloutJob:
    """What one process rolls out (:func:`_rollouts`; see :func:`evaluate` for the fields)."""

    checkpoint: str
    task: str | None
    seeds: tuple[int, ...]
    backend: str | None = None
    transform: tuple[float, ...] | None = None
    action_horizon: int | None = None
    video: str | None = None
    video_size: tuple[int, int] | None = None
    options: SamplerOptions = DEFAULT_OPTIONS
    device: str = "cpu"
    batch: int | None = None
    horizon: int | None = None
    pose_limits: str = "thesis"
    arm: str | None = None


def _rollouts(job: RolloutJob) -> tuple[list[dict], dict]:
    """Episodes of ``job.seeds``, ``job.batch`` at a time in lockstep (module doc); with
    ``job.video``, the first of them recorded to this mp4. Returns one row per episode (with
    the SHA-256 of the actions it executed, ``actions_sha256``, and the task's
    ``failure`` reason where it failed) and the time spent in the policy and in
    simulation [s]."""
    import hashlib

    import torch

    from kinbi.learn.checkpoint import load_policy
    from kinbi.learn.forms import get_form
    from kinbi.learn.inference import make_sampler
    from kinbi.learn.runner import PolicyRunner, predict_chunks
    from kinbi.tasks import make_task

    # on the CPU one torch thread per process: a batch-1 chunk is as fast on one thread as
    # on two here (fm 46 vs 50 ms), and a second thread waiting for a busy core makes
    # chunks seconds long; several processes (--workers) use the cores instead
    device = resolve_device(job.device)
    if device.type == "cpu":
        torch.set_num_threads(1)
    bundle = load_policy(job.checkpoint)
    sampler = make_sampler(bundle.policy, job.device, job.options)
    args = bundle.env_args
    seeds = list(job.seeds)
    n = max(1, min(job.batch or DEFAULT_BATCH, len(seeds)))
    form = get_form(bundle.policy.form)
    first = make_task(job.task or args["task"], backend=job.backend or args["backend"],
                      arm=job.arm or args["arm"], action_mode=form.action_mode,
                      pose_limits=job.pose_limits if form.limits_poses else "none",
                      global_transform=_env_transform(job.transform), horizon=job.horizon)
    envs = [first, *(first.replica() for _ in range(n - 1))]  # equal envs, compiled once
    runners = [PolicyRunner(bundle, env, action_horizon=job.action_horizon, sampler=sampler)
               for env in envs]
    recorder = None
    if job.video is not None and seeds:
        from kinbi.learn.video import DEFAULT_SIZE, EpisodeVideo, VideoWriteError
        from kinbi.tasks.base import CONTROL_DT

        recorder = EpisodeVideo(job.video, envs[0], 1.0 / CONTROL_DT,
                                job.video_size or DEFAULT_SIZE)
    pending = list(reversed(seeds))
    live: dict[int, tuple[int, float]] = {}  # slot -> (seed, start time)
    digests = [hashlib.sha256() for _ in range(n)]  # of each slot's episode's actions
    out: list[dict] = []
    timing = {"policy_s": 0.0, "sim_s": 0.0, "control_steps": 0, "policy_calls": 0}

    def start(slot: int) -> None:
        seed = pending.pop()
        envs[slot].reset(seed=seed)
        runners[slot].reset(seed)
        digests[slot] = hashlib.sha256()
        live[slot] = (seed, time.perf_counter())

    def record(finish: bool = False) -> None:  # the video only: a failed write drops it
        nonlocal recorder
        try:
            if finish:
                recorder.close()
            else:
                recorder.frame(envs[0])
        except VideoWriteError as exc:
            timing["video_error"] = str(exc)
            recorder = None
        if finish:
            recorder = None

    try:
        for slot in range(n):
            start(slot)
        if recorder is not None:
            record()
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
                if recorder is not None and i == 0:
                    record()
                if terminated or truncated:
                    seed, began = live.pop(i)
                    success = bool(info["success"])
                    out.append({"seed": seed, "success": success,
                                "length": envs[i].steps,
                                "failure": None if success else envs[i].failure(),
                                "seconds": time.perf_counter() - began,
                                "sampler": sampler.name, "device": str(device),
                                "actions_sha256": digests[i].hexdigest()})
                    if recorder is not None and i == 0:
                        record(finish=True)
                    if pending:
                        start(i)
            timing["sim_s"] += time.perf_counter() - t0
    finally:
        if recorder is not None:
            recorder.discard()
    return sorted(out, key=lambda r: r["seed"]), timing


def _job_json(job: RolloutJob) -> dict:
    """What a journal entry must share with a job to stand for its episodes: every field
    but the seeds, the video and the batch (per-episode results do not depend on them)."""
    from dataclasses import asdict

    d = asdict(job)
    for k in ("seeds", "video", "batch"):
        d.pop(k)
    return json.loads(json.dumps(d))


def _journaled(journal: Path | None, job: RolloutJob) -> list[tuple[list[dict], dict]]:
    """The shards of ``job`` that a journal holds from an earlier, interrupted run."""
    if journal is None or not journal.is_dir():
        return []
    want, out = _job_json(job), []
    for path in sorted(journal.glob("shard-*.json")):
        try:
            entry = json.loads(path.read_text())
        except ValueError:  # never half-written (atomic); unreadable: its seeds run again
            continue
        if entry.get("job") == want:
            out.append((entry["rows"], entry["timing"]))
    return out


def _journal(journal: Path, job: RolloutJob, rows: list[dict], timing: dict) -> None:
    """One finished shard, written atomically: a rerun of the evaluation keeps it."""
    from kinbi.outputs import write_text_atomic

    journal.mkdir(parents=True, exist_ok=True)
    name = f"shard-{rows[0]['seed']:012d}-{len(rows)}.json"
    write_text_atomic(journal / name,
                      json.dumps({"job": _job_json(job), "rows": rows, "timing": timing}))


def evaluate(checkpoint: str | Path, episodes: int, seed: int = 0, task: str | None = None,
             backend: str | None = None, transform: pin.SE3 | None = None,
             workers: int = 1, action_horizon: int | None = None,
             video: str | Path | None = None,
             video_size: tuple[int, int] | None = None,
             options: SamplerOptions = DEFAULT_OPTIONS, device: str = "cpu",
             batch: int | None = None, horizon: int | None = None,
             pose_limits: str = "thesis", arm: str | None = None, executor: str = "local",
             ray_address: str | None = None, journal: str | Path | None = None) -> dict:
    """Success rate of a checkpoint over ``episodes`` seeded rollouts (see module doc).

    ``action_horizon``: actions executed per predicted chunk (default: the policy's T_a).
    ``video``: mp4 of the first episode (seed ``seed``), frames of ``video_size`` (width,
    height; default 640x480). ``options``: what the sampler may be
    (:class:`~kinbi.learn.inference.SamplerOptions`: the C sampler, torch.compile);
    ``device``: where the policy runs (``auto``, ``cpu``, ``cuda[:N]``, ``mps``).
    ``batch``: episodes in lockstep per worker (default: all, up to
    :data:`DEFAULT_BATCH`); the per-episode results do not depend on it. ``horizon``:
    episode length in control steps (default: the task's). ``sampler`` in the result: the
    samplers that ran, comma-separated; ``actions_sha256``: per episode, the SHA-256 of the
    actions it executed (float64 bytes), to compare runs episode by episode.
    ``pose_limits``: pose policies' targets per control step (``thesis``: within the delta
    action's ±5 cm / ±0.5 rad, :func:`~kinbi.ik.targets.limit_targets`; ``none``: as
    predicted); vector policies' delta actions are clipped to [-1, 1] either way.
    ``failures``: per episode, why it failed as the task reports it (None: success).
    ``arm``: the rig's arm type(s) to roll out on (default: the training data's;
    e.g. ``ur5`` or ``panda+ur5``): pose and delta actions are TCP commands, so a policy
    trained on one arm runs on any registered arm.
    ``executor``: where the shards of seeds run (:mod:`kinbi.exec`: ``local``, one shard
    per worker process; ``ray``, shards of at most ``batch`` episodes as Ray tasks on the
    cluster at ``ray_address``, the checkpoint on storage every node reads); the results
    are gathered here and do not depend on it. ``journal``: a directory where every
    finished shard is kept, so that an interrupted evaluation run again with the same
    arguments rolls out only the seeds it had not finished.
    """
    if arm is not None:
        from kinbi.robots.rig import split_arms
        from kinbi.robots.spec import get_arm

        for name in split_arms(arm):  # an unknown arm fails before any rollout
            get_arm(name)
    if episodes < 1 or workers < 1:
        raise ConfigError("episodes and workers must be >= 1")
    if batch is not None and batch < 1:
        raise ConfigError(f"batch must be >= 1, got {batch}")
    from kinbi.exec import Resources, check_executor, make_executor

    check_executor(executor, ray_address)
    if executor == "local":  # an unavailable device fails before any rollout
        device = str(resolve_device(device))
    if pose_limits not in POSE_LIMITS:
        raise UnknownNameError("pose limits", pose_limits, POSE_LIMITS)
    seeds = list(range(seed, seed + episodes))
    T = None if transform is None else (*transform.rotation.ravel(), *transform.translation)
    start = time.perf_counter()
    video = None if video is None else str(video)
    journal = None if journal is None else Path(journal)
    job = RolloutJob(str(checkpoint), task, tuple(seeds), backend, T, action_horizon, video,
                     video_size, options, device, batch, horizon, pose_limits, arm)
    wanted = set(seeds)
    rows_by_seed: dict[int, dict] = {}
    timings = []
    for rows, timing in _journaled(journal, job):
        if any(r["seed"] in wanted and r["seed"] not in rows_by_seed for r in rows):
            rows_by_seed.update({r["seed"]: r for r in rows if r["seed"] in wanted})
            timings.append(timing)
    todo = [s for s in seeds if s not in rows_by_seed]
    ex = make_executor(executor, workers, ray_address, context="forkserver")
    gpus = 1.0 if executor == "ray" and device.startswith("cuda") else 0.0
    n = ex.shard_count(len(todo), batch or DEFAULT_BATCH) if todo else 0
    # the first seed (and the video) go to the first shard
    jobs = [replace(job, seeds=tuple(todo[i::n]), video=video if seed in todo[i::n] else None)
            for i in range(n)]
    if todo:
        with ex:
            for _, (rows, timing) in ex.as_completed_map(_rollouts, [(j,) for j in jobs],
                                                         Resources(gpus=gpus)):
                if journal is not None:
                    _journal(journal, job, rows, timing)
                rows_by_seed.update({r["seed"]: r for r in rows})
                timings.append(timing)
    results = [rows_by_seed[s] for s in seeds]
    if executor == "ray":
        device = ",".join(sorted({r.get("device", device) for r in results}))
    wins = sum(r["success"] for r in results)
    lo, hi = wilson_interval(wins, len(results))
    steps = sum(t["control_steps"] for t in timings)
    video_error = next((t["video_error"] for t in timings if t.get("video_error")), None)
    return {"checkpoint": str(checkpoint), "task": task, "arm": arm,
            "episodes": len(results),
            "action_horizon": action_horizon,
            "success_rate": wins / len(results), "ci95": [lo, hi],
            "seeds": [r["seed"] for r in results], "success": [r["success"] for r in results],
            "lengths": [r["length"] for r in results],
            "failures": [r["failure"] for r in results], "pose_limits": pose_limits,
            "actions_sha256": [r["actions_sha256"] for r in results],
            "video": None if video_error else video, "video_error": video_error,
            "sampler": ",".join(sorted({r["sampler"] for r in results})),
            "device": device, "executor": executor, "shards": n,
            "retried": len(ex.retried),
            "batch": max(1, min(batch or DEFAULT_BATCH,
                                max((len(j.seeds) for j in jobs), default=1))),
            "control_steps": steps,
            "policy_ms_per_step": 1e3 * sum(t["policy_s"] for t in timings) / max(1, steps),
            "sim_ms_per_step": 1e3 * sum(t["sim_s"] for t in timings) / max(1, steps),
            "seconds": time.perf_counter() - start}


@dataclass(frozen=True)
class EvalConfig:
    """What ``kinbi eval`` runs: the arguments of :func:`evaluate` as one object.

    Attributes:
        checkpoint: the checkpoint directory (``kinbi train`` output).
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
    """

    checkpoint: Path
    episodes: int
    seed: int = 0
    task: str | None = None
    backend: str | None = None
    transform: str | None = None
    workers: int = 1
    action_horizon: int | None = None
    video: Path | None = None
    video_size: tuple[int, int] = (640, 480)
    options: SamplerOptions = DEFAULT_OPTIONS
    device: str = "cpu"
    batch: int | None = None
    horizon: int | None = None
    pose_limits: str = "thesis"
    arm: str | None = None
    executor: str = "local"
    ray_address: str | None = None
    journal: Path | None = None

    def evaluate(self) -> dict:
        """:func:`evaluate` with these arguments (the transform parsed)."""
        return evaluate(self.checkpoint, self.episodes, seed=self.seed, task=self.task,
                        backend=self.backend, transform=parse_transform(self.transform),
                        workers=self.workers, action_horizon=self.action_horizon,
                        video=self.video, video_size=self.video_size, options=self.options,
                        device=self.device, batch=self.batch, horizon=self.horizon,
                        pose_limits=self.pose_limits, arm=self.arm, executor=self.executor,
                        ray_address=self.ray_address, journal=self.journal)
