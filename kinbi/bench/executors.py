"""What the executors cost (:mod:`kinbi.exec`): start-up and the overhead of one shard.

:func:`ray_started` starts (or joins) Ray once for a whole benchmark, so that its rows time
the work, not ``ray.init``; :func:`shard_overhead_ms` is the round trip of an empty shard
through an executor of ``workers`` started workers, per worker [ms]: what every episode or
batch of rollouts pays beyond its own work (local, one worker: a function call in this
process; local, several: a process pool's pickling and pipes; ray: a Ray task).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

from kinbi.exec import make_executor, overhead_per_shard_ms


@contextlib.contextmanager
def ray_started(executor: str, workers: int, address: str | None) -> Iterator[float]:
    """For ``executor == "ray"``: Ray started (a private instance with room for
    ``workers`` tasks, or the cluster at ``address``) for the block, which then reuses it;
    yields the start-up time [s] (0 for ``local``)."""
    if executor != "ray":
        yield 0.0
        return
    t0 = time.perf_counter()
    with make_executor("ray", workers, address):
        yield time.perf_counter() - t0


def shard_overhead_ms(executor: str, workers: int, address: str | None = None,
                      shards: int = 200) -> float:
    """Round trip of an empty shard per worker [ms] (module doc)."""
    with make_executor(executor, workers, address, context="fork") as ex:
        return overhead_per_shard_ms(ex, shards)
