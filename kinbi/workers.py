"""Processes and signals: workers that end with their parent, writes that signals do not
cut in half.

:func:`die_with_parent` (run first in every pool worker) asks Linux to send the worker
SIGTERM when its parent dies, even by SIGKILL, so that no worker is left running after its
command; :func:`stop_pool` ends a pool at once (cancelled work, terminated workers) for a
command that is interrupted; :func:`signals_deferred` holds SIGINT and SIGTERM back during
a write (an HDF5 index, a checkpoint) and delivers them right after it, so an interrupt
never lands inside the HDF5 library or between a file and the index that names it.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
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


WATCH_SECONDS = 0.5
"""How often :func:`exit_without` looks for its process."""


def exit_without(pid: int) -> None:
    """This process exits (status 1, at once) within :data:`WATCH_SECONDS` of process
    ``pid`` ending, killed outright included: a daemon thread watches it."""
    def watch() -> None:
        while True:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                os._exit(1)
            except PermissionError:
                pass  # alive, someone else's
            time.sleep(WATCH_SECONDS)
    threading.Thread(target=watch, daemon=True, name=f"exit-without-{pid}").start()


def stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and terminate the workers now (an interrupted command:
    running episodes are lost, finished ones are already written)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    results = getattr(pool, "_result_queue", None)  # shutdown forgets it
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5)
    for process in processes:  # a worker that ignored SIGTERM (or was slow to die of it)
        if process.is_alive():
            process.kill()
            process.join(timeout=5)
    _release_result_pipe(results)


def _release_result_pipe(results: object) -> None:
    """Close this process's writing end of a pool's result pipe ``results`` (a
    ``SimpleQueue``; its workers are dead now), so that the pool's manager thread, which
    the interpreter joins at exit, never waits for ever on a result that a terminated
    worker was half-way through writing: its read ends in end-of-file, which it takes for
    a broken pool, and it exits. (Seen under load, about once in 50 SIGTERMs: the manager
    blocked in ``recv``, the interrupted command hung at exit.)"""
    writer = getattr(results, "_writer", None)
    if writer is not None and not writer.closed:
        writer.close()


@contextlib.contextmanager
def stopped_on_exit_by_error(pool: ProcessPoolExecutor) -> Iterator[ProcessPoolExecutor]:
    """``pool`` for a ``with`` block inside the pool's own: leaving by an exception (Ctrl-C,
    SIGTERM, an error) ends the workers at once (:func:`stop_pool`) instead of letting the
    pool's exit wait for their running tasks, which may take the whole run."""
    try:
        yield pool
    except BaseException:
        stop_pool(pool)
        raise


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """SIGINT and SIGTERM received inside the block are delivered when it ends (to the
    handlers in force before it); outside the main thread, nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in before:
        signal.signal(s, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)
        if held:
            signal.raise_signal(held[0])
