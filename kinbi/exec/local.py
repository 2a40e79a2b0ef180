"""Shards on this machine: in this process (one worker) or in a local process pool.

One worker runs every shard inline, in submission order, in the calling process (nothing
is pickled, nothing forked: the path of ``--workers 1``). More workers run them in a
``concurrent.futures`` process pool whose processes end with the driver
(:func:`kinbi.workers.die_with_parent`); a process that dies (killed, out of memory)
breaks the pool: a new pool takes over and the shards that were running on the old one
run again (:class:`~kinbi.exec.base.WorkerLost`). ``context``: how workers start
(``fork``: fast, for simulation-only workers started before files are opened;
``forkserver`` or ``spawn``: clean interpreters, for torch).
"""

from __future__ import annotations

import multiprocessing
import os
import time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field

from kinbi.exec.base import Executor, Shard, WorkerLost


def _init_pool_worker(ignore_sigint: bool, driver: int) -> None:
    import warnings

    from kinbi.workers import die_with_parent, exit_without

    die_with_parent(ignore_sigint=ignore_sigint)
    exit_without(driver)  # under forkserver the parent is the server, not the driver
    warnings.filterwarnings("ignore", module="qpsolvers")


@dataclass
class LocalExecutor(Executor):
    """Shards in this process (``workers == 1``) or a pool of ``workers`` processes (module
    doc). ``ignore_sigint``: pool workers leave Ctrl-C to the driver (which then ends them
    at once), so that a worker never dies half-way through handing back a result."""

    context: str = "forkserver"
    ignore_sigint: bool = False
    _pool: ProcessPoolExecutor | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.name = "local"

    @property
    def inline(self) -> bool:
        return self.workers == 1

    @property
    def runs_here(self) -> bool:
        return True

    def start(self) -> None:
        if self.workers == 1 or self._pool is not None:
            return
        context = multiprocessing.get_context(self.context)
        if self.context == "forkserver":  # the server dies with the driver too
            context.set_forkserver_preload(["__main__", "kinbi.exec.forkserver_guard"])
        self._pool = ProcessPoolExecutor(
            self.workers, mp_context=context,
            initializer=_init_pool_worker, initargs=(self.ignore_sigint, os.getpid()))
        # every worker started and ready now (fork: before the caller opens its files)
        for ready in [self._pool.submit(time.sleep, 0.05) for _ in range(self.workers)]:
            ready.result()

    def _launch(self, shard: Shard):
        if self.workers == 1:
            return shard  # run when its result is asked for: inline, in order
        self.start()
        assert self._pool is not None  # start() made it: workers > 1
        return self._pool.submit(shard.fn, *shard.args)

    def _wait(self, handles: list, timeout: float | None) -> list:
        if self.workers == 1:
            return handles[:1]
        done, _ = wait(handles, timeout=timeout, return_when=FIRST_COMPLETED)
        return list(done)

    def _result(self, shard: Shard):
        if self.workers == 1:
            return shard.fn(*shard.args)
        future: Future = shard.handle
        try:
            return future.result()
        except BrokenProcessPool as exc:
            raise WorkerLost(f"a pool process died ({exc})") from None

    def _recover(self, lost: list[Shard]) -> None:
        """A broken pool fails every shard it held: those still marked running are lost
        as well; all of them run again on a new pool."""
        for shard in list(self._running):
            future: Future = shard.handle
            if future.done() and not future.cancelled() and \
                    not isinstance(future.exception(), BrokenProcessPool):
                continue  # finished before the pool broke: its result is still good
            self._running.remove(shard)
            self._queue.appendleft(shard)
        self._stop()

    def _stop(self) -> None:
        if self._pool is not None:
            from kinbi.workers import stop_pool

            stop_pool(self._pool)
            self._pool = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
