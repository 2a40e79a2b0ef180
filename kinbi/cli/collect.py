"""``kinbi collect``: expert demonstrations into an HDF5 dataset."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any

from kinbi.cli.base import EXIT_INTERRUPTED, EXIT_TERMINATED, Terminated
from kinbi.cli.flags import build, flags_of
from kinbi.data.collect import CollectConfig

COLLECT_FLAGS: Any = flags_of(CollectConfig, help={  # Any to mypy: its fields are made at run time
    "seed": "first episode seed (seeds S, S+1, ...; failed seeds are skipped)",
    "executor": "where the episodes run: local (a pool of --workers processes) or ray "
                "(--workers Ray tasks at once); this process alone writes the file either way",
    "ray_address": "Ray cluster: HOST:PORT of its head, or auto (the cluster this machine "
                   "joined with ray start); default: a private Ray on this machine, on "
                   "127.0.0.1 only"})
"""CollectConfig's flags, three with the command line's own words."""


@dataclass(frozen=True)
class Collect(COLLECT_FLAGS):
    """Collect expert demonstrations into an HDF5 dataset (crash-safe, resumable)."""

    quiet: bool = False
    RESUMABLE = (("out", False),)

    def run(self) -> int:
        from kinbi.data.collect import collect

        config = build(self, CollectConfig)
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
        past = f", {r.dropped} finished past the target and not kept" if r.dropped else ""
        print(f"{self.out}: {r.kept} demonstrations ({r.failures} failed of {r.tried} "
              f"tried); {r.new_episodes} episodes run in {r.seconds:.1f} s "
              f"({r.episodes_per_minute:.1f} episodes/min){past}")
        return 0
