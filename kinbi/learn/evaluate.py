"""Policy evaluation: batched rollouts, success rate with a Wilson 95 % interval.

:func:`run_evaluation` takes one :class:`~kinbi.learn.eval_config.EvalConfig` (what
``kinbi eval`` parses, what a study's eval step builds) and returns an :class:`EvalResult`
(:meth:`EvalResult.to_json`: the record ``kinbi eval --json`` and the eval steps write);
:func:`evaluate` is its keyword form, returning the record.

Episodes use seeds ``seed, seed + 1, …``; each runs until success or the task's horizon.
A process runs ``batch`` episodes in lockstep, each in its own env
(:mod:`kinbi.learn.rollouts`): at every control step one sampler call predicts for all
live episodes that need a chunk, and a finished episode's slot takes the next seed. Every
episode keeps its own seed and its own ``torch.Generator``, and the samplers compute each
row from that row alone (bit for bit: :mod:`kinbi.learn.inference`), so an episode's
actions, length and outcome do not depend on ``batch`` or on which episodes share its
batch. The seeds are split into shards, each batched in one process (:mod:`kinbi.exec`:
``workers`` local processes, or Ray tasks on a cluster), each carrying the config, and
the one aggregator in the calling process gathers them.
``transform`` moves the whole scene (rig and objects; the world frame stays), for
invariance studies: a policy that only sees world-frame observations must generalise to
it, an equivariant one (ActionFlow's sampler: its chunk moves with the scene) does so by
construction. ``video``: the first episode (seed ``seed``) is recorded as an mp4
(:mod:`kinbi.learn.video`; with several workers by the one that runs that seed); a video
that cannot be written (a full disk) is dropped and the rollouts go on: the result's
``video`` is then None and ``video_error`` says why. ``journal``: a directory where every
finished shard is kept, so that an interrupted evaluation run again with the same config
rolls out only the seeds it had not finished.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.exec import Executor
from kinbi.ik.targets import POSE_LIMITS
from kinbi.learn.devices import resolve_device
from kinbi.learn.eval_config import (
    DEFAULT_BATCH,
    EvalConfig,
    parse_transform,
    scene_transform,
    transform_entries,
)
from kinbi.learn.rollouts import RolloutJob, roll_out

__all__ = ["DEFAULT_BATCH", "EvalConfig", "EvalResult", "RolloutJob", "evaluate",
           "parse_transform", "run_evaluation", "wilson_interval"]


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for z = 1.96); its ends are
    exactly 0 at no success and 1 at all successes (the formula's value, which rounding
    would otherwise put a hair inside)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (0.0 if successes == 0 else max(0.0, centre - half),
            1.0 if successes == n else min(1.0, centre + half))


@dataclass(frozen=True)
class EvalResult:
    """What an evaluation measured (:func:`run_evaluation`). Per-episode fields hold one
    entry per seed, in seed order.

    Attributes:
        checkpoint: the config's checkpoint, as text.
        task, arm, action_horizon, pose_limits: the config's (None: the checkpoint's).
        episodes: episodes rolled out (journaled ones included).
        success_rate: successes / episodes.
        ci95: the Wilson 95 % interval of the rate (:func:`wilson_interval`).
        seeds, success, lengths: per episode: its seed, whether it succeeded, its control
            steps.
        failures: per episode, why it failed as the task reports it (None: success).
        actions_sha256: per episode, the SHA-256 of the actions it executed (float64
            bytes), to compare runs episode by episode.
        video: the mp4 written (None: none asked for, or dropped).
        video_error: why the video was dropped (None: it was not).
        sampler: the samplers that ran, comma-separated.
        device: where the policy ran (on Ray: the nodes' devices, comma-separated).
        executor: the executor's name.
        shards: shards rolled out by this run (not those taken from the journal).
        retried: shards run again after their worker was lost.
        batch: episodes in lockstep per process, at most.
        control_steps: control steps of all episodes, journaled ones included.
        policy_ms_per_step, sim_ms_per_step: time in the policy and in simulation per
            episode and control step [ms].
        seconds: the evaluation's wall-clock time [s].
    """

    checkpoint: str
    task: str | None
    arm: str | None
    episodes: int
    action_horizon: int | None
    success_rate: float
    ci95: tuple[float, float]
    seeds: tuple[int, ...]
    success: tuple[bool, ...]
    lengths: tuple[int, ...]
    failures: tuple[str | None, ...]
    pose_limits: str
    actions_sha256: tuple[str, ...]
    video: str | None
    video_error: str | None
    sampler: str
    device: str
    executor: str
    shards: int
    retried: int
    batch: int
    control_steps: int
    policy_ms_per_step: float
    sim_ms_per_step: float
    seconds: float

    def to_json(self) -> dict:
        """The record: every field by name, in the order above, sequences as lists."""
        return {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v
                for f in fields(self)}


def _journal_key(config: EvalConfig) -> dict:
    """What a journal entry must share with an evaluation to stand for its episodes: the
    config's fields that per-episode results depend on (not the seeds, whether a video is
    recorded, the batch, nor where the shards ran), and the video's size (the first shard
    records the video: a journal of another size is not taken for it), as JSON."""
    key = {"checkpoint": str(config.checkpoint), "task": config.task,
           "backend": config.backend, "transform": transform_entries(config.transform),
           "action_horizon": config.action_horizon, "video_size": config.video_size,
           "options": asdict(config.options), "device": config.device,
           "horizon": config.horizon, "pose_limits": config.pose_limits, "arm": config.arm}
    return json.loads(json.dumps(key))


def _journaled(journal: Path | None, config: EvalConfig) -> list[tuple[list[dict], dict]]:
    """The shards of ``config`` that a journal holds from an earlier, interrupted run."""
    if journal is None or not journal.is_dir():
        return []
    want, out = _journal_key(config), []
    for path in sorted(journal.glob("shard-*.json")):
        try:
            entry = json.loads(path.read_text())
        except ValueError:  # never half-written (atomic); unreadable: its seeds run again
            continue
        if entry.get("job") == want:
            out.append((entry["rows"], entry["timing"]))
    return out


def _journal(journal: Path, config: EvalConfig, rows: list[dict], timing: dict) -> None:
    """One finished shard, written atomically: a rerun of the evaluation keeps it."""
    from kinbi.outputs import write_text_atomic

    journal.mkdir(parents=True, exist_ok=True)
    name = f"shard-{rows[0]['seed']:012d}-{len(rows)}.json"
    write_text_atomic(journal / name, json.dumps(
        {"job": _journal_key(config), "rows": rows, "timing": timing}))


def _checked(config: EvalConfig) -> tuple[EvalConfig, Executor]:
    """``config`` checked before any rollout (its device resolved where the shards run
    here) and the executor its shards run on."""
    from kinbi.exec import make_executor

    scene_transform(config.transform)  # a malformed transform text fails first
    if config.arm is not None:
        from kinbi.robots.rig import split_arms
        from kinbi.robots.spec import get_arm

        for name in split_arms(config.arm):  # an unknown arm fails before any rollout
            get_arm(name)
    if config.episodes < 1 or config.workers < 1:
        raise ConfigError("episodes and workers must be >= 1")
    if config.batch is not None and config.batch < 1:
        raise ConfigError(f"batch must be >= 1, got {config.batch}")
    if config.pose_limits not in POSE_LIMITS:
        raise UnknownNameError("pose limits", config.pose_limits, POSE_LIMITS)
    ex = make_executor(config.executor, config.workers, config.ray_address,
                       context="forkserver")
    if ex.runs_here:  # an unavailable device fails before any rollout
        config = replace(config, device=str(resolve_device(config.device)))
    return config, ex


def _result(config: EvalConfig, rows: list[dict], timings: list[dict], ex: Executor,
            jobs: list[RolloutJob], seconds: float) -> EvalResult:
    """The result of ``rows`` (one per seed, in order) and the shards' ``timings``."""
    wins = sum(r["success"] for r in rows)
    steps = sum(t["control_steps"] for t in timings)
    video_error = next((t["video_error"] for t in timings if t.get("video_error")), None)
    device = config.device if ex.runs_here else \
        ",".join(sorted({r.get("device", config.device) for r in rows}))
    return EvalResult(
        checkpoint=str(config.checkpoint), task=config.task, arm=config.arm,
        episodes=len(rows), action_horizon=config.action_horizon,
        success_rate=wins / len(rows), ci95=wilson_interval(wins, len(rows)),
        seeds=tuple(r["seed"] for r in rows), success=tuple(r["success"] for r in rows),
        lengths=tuple(r["length"] for r in rows),
        failures=tuple(r["failure"] for r in rows), pose_limits=config.pose_limits,
        actions_sha256=tuple(r["actions_sha256"] for r in rows),
        video=None if video_error or config.video is None else str(config.video),
        video_error=video_error, sampler=",".join(sorted({r["sampler"] for r in rows})),
        device=device, executor=config.executor, shards=len(jobs), retried=len(ex.retried),
        batch=max(1, min(config.batch or DEFAULT_BATCH,
                         max((len(j.seeds) for j in jobs), default=1))),
        control_steps=steps,
        policy_ms_per_step=1e3 * sum(t["policy_s"] for t in timings) / max(1, steps),
        sim_ms_per_step=1e3 * sum(t["sim_s"] for t in timings) / max(1, steps),
        seconds=seconds)


def run_evaluation(config: EvalConfig) -> EvalResult:
    """The success rate of ``config.checkpoint`` over ``config.episodes`` seeded rollouts
    (module doc; the fields: :class:`~kinbi.learn.eval_config.EvalConfig`). The results
    do not depend on the executor, the workers or the batch."""
    config, ex = _checked(config)
    seeds = config.seeds
    start = time.perf_counter()
    journal = None if config.journal is None else Path(config.journal)
    rows_by_seed: dict[int, dict] = {}
    timings = []
    wanted = set(seeds)
    for rows, timing in _journaled(journal, config):
        if any(r["seed"] in wanted and r["seed"] not in rows_by_seed for r in rows):
            rows_by_seed.update({r["seed"]: r for r in rows if r["seed"] in wanted})
            timings.append(timing)
    todo = [s for s in seeds if s not in rows_by_seed]
    n = ex.shard_count(len(todo), config.batch or DEFAULT_BATCH) if todo else 0
    # the first seed (and the video) go to the first shard
    jobs = [RolloutJob(config, tuple(todo[i::n]), video=config.seed in todo[i::n])
            for i in range(n)]
    if jobs:
        with ex:
            for _, (rows, timing) in ex.as_completed_map(
                    roll_out, [(j,) for j in jobs], ex.shard_resources(config.device)):
                if journal is not None:
                    _journal(journal, config, rows, timing)
                rows_by_seed.update({r["seed"]: r for r in rows})
                timings.append(timing)
    return _result(config, [rows_by_seed[s] for s in seeds], timings, ex, jobs,
                   time.perf_counter() - start)


def evaluate(checkpoint: str | Path, episodes: int, **settings) -> dict:
    """:func:`run_evaluation` of ``EvalConfig(checkpoint, episodes, **settings)``, as its
    record (:meth:`EvalResult.to_json`): the keyword form, for scripts."""
    return run_evaluation(EvalConfig(Path(checkpoint), episodes, **settings)).to_json()
