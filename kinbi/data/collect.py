"""Parallel demonstration collection: the waypoint expert in W processes, one writer.

Episode seeds are tried in increasing order from ``seed``, skipping seeds the file already
holds or counted as failed; the dataset ends with the first ``episodes`` successful seeds,
whatever the number of workers and however often the run was interrupted and resumed.
Workers only simulate; the parent process alone writes the file (see
:mod:`kinbi.data.store`), so memory stays flat in the number of episodes.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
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
    """

    task: str
    episodes: int
    out: Path
    workers: int = 1
    seed: int = 0
    backend: str = "osc"
    arm: str = "panda"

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

    @property
    def episodes_per_minute(self) -> float:
        return 60.0 * self.new_episodes / self.seconds if self.seconds > 0 else 0.0


# worker process state: one env and expert per process, built once
_ENV = None
_EXPERT = None


def _init_worker(task: str, backend: str, arm: str, pooled: bool = False) -> None:
    global _ENV, _EXPERT
    import warnings

    if pooled:
        from kinbi.workers import die_with_parent

        die_with_parent(ignore_sigint=True)

    from kinbi.tasks import make_task
    from kinbi.tasks.expert import WaypointExpert

    warnings.filterwarnings("ignore", module="qpsolvers")
    _ENV = make_task(task, backend=backend, arm=arm)
    _EXPERT = WaypointExpert(_ENV)


def _run_episode(seed: int) -> EpisodeRecord | FailedEpisode:
    return record_expert_episode(_ENV, _EXPERT, seed)


def _stop_on_error(pool, kind) -> bool:
    """(An ExitStack exit function, run before the pool's own exit.) When the collection is
    leaving by an exception ``kind`` (Ctrl-C, SIGTERM, an error), end the workers at once
    instead of waiting for their running episodes. Never swallows the exception."""
    if kind is not None:
        from kinbi.workers import stop_pool

        stop_pool(pool)
    return False


def collect(config: CollectConfig, progress: bool = True) -> CollectReport:
    """Collect until the file holds ``config.episodes`` demonstrations (see module doc)."""
    from tqdm import tqdm

    start = time.perf_counter()
    with contextlib.ExitStack() as stack:
        pool = None
        if config.workers > 1:
            # the workers are forked before the writer opens (and locks) the file, so they
            # hold no handle of it; they never fork again (the pool keeps its processes)
            pool = stack.enter_context(ProcessPoolExecutor(
                config.workers, mp_context=multiprocessing.get_context("fork"),
                initializer=_init_worker,
                initargs=(config.task, config.backend, config.arm, True)))
            stack.push(lambda kind, exc, tb, pool=pool: _stop_on_error(pool, kind))
            for ready in [pool.submit(time.sleep, 0.05) for _ in range(config.workers)]:
                ready.result()
        writer = stack.enter_context(DatasetWriter(config.out, config.env_args()))
        target = config.episodes
        if len(writer.kept) > target:
            raise DatasetError(f"{config.out}: holds {len(writer.kept)} demonstrations, more "
                               f"than --episodes {target}; nothing changed")
        tried = writer.tried
        limit = len(tried) + MAX_TRIES_FACTOR * (target - len(writer.kept)) + 10

        def seeds():
            s = config.seed
            while True:
                if s not in tried:
                    yield s
                s += 1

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

        def give_up() -> bool:
            return len(writer.tried) >= limit

        if config.workers == 1:
            _init_worker(config.task, config.backend, config.arm)
            while len(writer.kept) < target and not give_up():
                store(_run_episode(next(next_seed)))
        else:
            running: set[Future] = set()
            while True:
                while (len(running) < config.workers and len(writer.kept) < target
                       and len(writer.tried) + len(running) < limit):
                    running.add(pool.submit(_run_episode, next(next_seed)))
                if not running:
                    break
                finished, running = wait(running, return_when=FIRST_COMPLETED)
                for future in finished:
                    store(future.result())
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
                             damaged=tuple(writer.damaged))
