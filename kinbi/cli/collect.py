"""``kinbi collect``: expert demonstrations into an HDF5 dataset."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from kinbi.cli.base import EXIT_INTERRUPTED, EXIT_TERMINATED, Terminated


@dataclass(frozen=True)
class Collect:
    """Collect expert demonstrations into an HDF5 dataset (crash-safe, resumable)."""

    task: str
    episodes: int
    """successful demonstrations the file holds at the end"""
    out: Path
    workers: int = 1
    seed: int = 0
    """first episode seed (seeds S, S+1, ...; failed seeds are skipped)"""
    backend: str = "osc"
    arm: str = "panda"
    executor: str = "local"
    """where the episodes run: local (a pool of --workers processes) or ray (--workers Ray
    tasks at once); this process alone writes the file either way"""
    ray_address: str | None = None
    """Ray cluster: HOST:PORT of its head, or auto (the cluster this machine joined with
    ray start); default: a private Ray on this machine, on 127.0.0.1 only"""
    quiet: bool = False
    RESUMABLE = (("out", False),)

    def run(self) -> int:
        from kinbi.data.collect import CollectConfig, collect

        config = CollectConfig(self.task, self.episodes, self.out, self.workers, self.seed,
                               self.backend, self.arm, self.executor, self.ray_address)
        try:
            r = collect(config, progress=not self.quiet)
        except KeyboardInterrupt as exc:
            print(f"kinbi: interrupted: {self.out} keeps every finished episode; run the same "
                  "command again to continue", file=sys.stderr)
            return EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED
        for part in r.damaged:
            print(f"{self.out}: damaged part {part} skipped; its seed ran again",
                  file=sys.stderr)
        if r.retried:
            print(f"{self.out}: {r.retried} episode(s) ran again after their worker died",
                  file=sys.stderr)
        print(f"{self.out}: {r.kept} demonstrations ({r.failures} failed of {r.tried} "
              f"tried), {r.new_episodes} new in {r.seconds:.1f} s "
              f"({r.episodes_per_minute:.1f} episodes/min)")
        return 0
