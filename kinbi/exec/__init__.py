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
