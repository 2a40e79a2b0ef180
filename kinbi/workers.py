"""Worker processes that end with the process that started them.

:func:`die_with_parent` (run first in every pool worker) asks Linux to send the worker
SIGTERM when its parent dies, even by SIGKILL, so that no worker is left running after its
command; :func:`stop_pool` ends a pool at once (cancelled work, terminated workers) for a
command that is interrupted.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor

PR_SET_PDEATHSIG = 1


def die_with_parent(ignore_sigint: bool = False) -> None:
    """This process gets SIGTERM when its parent exits (Linux; elsewhere nothing) and dies
    of it. ``ignore_sigint``: Ctrl-C is left to the parent (which then stops this pool
    itself, :func:`stop_pool`), so a worker never dies half-way through handing back a
    result."""
    if ignore_sigint:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent died before prctl took effect
        os._exit(1)


def stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and terminate the workers now (an interrupted command:
    running episodes are lost, finished ones are already written)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5)
