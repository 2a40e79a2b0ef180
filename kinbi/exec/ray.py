"""Shards as Ray tasks, on this machine or a cluster (``pip install kinbi[ray]``).

Every shard is one Ray task with its resource request (:class:`~kinbi.exec.base.Resources`:
``num_cpus``, ``num_gpus``), run by a Ray worker process on any node that has them. Ray's
own retries are off (``max_retries=0``): a task whose worker process or node died comes
back as a system error, which the executor turns into :class:`~kinbi.exec.base.WorkerLost`
and runs again wherever Ray finds room (bounded by ``retries``); an exception raised by the
shard itself is re-raised in the driver as that exception. Results travel back through
Ray's object store to the driver, which alone writes files.

``address``: ``None`` starts a private Ray instance on this machine for this command
(``$RAY_ADDRESS`` instead, when set), bound to 127.0.0.1 only, with as many CPUs as the
machine or ``workers`` (whichever is more), no dashboard, shut down at the end;
``"auto"`` joins the cluster this machine is part of (``ray start``); ``"HOST:PORT"`` the
cluster of that head node. Inside a Ray task (a study step that shards its own work) the
running Ray is used as it is.
"""

from __future__ import annotations

import logging
import os
import signal
from dataclasses import dataclass, field

from kinbi.exec.base import (
    CPU,
    Executor,
    ExecutorError,
    MissingExtraError,
    Resources,
    Shard,
    WorkerLost,
)

LOCAL_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
"""Ray's switch that, off, makes a node started by ``ray.init`` take 127.0.0.1 as its
address (its servers then listen on the loopback interface only)."""


def import_ray():
    """The ``ray`` module, or a one-line :class:`MissingExtraError` naming the extra."""
    try:
        import ray
    except ImportError:
        raise MissingExtraError("--executor ray needs Ray: pip install 'kinbi[ray]' "
                                "(or pip install 'ray>=2.40')") from None
    return ray


def _call(fn, args):
    """(A Ray task.) ``fn(*args)`` in a Ray worker process."""
    import warnings

    warnings.filterwarnings("ignore", module="qpsolvers")
    return fn(*args)


_REMOTE = None


def _remote():
    global _REMOTE
    if _REMOTE is None:
        ray = import_ray()
        _REMOTE = ray.remote(max_retries=0, retry_exceptions=False)(_call)
    return _REMOTE


@dataclass
class RayExecutor(Executor):
    """Shards as Ray tasks (module doc). ``address``: the cluster (``None``: a private
    local one)."""

    address: str | None = None
    _started: bool = field(default=False, init=False, repr=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.name = "ray"
        import_ray()  # a missing extra fails before any work

    @property
    def runs_here(self) -> bool:
        """False: a task runs on any node that has what it asks for (a private Ray on this
        machine stands for a cluster, so that both behave alike)."""
        return False

    def shard_resources(self, device: str) -> Resources:
        """One core, and one GPU for a shard on ``cuda`` (``cuda:N`` included): Ray starts
        it on a node with a free GPU. Other devices (``auto`` too) ask for no GPU."""
        return Resources(gpus=1.0) if str(device).startswith("cuda") else CPU

    def start(self) -> None:
        ray = import_ray()
        if ray.is_initialized():
            return
        from ray._private import ray_constants

        address = self.address or os.environ.get("RAY_ADDRESS") or None
        kwargs = {}
        before = (os.environ.get(LOCAL_ONLY_ENV), ray_constants.ENABLE_RAY_CLUSTER)
        if address is None:  # a private instance, on the loopback interface only
            os.environ[LOCAL_ONLY_ENV] = "0"  # (the processes it starts inherit it)
            ray_constants.ENABLE_RAY_CLUSTER = False
            address = "local"
            kwargs["num_cpus"] = max(self.workers, os.cpu_count() or 1)
        # ray.init installs its own SIGTERM handler; kinbi's (the CLI's) stays in force
        handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            ray.init(address=address, include_dashboard=False, configure_logging=True,
                     logging_level=logging.WARNING, log_to_driver=True, **kwargs)
        except ConnectionError as exc:
            raise ExecutorError(f"--ray-address {self.address}: no Ray cluster there "
                                f"({str(exc).splitlines()[0]})") from None
        finally:
            if before[0] is None:
                os.environ.pop(LOCAL_ONLY_ENV, None)
            else:
                os.environ[LOCAL_ONLY_ENV] = before[0]
            ray_constants.ENABLE_RAY_CLUSTER = before[1]
            if threading_main():
                for s, h in handlers.items():
                    if h is not None:
                        signal.signal(s, h)
        self._started = True

    def _launch(self, shard: Shard):
        self.start()
        r = shard.resources
        if r.gpus > 0:
            have = import_ray().cluster_resources().get("GPU", 0.0)
            if have < r.gpus:  # would wait for ever (an infeasible task)
                raise ExecutorError(
                    f"a task asks for {r.gpus:g} GPU(s) but the Ray cluster has {have:g}; "
                    "start GPU nodes with ray start --num-gpus N, or use --device cpu")
        return _remote().options(num_cpus=r.cpus, num_gpus=r.gpus).remote(shard.fn,
                                                                          shard.args)

    def _wait(self, handles: list, timeout: float | None) -> list:
        ray = import_ray()
        done, _ = ray.wait(handles, num_returns=1, timeout=timeout, fetch_local=False)
        return done

    def _result(self, shard: Shard):
        ray = import_ray()
        from ray import exceptions as rex

        try:
            return ray.get(shard.handle)
        except rex.RayTaskError as exc:  # the shard's own exception: as it was raised
            cause = getattr(exc, "cause", None)
            raise (cause if isinstance(cause, BaseException)
                   else exc.as_instanceof_cause()) from None
        except (rex.WorkerCrashedError, rex.NodeDiedError, rex.ObjectLostError,
                rex.LocalRayletDiedError, rex.RaySystemError, rex.OutOfMemoryError) as exc:
            raise WorkerLost(f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}") \
                from None

    def shard_count(self, items: int, per_shard: int) -> int:
        """Small shards on Ray: a lost node costs one shard's work, and faster nodes
        take more of them (at least one shard per worker)."""
        return max(1, min(items, max(self.workers, -(-items // max(1, per_shard)))))

    def _stop(self) -> None:
        if not import_ray().is_initialized():
            return
        ray = import_ray()
        for shard in list(self._running):
            if shard.handle is not None:
                try:
                    ray.cancel(shard.handle, force=True)
                except Exception:  # noqa: BLE001 -- already finished or gone
                    pass

    def close(self) -> None:
        if self._started:
            import_ray().shutdown()
            self._started = False


def threading_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
