"""Parallel demonstration collection: the waypoint expert in W processes, one writer.

Episode seeds are tried in increasing order from ``seed``, skipping seeds the file already
holds or counted as failed; the dataset ends with the first ``episodes`` successful seeds,
whatever the number of workers and however often the run was interrupted and resumed.
Workers only simulate, one episode per shard (:mod:`kinbi.exec`: a local process pool or
Ray tasks on a cluster); the driver process alone writes the file (see
:mod:`kinbi.data.store`), so memory stays flat in the number of episodes, and an episode
whose worker or node died runs again elsewhere without anything written twice.
"""

from __future__ import annotations

import contextlib
import re
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import mujoco

import kinbi
from kinbi.data.records import EpisodeRecord, FailedEpisode, record_expert_episode
from kinbi.data.store import DatasetError, DatasetWriter
from kinbi.errors import ConfigError, UnknownNameError

MAX_TRIES_FACTOR = 3
"""A run gives up after trying ``3 n + 10`` new seeds for n missing demonstrations (an
expert that mostly fails); what it collected stays in the file."""


@dataclass(frozen=True)
class CollectConfig:
    """What ``kinbi collect`` runs.

    Attributes:
        task: registered task name.
        episodes: successful demonstrations the file must hold at the end.
        out: the HDF5 file (resumed if it exists).
        workers: simulation processes.
        seed: the first episode seed.
        backend: PoseTracker backend (``osc`` or ``ik``).
        arm: arm type of both arms.
        executor: where the episodes run (:mod:`kinbi.exec`): ``local`` (this process
            or a local pool of ``workers`` processes) or ``ray`` (``workers`` Ray tasks at
            once, one CPU and one episode each; the file is written here either way).
        ray_address: the Ray cluster (``None``: a private one on this machine).
    """

    task: str
    episodes: int
    out: Path
    workers: int = 1
    seed: int = 0
    backend: str = "osc"
    arm: str = "panda"
    executor: str = "local"
    ray_address: str | None = None

    def __post_init__(self) -> None:
        from kinbi.ik.tracker import BACKENDS
        from kinbi.robots.spec import list_arms
        from kinbi.tasks import list_tasks

        if self.task not in list_tasks():
            raise UnknownNameError("task", self.task, list_tasks())
        if self.backend not in BACKENDS:
            raise UnknownNameError("tracker backend", self.backend, BACKENDS)
        if self.arm not in list_arms():
            raise UnknownNameError("robot", self.arm, list_arms())
        if self.episodes < 1 or self.workers < 1 or self.seed < 0:
            raise ConfigError("--episodes and --workers must be >= 1 and --seed >= 0")
        from kinbi.exec import check_executor

        check_executor(self.executor, self.ray_address)

    def env_args(self) -> dict:
        """What the data was made with (robomimic's ``env_args`` plus kinbi's fields)."""
        return {"env_name": self.task, "type": "kinbi", "task": self.task,
                "backend": self.backend, "arm": self.arm,
                "env_kwargs": {"backend": self.backend, "arm": self.arm},
                "kinbi_version": kinbi.__version__, "mujoco_version": mujoco.__version__}


@dataclass(frozen=True)
class CollectReport:
    kept: int
    tried: int
    failures: int
    seconds: float
    new_episodes: int
    damaged: tuple[str, ...] = ()
    """Part files found damaged or missing on resume; their seeds ran again."""
    retried: int = 0
    """Episodes that ran again because their worker process or node died."""
    dropped: int = 0
    """Episodes this run finished past the target (several workers: those still running
    when the last demonstration needed came in), counted in ``new_episodes``, not kept."""

    @property
    def episodes_per_minute(self) -> float:
        return 60.0 * self.new_episodes / self.seconds if self.seconds > 0 else 0.0


# worker process state: one env and expert per process and (task, backend, arm), built
# by the first episode a worker runs and kept for the next ones
_WORKER: dict[tuple[str, str, str], tuple] = {}


def _worker_env(task: str, backend: str, arm: str) -> tuple:
    key = (task, backend, arm)
    if key not in _WORKER:
        import warnings

        from kinbi.tasks import make_task
        from kinbi.tasks.expert import WaypointExpert

        warnings.filterwarnings("ignore", module="qpsolvers")
        _WORKER.clear()
        env = make_task(task, backend=backend, arm=arm)
        _WORKER[key] = (env, WaypointExpert(env))
    return _WORKER[key]


def run_episode(task: str, backend: str, arm: str, seed: int
                ) -> EpisodeRecord | FailedEpisode:
    """(A shard.) The expert's episode ``seed`` of ``task``, in whatever process runs it."""
    env, expert = _worker_env(task, backend, arm)
    return record_expert_episode(env, expert, seed)


def first_seed(writer: DatasetWriter) -> int | None:
    """The seed a resumed file's collection began at (None for a new file): the one the
    file records, else (a file from before kinbi recorded it) the lowest seed it tried,
    its damaged parts' seeds included. A file begun at another seed than ``--seed`` was
    made by another command; continuing it would give a dataset neither command
    describes. (The lowest seed tried is only a guess: W workers finish out of order, so a
    collection killed while its first seed ran holds later seeds but not the first.)"""
    if writer.begun_at is not None:
        return writer.begun_at
    seeds = set(writer.tried)
    for part in writer.damaged:
        found = re.search(r"seed_(\d+)\.hdf5", part)
        if found:
            seeds.add(int(found.group(1)))
    return min(seeds) if seeds else None


def collect(config: CollectConfig, progress: bool = True) -> CollectReport:
    """Collect until the file holds ``config.episodes`` demonstrations (see module doc)."""
    from tqdm import tqdm

    from kinbi.exec import make_executor

    start = time.perf_counter()
    _WORKER.clear()  # this process's episodes (one worker) run on a new env, as ever
    with contextlib.ExitStack() as stack:
        # local workers are forked before the writer opens (and locks) the file, so they
        # hold no handle of it (a pool that broke is replaced by one forked later: its
        # workers inherit the lock's descriptor, which the writer still unlocks itself)
        executor = stack.enter_context(make_executor(
            config.executor, config.workers, config.ray_address, context="fork",
            ignore_sigint=True))
        writer = stack.enter_context(DatasetWriter(config.out, config.env_args()))
        target = config.episodes
        if len(writer.kept) > target:
            raise DatasetError(f"{config.out}: holds {len(writer.kept)} demonstrations, more "
                               f"than --episodes {target}; nothing changed")
        tried = writer.tried
        first = first_seed(writer)
        if first is not None and first != config.seed:
            raise DatasetError(f"{config.out}: holds a collection begun at seed {first}, not "
                               f"--seed {config.seed}; pass --seed {first} to continue it, "
                               "or choose another --out; nothing changed")
        writer.begun_at = config.seed  # recorded with the first episode written
        limit = len(tried) + MAX_TRIES_FACTOR * (target - len(writer.kept)) + 10

        def seeds() -> Iterator[int]:
            s = config.seed
            while True:
                if s not in tried:
                    yield s
                s += 1

        tried_before = len(writer.tried)
        next_seed = seeds()
        bar = tqdm(total=target, initial=min(len(writer.kept), target), unit="ep",
                   desc=f"{config.task} ({config.backend})", disable=not progress)
        new = 0

        def store(result: EpisodeRecord | FailedEpisode) -> None:
            nonlocal new
            writer.add(result)
            new += 1
            if isinstance(result, EpisodeRecord):
                bar.update(1)
            elapsed = time.perf_counter() - start
            bar.set_postfix(success=f"{len(writer.kept) / max(len(writer.tried), 1):.2f}",
                            ep_s=f"{new / elapsed:.2f}")

        def fill() -> None:  # one episode per shard, at most one per worker running
            while (executor.pending < config.workers and len(writer.kept) < target
                   and len(writer.tried) + executor.pending < limit):
                seed = next(next_seed)
                executor.submit(run_episode, (config.task, config.backend, config.arm, seed),
                                tag=seed)

        fill()
        for _, result in executor.as_completed():
            store(result)
            fill()
        bar.close()
        if len(writer.kept) < target:
            raise DatasetError(
                f"{config.out}: the {config.task} expert succeeded in only "
                f"{len(writer.kept)} of {len(writer.tried)} episodes; the file keeps them "
                f"(run again to continue)")
        writer.finalize(keep=target)
        return CollectReport(kept=len(writer.kept), tried=len(writer.tried),
                             failures=len(writer.failed),
                             seconds=time.perf_counter() - start, new_episodes=new,
                             damaged=tuple(writer.damaged), retried=len(executor.retried),
                             dropped=max(0, new - (len(writer.tried) - tried_before)))
