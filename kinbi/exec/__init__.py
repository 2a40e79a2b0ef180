"""Executors: where shards of seeds and study steps run (:mod:`kinbi.exec.base`).

``make_executor("local", workers)`` runs them in this process or a local process pool (the
default, one machine); ``make_executor("ray", workers, address)`` as Ray tasks on a
cluster. Collection, evaluation and the study runner take the executor's name and build
it here, so that both run the same code above the interface.
"""

from __future__ import annotations

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.exec.base import (
    CPU,
    DEFAULT_RETRIES,
    Executor,
    ExecutorError,
    MissingExtraError,
    Resources,
    Retry,
    WorkerLost,
    overhead_per_shard_ms,
)

EXECUTORS = ("local", "ray")


def check_executor(kind: str, address: str | None = None) -> None:
    """A known executor name, Ray installed for ``ray``, an address only with ``ray``."""
    if kind not in EXECUTORS:
        raise UnknownNameError("executor", kind, EXECUTORS)
    if address is not None and kind != "ray":
        raise ConfigError("--ray-address needs --executor ray")
    if kind == "ray":
        from kinbi.exec.ray import import_ray

        import_ray()
        if address is not None:
            check_ray_address(address)


RAY_PROBE_SECONDS = 3.0
"""How long :func:`check_ray_address` waits for a cluster's head to accept a connection."""


def check_ray_address(address: str) -> None:
    """``address`` is ``auto``, or ``[ray://]HOST:PORT`` whose head accepts a TCP connection
    within :data:`RAY_PROBE_SECONDS` (else ExecutorError in one line: Ray's own client
    retries for minutes and logs at length first)."""
    import socket

    if address == "auto":
        return
    text = address.removeprefix("ray://")
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ConfigError(f"--ray-address {address!r}: expected HOST:PORT (or auto)")
    try:
        with socket.create_connection((host.strip("[]"), int(port)),
                                      timeout=RAY_PROBE_SECONDS):
            pass
    except OSError as exc:
        reason = "timed out" if isinstance(exc, TimeoutError) else \
            (exc.strerror or type(exc).__name__).lower()
        raise ExecutorError(f"--ray-address {address}: no Ray cluster there ({reason}); "
                            "start one with `ray start --head` or leave --ray-address out") \
            from None


def make_executor(kind: str = "local", workers: int = 1, address: str | None = None,
                  context: str = "forkserver", retries: int = DEFAULT_RETRIES,
                  ignore_sigint: bool = False) -> Executor:
    """An executor of ``kind`` running ``workers`` shards at once. ``address``: the Ray
    cluster (:mod:`kinbi.exec.ray`); ``context``, ``ignore_sigint``: how local pool
    processes start and whether they leave Ctrl-C to the driver
    (:mod:`kinbi.exec.local`)."""
    check_executor(kind, address)
    if kind == "ray":
        from kinbi.exec.ray import RayExecutor

        return RayExecutor(workers, retries, address=address)
    from kinbi.exec.local import LocalExecutor

    return LocalExecutor(workers, retries, context=context, ignore_sigint=ignore_sigint)


__all__ = ["CPU", "DEFAULT_RETRIES", "EXECUTORS", "Executor", "ExecutorError",
           "MissingExtraError", "Resources", "Retry", "WorkerLost", "check_executor",
           "make_executor", "overhead_per_shard_ms"]
