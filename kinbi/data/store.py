"""HDF5 demonstration datasets in robomimic's layout, written crash-safely.

Layout (robomimic's convention, readable with plain h5py and robomimic's tools)::

    data/                    attrs: total (steps), env_args (JSON), kinbi (format version),
                                    tried, failures, failure_reasons (JSON), failed_seeds
      demo_<i>/              attrs: num_samples, seed, model_file (MJCF), state_layout (JSON)
        states        (T, D)   env state before each action (params, physics, tracker, step)
        final_state   (D,)     state after the last action
        actions       (T, A)   delta actions (A = 14; 12 for tasks without grippers)
        action_poses  (T, 2, 8) per arm position, wxyz quaternion, gripper
        obs/<key>     (T, ...) low-dimensional observations
        rewards, dones (T,)
    mask/train, mask/valid     demo names (bytes)

Demos are numbered in seed order. Crash safety: while a collection runs, every finished
episode is written to its own file in ``<file>.parts/`` (written to a temporary name,
flushed, renamed: a file there is complete or absent) and ``<file>`` itself is an index
whose ``data/demo_<i>`` are external links into those parts, replaced atomically after each
episode. A run killed at any moment therefore leaves ``<file>`` readable with every episode
completed before the kill. :meth:`DatasetWriter.finalize` copies everything into one
self-contained file (again through a temporary name) and removes the parts.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

import h5py
import numpy as np

from kinbi.data.records import EpisodeRecord, FailedEpisode
from kinbi.errors import KinbiError
from kinbi.outputs import (
    TMP_SUFFIX,
    atomic_path,
    fsync_dir,
    is_write_failure,
    os_reason,
    temporaries_of,
    written_path,
)

FORMAT = 1
"""kinbi dataset format version (attribute ``data.attrs['kinbi']``)."""
VALID_EVERY = 10
"""Every 10th demo (in seed order) goes to ``mask/valid``, the others to ``mask/train``."""


class DatasetError(KinbiError):
    """A dataset file is missing, unreadable, not a kinbi dataset, or holds other data."""


def parts_dir(path: Path) -> Path:
    return path.with_name(path.name + ".parts")


def _write_episode(path: Path, record: EpisodeRecord) -> None:
    """One episode as a complete HDF5 file at ``path`` (via a temporary name)."""
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        g = f.create_group("demo")
        g.attrs["num_samples"] = record.num_samples
        g.attrs["seed"] = record.seed
        g.attrs["model_file"] = record.model_xml
        g.attrs["state_layout"] = json.dumps(record.state_layout)
        g.create_dataset("states", data=record.states)
        g.create_dataset("final_state", data=record.final_state)
        g.create_dataset("actions", data=record.actions)
        g.create_dataset("action_poses", data=record.action_poses)
        g.create_dataset("rewards", data=record.rewards)
        g.create_dataset("dones", data=record.dones.astype(np.uint8))
        obs = g.create_group("obs")
        for key, value in record.obs.items():
            obs.create_dataset(key, data=value)


def _replace_atomically(path: Path, write) -> None:
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            write(f)


def open_dataset(path: str | Path) -> h5py.File:
    """Open a kinbi dataset read-only, with a :class:`DatasetError` naming the file if it
    is missing, unreadable or not a kinbi dataset."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such dataset file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise DatasetError(f"{path}: not a readable HDF5 file ({exc})") from None
    try:
        is_kinbi = "data" in f and "kinbi" in f["data"].attrs and "env_args" in f["data"].attrs
    except (KeyError, RuntimeError, ValueError, TypeError, OSError) as exc:  # damaged headers
        f.close()
        raise _damaged(path, exc) from None
    if not is_kinbi:
        f.close()
        raise DatasetError(f"{path}: not a kinbi dataset (no data group with env_args)")
    return f


def env_args(f: h5py.File) -> dict:
    """The ``env_args`` the dataset was made with; DatasetError if it is not a JSON object
    naming a task, backend and arm."""
    try:
        args = json.loads(f["data"].attrs["env_args"])
    except (ValueError, TypeError, OSError, KeyError) as exc:
        raise DatasetError(f"{f.filename}: env_args is damaged (not JSON: {exc})") from None
    if not isinstance(args, dict) or not all(isinstance(args.get(k), str)
                                             for k in ("task", "backend", "arm")):
        raise DatasetError(f"{f.filename}: env_args must be a JSON object with task, backend "
                           f"and arm, got {str(args)[:80]!r}")
    return args


def demo_names(f: h5py.File) -> list[str]:
    """Demo group names in seed order."""
    return sorted(f["data"].keys(), key=lambda k: int(k.split("_")[1]))


class DatasetWriter:
    """Appends episodes to a dataset file crash-safely; one writer per file at a time.

    Opening an existing file resumes it: its episodes are kept, seeds already tried
    (kept or failed) are reported by :attr:`tried`, and its ``env_args`` must equal the
    new run's (another task's or backend's data is refused, the file untouched).
    """

    def __init__(self, path: str | Path, args: dict):
        self.path = written_path(path)  # through a symbolic link: its target
        self.args = args
        self.parts = parts_dir(self.path)
        self._lock: IO[str] | None = None
        self.kept: dict[int, tuple[str, str]] = {}  # seed -> (part file, group path)
        self.steps: dict[int, int] = {}
        self.failed: dict[int, str] = {}
        self.consolidated = False
        """The file holds its episodes itself (no parts): a finished collection."""
        self.damaged: list[str] = []
        """Part files found damaged or missing on resume (their seeds run again)."""
        self.begun_at: int | None = None
        """The seed the file's collection began at (``data.attrs["first_seed"]``; None for
        a new file, a teleoperated one, or one written before kinbi recorded it)."""

    # -------------------------------------------------------------- lifecycle
    def __enter__(self) -> DatasetWriter:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.path.with_name(self.path.name + ".lock"), "w")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise DatasetError(f"{self.path}: another collection is writing this file") \
                from None
        try:
            self._resume()
        except BaseException:
            self._unlock()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self._unlock()

    def _unlock(self) -> None:
        if self._lock is not None:
            Path(self._lock.name).unlink(missing_ok=True)
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()
            self._lock = None

    def _resume(self) -> None:
        # an interrupted write's temporaries (this writer holds the lock: none is live)
        for stale in self.parts.glob(f"*{TMP_SUFFIX}") if self.parts.is_dir() else []:
            stale.unlink()
        for stale in temporaries_of(self.path):
            stale.unlink(missing_ok=True)
        if not self.path.exists():
            return
        with reading(self.path) as f:
            args = env_args(f)
            if args != self.args:
                raise DatasetError(
                    f"{self.path}: holds other data ({_describe(args)}), not "
                    f"{_describe(self.args)}; choose another --out file")
            data = f["data"]
            if "first_seed" in data.attrs:
                self.begun_at = int(data.attrs["first_seed"])
            self.failed = {int(s): r for s, r in json.loads(
                data.attrs.get("failed", "{}")).items()}
            consolidated = not any(isinstance(data.get(k, getlink=True), h5py.ExternalLink)
                                   for k in data)
            for name in demo_names(f):
                link = data.get(name, getlink=True)
                try:
                    seed = int(data[name].attrs["seed"])
                    steps = int(data[name].attrs["num_samples"])
                    if not isinstance(link, h5py.ExternalLink):
                        open_every_member(data[name])  # damaged headers: refused now
                except (OSError, KeyError, ValueError, RuntimeError) as exc:
                    if not isinstance(link, h5py.ExternalLink):
                        raise
                    # a damaged or missing part file: left out of the index, its seed
                    # runs again (its part is rewritten then)
                    self.damaged.append(f"{link.filename} ({type(exc).__name__})")
                    continue
                self.steps[seed] = steps
                if isinstance(link, h5py.ExternalLink):
                    self.kept[seed] = (link.filename, link.path)
                else:
                    self.kept[seed] = ("base.hdf5", f"/data/{name}")
        self.consolidated = consolidated

    def _unpack(self) -> None:
        """Before the first new episode of a finished file: the file becomes the base part
        of a new index (a second name, no copy)."""
        if not self.consolidated or not self.path.exists():
            return
        self.parts.mkdir(exist_ok=True)
        base = self.parts / "base.hdf5"
        # no bytes are written, so no atomic writer: the finished file gets a second name
        # (a hard link) and keeps its own until the new index replaces it atomically, so a
        # kill in between leaves the finished file as it was (a file system without hard
        # links: a rename, which leaves no dataset at the path for that moment)
        base.unlink(missing_ok=True)  # an earlier attempt's (a consolidated file links none)
        try:
            os.link(self.path, base)
        except OSError:
            os.replace(self.path, base)
        fsync_dir(self.parts)
        self.kept = {s: (f"{self.parts.name}/base.hdf5", p) for s, (_, p) in self.kept.items()}
        self.consolidated = False
        self._write_index()

    @property
    def tried(self) -> set[int]:
        """Seeds already run: kept or failed."""
        return set(self.kept) | set(self.failed)

    # ----------------------------------------------------------------- write
    def add(self, result: EpisodeRecord | FailedEpisode) -> None:
        """Store one finished episode (or count a failure); durable when this returns.
        SIGINT / SIGTERM arriving meanwhile take effect right after it."""
        from kinbi.workers import signals_deferred

        if result.seed in self.tried:
            raise DatasetError(f"{self.path}: seed {result.seed} is already in the dataset")
        kept, steps, failed = dict(self.kept), dict(self.steps), dict(self.failed)
        try:
            with signals_deferred():
                self._unpack()
                if isinstance(result, FailedEpisode):
                    self.failed[result.seed] = result.reason
                else:
                    self.parts.mkdir(exist_ok=True)
                    name = f"seed_{result.seed:08d}.hdf5"
                    _write_episode(self.parts / name, result)
                    self.kept[result.seed] = (f"{self.parts.name}/{name}", "/demo")
                    self.steps[result.seed] = result.num_samples
                self._write_index()
        except OSError as exc:  # a full disk, a vanished directory: the index is as before
            self.kept, self.steps, self.failed = kept, steps, failed
            raise DatasetError(f"{self.path}: cannot write episode {result.seed} "
                               f"({os_reason(exc)}); the file keeps the {len(kept)} "
                               "episodes before it; free space and run the same command "
                               "again") from None

    def _write_attrs(self, f: h5py.File, seeds: list[int]) -> None:
        data = f.require_group("data")
        data.attrs["kinbi"] = FORMAT
        data.attrs["env_args"] = json.dumps(self.args, sort_keys=True)
        data.attrs["total"] = sum(self.steps[s] for s in seeds)
        if self.begun_at is not None:
            data.attrs["first_seed"] = self.begun_at
        failed = self.failed
        data.attrs["failed"] = json.dumps({str(s): r for s, r in sorted(failed.items())})
        reasons: dict[str, int] = {}
        for reason in failed.values():
            reasons[reason] = reasons.get(reason, 0) + 1
        data.attrs["failures"] = len(failed)
        data.attrs["failure_reasons"] = json.dumps(reasons)
        data.attrs["tried"] = len(failed) + len(seeds)
        names = [f"demo_{i}" for i in range(len(seeds))]
        mask = f.require_group("mask")
        for key, chosen in (("train", [n for i, n in enumerate(names) if i % VALID_EVERY]),
                            ("valid", [n for i, n in enumerate(names) if not i % VALID_EVERY])):
            if key in mask:
                del mask[key]
            mask.create_dataset(key, data=np.array(chosen, dtype="S"))

    def _write_index(self) -> None:
        seeds = sorted(self.kept)

        def write(f: h5py.File) -> None:
            self._write_attrs(f, seeds)
            data = f["data"]
            links = data.id.links  # the low-level call: several times faster per link
            for i, seed in enumerate(seeds):
                filename, group = self.kept[seed]
                links.create_external(f"demo_{i}".encode(), filename.encode(), group.encode())
        _replace_atomically(self.path, write)

    def finalize(self, keep: int | None = None) -> None:
        """Copy every episode (the ``keep`` lowest seeds, if given) into one self-contained
        file, replacing the index atomically, and remove the parts."""
        if self.consolidated and (keep is None or keep >= len(self.kept)):
            return  # nothing new: the file is already complete
        self._unpack()
        seeds = sorted(self.kept)[:keep]
        if keep is not None:  # failures beyond the last kept seed were not needed
            last = seeds[-1] if seeds else -1
            self.failed = {s: r for s, r in self.failed.items() if s < last}
            for s in sorted(self.kept)[keep:]:
                del self.kept[s]

        def write(f: h5py.File) -> None:
            self._write_attrs(f, seeds)
            for i, seed in enumerate(seeds):
                filename, group = self.kept[seed]
                try:
                    with h5py.File(self.path.parent / filename, "r") as part:
                        part.copy(part[group], f["data"], name=f"demo_{i}")
                except (RuntimeError, KeyError, ValueError) as exc:  # damaged headers
                    raise DatasetError(
                        f"{self.path}: the episode of seed {seed} ({filename}) is damaged "
                        f"({str(exc).splitlines()[0]}); every episode is kept as it was "
                        "(`kinbi dataset verify` names the damaged ones); collect into a "
                        "new file") from None
        from kinbi.workers import signals_deferred

        with signals_deferred():  # an interrupt lands after the copy, never inside HDF5
            _replace_atomically(self.path, write)
            shutil.rmtree(self.parts, ignore_errors=True)


def open_every_member(group: h5py.Group) -> None:
    """Open every object below ``group`` (the HDF5 library reads each one's header: a
    damaged one raises here, before a writer changes anything)."""
    def open_one(name: str) -> None:
        group[name]  # noqa: B018 (opening it reads its header)
    group.visit(open_one)


def _describe(args: dict) -> str:
    keys = ("task", "backend", "arm")
    return ", ".join(f"{k} {args.get(k)!r}" for k in keys)


@contextmanager
def reading(path: str | Path) -> Iterator[h5py.File]:
    """The dataset open read-only (:func:`open_dataset`) for the block; what the HDF5
    library raises inside it on a damaged file (unreadable metadata or data, a missing
    object, attributes that do not decode) becomes a :class:`DatasetError` naming the file;
    kinbi's own errors, and write failures (a full disk: :func:`kinbi.outputs.is_write_failure`)
    of what the block writes, pass unchanged."""
    f = open_dataset(path)
    try:
        yield f
    except KinbiError:
        raise
    except OSError as exc:
        if is_write_failure(exc):  # a full disk under the block's output: not this file's
            raise
        raise _damaged(path, exc) from None
    except (KeyError, RuntimeError, ValueError, TypeError) as exc:
        raise _damaged(path, exc) from None
    finally:
        f.close()


def _damaged(path, exc: BaseException) -> DatasetError:
    """The one-line error of a damaged dataset at ``path``."""
    return DatasetError(f"{path}: damaged or incomplete ({type(exc).__name__}: "
                        f"{str(exc).splitlines()[0] if str(exc) else exc!r}); "
                        "`kinbi dataset verify` says what else is wrong")
