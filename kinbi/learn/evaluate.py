"""Policy evaluation: rollouts, success rate with a Wilson 95 % interval.

Episodes use seeds ``seed, seed + 1, …``; each runs until success or the task's horizon.
``transform`` moves the whole scene (rig and objects; the world frame stays), for
invariance studies: a policy that only sees world-frame observations must generalise to
it, an SE(3)-invariant one does so by construction. ``video``: the first episode (seed
``seed``) is recorded as an mp4 (:mod:`kinbi.learn.video`; with several workers by the one
that runs that seed).
"""

from __future__ import annotations

import math
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError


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
    from kinbi.robots.rig import yaw_pose

    return yaw_pose(x, y, z, np.deg2rad(yaw))


def _rollouts(checkpoint: str, task: str | None, seeds: list[int], backend: str | None,
              transform: tuple[float, ...] | None, action_horizon: int | None = None,
              video: str | None = None,
              video_size: tuple[int, int] | None = None,
              compile_sampler: bool = False, native_sampler: bool = True) -> list[dict]:
    """Episodes of ``seeds``; ``video``: record the first of them to this mp4. Each row
    names the sampler that ran the policy's chunks (``sampler``)."""
    import torch

    from kinbi.learn.checkpoint import load_policy
    from kinbi.learn.policies.base import sampler_in_use
    from kinbi.learn.runner import PolicyRunner
    from kinbi.tasks import make_task

    # batch-1 inference is as fast on one thread as on two here (fm chunk 46 vs 50 ms), and
    # a second thread that has to wait for a busy core makes every chunk seconds long
    torch.set_num_threads(1)
    bundle = load_policy(checkpoint)
    bundle.policy.compile_sampler = compile_sampler
    if hasattr(bundle.policy, "native_sampler"):
        bundle.policy.native_sampler = native_sampler
    args = bundle.env_args
    T = pin.SE3.Identity() if transform is None else pin.SE3(
        np.asarray(transform[:9]).reshape(3, 3), np.asarray(transform[9:]))
    env = make_task(task or args["task"], backend=backend or args["backend"], arm=args["arm"],
                    action_mode="delta" if bundle.policy.form == "vector" else "pose",
                    global_transform=T)
    runner = PolicyRunner(bundle, env, action_horizon=action_horizon)
    recorder = None
    if video is not None and seeds:
        from kinbi.learn.video import DEFAULT_SIZE, EpisodeVideo
        from kinbi.tasks.base import CONTROL_DT

        recorder = EpisodeVideo(video, env, 1.0 / CONTROL_DT, video_size or DEFAULT_SIZE)
    out = []
    try:
        for seed in seeds:
            start = time.perf_counter()
            env.reset(seed=seed)
            runner.reset(seed)
            if recorder is not None:
                recorder.frame(env)
            success = False
            while True:
                _, _, terminated, truncated, info = env.step(runner.act())
                if recorder is not None:
                    recorder.frame(env)
                if terminated or truncated:
                    success = bool(info["success"])
                    break
            if recorder is not None:
                recorder.close()
                recorder = None
            out.append({"seed": seed, "success": success, "length": env.steps,
                        "seconds": time.perf_counter() - start,
                        "sampler": sampler_in_use(bundle.policy)})
    finally:
        if recorder is not None:
            recorder.discard()
    return out


def evaluate(checkpoint: str | Path, episodes: int, seed: int = 0, task: str | None = None,
             backend: str | None = None, transform: pin.SE3 | None = None,
             workers: int = 1, action_horizon: int | None = None,
             video: str | Path | None = None,
             video_size: tuple[int, int] | None = None,
             compile_sampler: bool = False, native_sampler: bool = True) -> dict:
    """Success rate of a checkpoint over ``episodes`` seeded rollouts (see module doc).

    ``action_horizon``: actions executed per predicted chunk (default: the policy's T_a).
    ``video``: mp4 of the first episode (seed ``seed``), frames of ``video_size`` (width,
    height; default 640x480). ``compile_sampler``: see
    :attr:`kinbi.learn.policies.base.Policy.compile_sampler`; ``native_sampler``: ActionFlow
    and noIPA sample with their C sampler where it can be built
    (:attr:`~kinbi.learn.policies.actionflow.ActionFlowPolicy.native_sampler`; False: the
    torch sampler). ``sampler`` in the result: the samplers that ran, comma-separated.
    """
    if episodes < 1 or workers < 1:
        raise ConfigError("episodes and workers must be >= 1")
    seeds = list(range(seed, seed + episodes))
    T = None if transform is None else (*transform.rotation.ravel(), *transform.translation)
    start = time.perf_counter()
    video = None if video is None else str(video)
    if workers == 1:
        results = _rollouts(str(checkpoint), task, seeds, backend, T, action_horizon,
                            video=video, video_size=video_size,
                            compile_sampler=compile_sampler, native_sampler=native_sampler)
    else:
        chunks = [seeds[i::workers] for i in range(workers)]  # the first seed: worker 0
        context = multiprocessing.get_context("forkserver")
        with ProcessPoolExecutor(workers, mp_context=context) as pool:
            parts = pool.map(_rollouts, [str(checkpoint)] * workers, [task] * workers,
                             chunks, [backend] * workers, [T] * workers,
                             [action_horizon] * workers,
                             [video] + [None] * (workers - 1), [video_size] * workers,
                             [compile_sampler] * workers, [native_sampler] * workers)
            results = sorted((r for p in parts for r in p), key=lambda r: r["seed"])
    wins = sum(r["success"] for r in results)
    lo, hi = wilson_interval(wins, len(results))
    return {"checkpoint": str(checkpoint), "task": task, "episodes": len(results),
            "action_horizon": action_horizon,
            "success_rate": wins / len(results), "ci95": [lo, hi],
            "seeds": [r["seed"] for r in results], "success": [r["success"] for r in results],
            "lengths": [r["length"] for r in results], "video": video,
            "sampler": ",".join(sorted({r["sampler"] for r in results})),
            "seconds": time.perf_counter() - start}
