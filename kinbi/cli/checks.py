"""The checks every command passes before it does any work: its outputs writable, the
arguments it shares by name with other commands in range."""

from __future__ import annotations

from pathlib import Path

from kinbi.errors import ConfigError
from kinbi.limits import MAX_COUNT
from kinbi.outputs import OutputError, check_not_input, check_output, check_writable_dir

FILE_OUTPUT_FIELDS = ("json", "video", "stats", "screenshot")
"""Fields that name a file a command writes; checked before the command does any work."""

INPUT_FIELDS = ("file", "dataset", "checkpoint", "directory", "results", "urdf")
"""Fields that name what a command reads: no output may be, hold or lie inside one."""


def check_outputs(command) -> None:
    """Every output of ``command`` writable before it runs (:func:`kinbi.outputs.check_output`):
    its file outputs (:data:`FILE_OUTPUT_FIELDS` and the class's ``FILE_OUTPUTS``) absent
    unless ``--overwrite``; a resumable output (``RESUMABLE``: (field, is a directory), a
    dataset or run that the same command continues) of the right kind, in a writable
    directory."""
    overwrite = bool(getattr(command, "overwrite", False))
    inputs = [getattr(command, name, None) for name in INPUT_FIELDS]
    inputs = [p for p in inputs if isinstance(p, (str, Path))]
    outputs = (*FILE_OUTPUT_FIELDS, *getattr(type(command), "FILE_OUTPUTS", ()),
               *(n for n, _ in getattr(type(command), "RESUMABLE", ())))
    for name in dict.fromkeys(outputs):
        value = getattr(command, name, None)
        if isinstance(value, (str, Path)):
            check_not_input(value, inputs, f"--{name.replace('_', '-')}")
    for name in (*FILE_OUTPUT_FIELDS, *getattr(type(command), "FILE_OUTPUTS", ())):
        check_output(getattr(command, name, None), overwrite, f"--{name.replace('_', '-')}")
    for name, is_dir in getattr(type(command), "RESUMABLE", ()):
        path = getattr(command, name, None)
        if path is None:
            continue
        path = Path(path)
        if path.exists() and path.is_dir() != is_dir:
            kind = "a directory" if path.is_dir() else "a file"
            raise OutputError(f"{path}: --{name} exists and is {kind}; choose another path")
        check_writable_dir(path.parent)



WORKER_MEMORY_MB = 200
"""Resident memory of one collection / evaluation worker (measured: about 170 MB)."""


MAX_RAY_WORKERS = 100_000
"""Upper bound of ``--workers`` with ``--executor ray`` (shards running at once on a
cluster)."""


def max_workers() -> int:
    """Worker processes this machine can hold: 4 per core, and no more than the available
    memory allows at :data:`WORKER_MEMORY_MB` each."""
    import os

    cores = os.cpu_count() or 1
    try:
        with open("/proc/meminfo") as f:
            avail = next(int(line.split()[1]) for line in f if line.startswith("MemAvailable"))
        by_memory = max(1, avail // 1024 // WORKER_MEMORY_MB)
    except (OSError, StopIteration, ValueError):
        by_memory = 4 * cores
    return int(min(4 * cores, by_memory))


def check_arguments(command) -> None:
    """Ranges of the arguments every command shares by name, before it does any work:
    seeds in [0, 2**63), counts in [1, MAX_COUNT], workers in [1, :func:`max_workers`]
    (with ``--executor ray``: [1, :data:`MAX_RAY_WORKERS`], Ray installed),
    ports in [1, 65535], image sizes in [1, 4096] px."""
    def value(name):
        return getattr(command, name, None)

    seed = value("seed")
    if seed is not None and not 0 <= seed < 2**63:
        raise ConfigError(f"--seed must be in [0, 2**63), got {seed}")
    for name in ("episodes", "epochs", "repeats", "batch_size", "env_steps", "horizon"):
        n = value(name)
        if isinstance(n, int) and not 1 <= n <= MAX_COUNT:
            raise ConfigError(f"--{name.replace('_', '-')} must be in [1, {MAX_COUNT}], "
                              f"got {n}")
    workers = value("workers")
    on_ray = value("executor") == "ray"  # a cluster's size is not this machine's
    for w in workers if isinstance(workers, tuple) else (workers,):
        if isinstance(w, int) and on_ray and not 1 <= w <= MAX_RAY_WORKERS:
            raise ConfigError(f"--workers must be in [1, {MAX_RAY_WORKERS}] with --executor "
                              f"ray, got {w}")
        if isinstance(w, int) and not on_ray and not 1 <= w <= max_workers():
            raise ConfigError(f"--workers must be in [1, {max_workers()}] on this machine "
                              f"(cores and memory at ~{WORKER_MEMORY_MB} MB a worker), got {w}")
    if value("executor") is not None:
        from kinbi.exec import check_executor

        check_executor(value("executor"), value("ray_address"))
    port = value("port")
    if isinstance(port, int) and not 1 <= port <= 65535:
        raise ConfigError(f"--port must be in [1, 65535], got {port}")
    size = value("size")
    if isinstance(size, int) and not 1 <= size <= 4096:
        raise ConfigError(f"--size must be in [1, 4096] px, got {size}")
