"""Collection throughput and memory: episodes per minute and peak RSS for W workers.

The resident set size of the collecting process and of each worker is sampled every
0.1 s from ``/proc`` (Linux); a collection whose memory grows with the number of episodes
would show a larger peak for more episodes.
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path

from kinbi.data.collect import CollectConfig, collect


def _rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/task/{p}/children") as f:
                kids = [int(k) for k in f.read().split()]
        except OSError:
            kids = []
        out.extend(kids)
        todo.extend(kids)
    return out


class PeakRSS:
    """Samples the RSS of this process and of its descendants in a background thread."""

    def __init__(self, period: float = 0.1):
        self.period = period
        self.parent = 0.0
        self.worker = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        me = os.getpid()
        while not self._stop.is_set():
            self.parent = max(self.parent, _rss_mb(me))
            for kid in _descendants(me):
                self.worker = max(self.worker, _rss_mb(kid))
            self._stop.wait(self.period)

    def __enter__(self) -> PeakRSS:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def bench_collect(task: str, episodes: int, workers: int, backend: str = "osc",
                  executor: str = "local", ray_address: str | None = None) -> dict:
    """Collect ``episodes`` demonstrations into a temporary file on ``executor``
    (:mod:`kinbi.exec`; Ray already started, :func:`kinbi.bench.executors.ray_started`,
    or its start-up is timed too); time, memory and the executor's overhead per shard
    (one episode a shard)."""
    from kinbi.bench.executors import shard_overhead_ms

    with tempfile.TemporaryDirectory() as tmp, PeakRSS() as rss:
        out = Path(tmp) / f"{task}.hdf5"
        report = collect(CollectConfig(task, episodes, out, workers=workers,
                                       backend=backend, executor=executor,
                                       ray_address=ray_address), progress=False)
        size = out.stat().st_size
    overhead = shard_overhead_ms(executor, workers, ray_address)
    return {"task": task, "backend": backend, "workers": workers, "episodes": episodes,
            "executor": executor, "overhead_ms_per_task": overhead,
            "retried": report.retried,
            "tried": report.tried, "seconds": report.seconds,
            "episodes_per_minute": report.episodes_per_minute,
            "peak_rss_parent_mb": rss.parent, "peak_rss_worker_mb": rss.worker,
            "file_mb": size / 2**20, "cpus": os.cpu_count(), "time": time.time()}
