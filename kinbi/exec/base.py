"""The executor interface: shards in, results out as they complete, lost shards retried.

A *shard* is one call ``fn(*args)`` of a module-level function (a few episode seeds, a
batch of rollouts, a study step) that runs in a worker and returns a picklable result.
An :class:`Executor` keeps at most ``workers`` shards running, hands their results back
in the order they finish (:meth:`Executor.as_completed`), and runs a shard again, up to
``retries`` times, when the process or machine that ran it died (:class:`WorkerLost`);
an exception the shard itself raises is never retried: it reaches the caller as it was.
The caller (collection's single HDF5 writer, evaluation's single aggregator, the study
scheduler) stays in the driver and sees every shard's result exactly once.

Executors differ only below this interface (:mod:`kinbi.exec.local`: this process or a
process pool; :mod:`kinbi.exec.ray`: Ray tasks on a cluster), so what runs above it is
one code path. The package depends only on :mod:`kinbi.errors` and :mod:`kinbi.workers`.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Hashable, Iterator, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Literal, cast

from kinbi.errors import ConfigError, KinbiError

DEFAULT_RETRIES = 3
"""Times a shard runs again after its worker died before the run gives up."""


class ExecutorError(KinbiError):
    """A shard was lost more often than the retries allow, or an executor cannot start."""


class MissingExtraError(KinbiError, ImportError):
    """An optional dependency (a ``pip install kinbi[EXTRA]`` extra) is not installed."""


class WorkerLost(Exception):
    """(Raised by an executor's backend, caught by :class:`Executor`.) The process or node
    running a shard died before the shard finished; the shard can run again elsewhere."""


@dataclass(frozen=True)
class Resources:
    """What one shard holds while it runs: ``cpus`` cores and ``gpus`` accelerators (a Ray
    resource request; a local pool runs one shard per process whatever they are)."""

    cpus: float = 1.0
    gpus: float = 0.0


CPU = Resources()


@dataclass
class Shard:
    """A queued or running shard: ``tag`` names it to the caller; ``attempt``: 0 for the
    first run, n for the n-th retry."""

    tag: Hashable
    fn: Callable
    args: tuple
    resources: Resources = CPU
    attempt: int = 0
    handle: Any = None
    first: bool = False
    """Queued ahead of every shard not so marked (:meth:`Executor.submit`)."""
    rank: int = 0
    """Among shards of the same ``first``, queued ahead of those of a higher rank."""


@dataclass(frozen=True)
class Retry:
    """A shard that ran again: its tag, the attempt that was lost and why."""

    tag: Hashable
    attempt: int
    reason: str


@dataclass
class Executor(ABC):
    """Runs shards (module doc). ``workers``: shards running at once; ``retries``: runs
    again per shard after lost workers. Use as a context manager: leaving the block by an
    exception (Ctrl-C, SIGTERM, an error) ends running shards at once."""

    workers: int = 1
    retries: int = DEFAULT_RETRIES
    name: str = field(default="", init=False)
    retried: list[Retry] = field(default_factory=list, init=False)
    """Every shard that ran again, in order (a test or a report reads it)."""
    _queue: deque = field(default_factory=deque, init=False, repr=False)
    _running: list = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.workers < 1 or self.retries < 0:
            raise ConfigError(f"workers must be >= 1 and retries >= 0, got {self.workers} "
                              f"and {self.retries}")

    @property
    def inline(self) -> bool:
        """Shards run in the calling process itself (nothing is pickled)."""
        return False

    @property
    @abstractmethod
    def runs_here(self) -> bool:
        """Every shard runs on this machine, so the devices a shard may use are this
        machine's: a device it lacks is refused before any shard starts."""

    def shard_resources(self, device: str) -> Resources:
        """What one shard that runs torch on ``device`` (``cpu``, ``cuda[:N]``, ``mps``,
        ``auto``) asks for: one core (an executor that places shards by their requests
        asks for more)."""
        return CPU

    # ------------------------------------------------------------------ backend
    def start(self) -> None:  # noqa: B027 -- an optional hook
        """Start the workers now (before the caller opens files a forked worker should
        not inherit, and so that start-up time is not charged to the first shard)."""

    @abstractmethod
    def _launch(self, shard: Shard) -> Any:
        """Start ``shard`` and return a handle for :meth:`_wait`."""

    @abstractmethod
    def _wait(self, handles: list, timeout: float | None) -> list:
        """The handles among ``handles`` that finished (at least one unless ``timeout``
        [s] passed)."""

    @abstractmethod
    def _result(self, shard: Shard) -> Any:
        """The finished shard's result; raises :class:`WorkerLost` when its worker died,
        or the shard's own exception."""

    def _recover(self, lost: list[Shard]) -> None:  # noqa: B027 -- an optional hook
        """After ``lost`` shards lost their workers, before they run again (a broken pool
        is replaced)."""

    def _stop(self) -> None:  # noqa: B027 -- an optional hook
        """End every running shard and the workers now."""

    def close(self) -> None:  # noqa: B027 -- an optional hook
        """Release the workers (the executor cannot run shards afterwards)."""

    def shard_count(self, items: int, per_shard: int) -> int:
        """Shards to split ``items`` into when each holds at most about ``per_shard`` of
        them: one per worker by default (each shard pays a worker's set-up once)."""
        return max(1, min(items, self.workers))

    # ---------------------------------------------------------------- interface
    def submit(self, fn: Callable, args: tuple = (), tag: Hashable = None,
               resources: Resources = CPU, first: bool = False, rank: int = 0) -> None:
        """Queue ``fn(*args)`` (a module-level function, picklable arguments); it starts
        when fewer than ``workers`` shards run. ``tag`` comes back with its result.
        ``first``: ahead of the queued shards submitted without it (after those with it,
        in their order), e.g. a study's evaluations ahead of its remaining trainings, so
        that results land while the rest trains. ``rank``: among shards of the same
        ``first``, ahead of those of a higher rank (e.g. a plan's order of its cells,
        whichever task's data was ready first); equal ranks keep submission order."""
        shard = Shard(tag, fn, tuple(args), resources, first=first, rank=rank)
        key = (not first, rank)
        at = next((i for i, s in enumerate(self._queue) if (not s.first, s.rank) > key),
                  len(self._queue))
        self._queue.insert(at, shard)

    @property
    def pending(self) -> int:
        """Shards queued or running."""
        return len(self._queue) + len(self._running)

    def _dispatch(self) -> None:
        while self._queue and len(self._running) < self.workers:
            shard = self._queue.popleft()
            shard.handle = self._launch(shard)
            self._running.append(shard)

    def as_completed(self, poll: float | None = None) -> Iterator[tuple[Hashable, Any]]:
        """``(tag, result)`` of every queued shard as it finishes, until none is left;
        shards submitted while iterating are included. A shard whose worker died runs
        again (at most ``retries`` times; then :class:`ExecutorError`)."""
        while self.pending:
            self._dispatch()
            handles = [s.handle for s in self._running]
            done = set(map(id, self._wait(handles, poll)))
            finished = [s for s in self._running if id(s.handle) in done]
            lost = []
            for shard in finished:
                self._running.remove(shard)
                try:
                    result = self._result(shard)
                except WorkerLost as exc:
                    lost.append((shard, str(exc) or type(exc).__name__))
                    continue
                yield shard.tag, result
            if lost:
                self._recover([s for s, _ in lost])
            for shard, reason in lost:
                self.retried.append(Retry(shard.tag, shard.attempt, reason))
                if shard.attempt >= self.retries:
                    raise ExecutorError(
                        f"shard {shard.tag!r} lost its worker {shard.attempt + 1} times "
                        f"(last: {reason}); what finished is kept, run again to continue")
                shard.attempt += 1
                shard.handle = None
                self._queue.appendleft(shard)

    def as_completed_map(self, fn: Callable, arglist: Sequence[tuple],
                         resources: Resources = CPU) -> Iterator[tuple[int, Any]]:
        """``(i, fn(*arglist[i]))`` for every i, as the shards finish."""
        for i, args in enumerate(arglist):
            self.submit(fn, args, tag=i, resources=resources)
        yield from cast("Iterator[tuple[int, Any]]", self.as_completed())  # tags: the i's

    def map(self, fn: Callable, arglist: Sequence[tuple], resources: Resources = CPU
            ) -> list:
        """``[fn(*args) for args in arglist]``, run as shards, in the order given."""
        out: dict[int, Any] = dict(self.as_completed_map(fn, arglist, resources))
        return [out[i] for i in range(len(arglist))]

    # ------------------------------------------------------------------ context
    def __enter__(self) -> Executor:
        self.start()
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> Literal[False]:
        try:
            if kind is not None:
                self._queue.clear()
                self._stop()
                self._running.clear()
        finally:
            self.close()
        return False


def overhead_per_shard_ms(executor: Executor, shards: int = 200) -> float:
    """Round-trip time of an empty shard through ``executor`` [ms], its workers already
    started (one warm-up shard per worker first): what a shard costs beyond its work."""
    executor.map(time.sleep, [(0.0,)] * executor.workers)
    t0 = time.perf_counter()
    executor.map(time.sleep, [(0.0,)] * shards)
    return 1e3 * (time.perf_counter() - t0) / shards * executor.workers
