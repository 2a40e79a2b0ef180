"""What every ``kinbi`` command shares: exit statuses, the SIGTERM exception, JSON results."""

from __future__ import annotations

from pathlib import Path

from kinbi.outputs import write_json_atomic

EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
"""128 + SIGINT, as a shell reports Ctrl-C."""
EXIT_TERMINATED = 143
"""128 + SIGTERM."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C so that every command stops the same
    way (workers ended, files consistent) and exits with 143."""


def on_sigterm(signum, frame):
    raise Terminated()


def write_json(path: Path | None, payload: dict) -> None:
    """``payload`` as JSON at ``path`` (None: nowhere)."""
    if path is not None:
        write_json_atomic(path, payload)  # an existing file is never left half-written
