"""A set of files committed as one unit: every file of a checkpoint, or none.

A trainer's epoch writes several files (weights, EMA, ``policy.json``, optimiser state). A
kill or a full disk between two renames would leave one epoch's weights beside another's
state. Here the set goes through a journal:

1. every file is written to ``NAME.next`` (each through the atomic writer: a unique
   temporary, flushed, renamed) — a failure here leaves the committed files untouched, and
   the ``.next`` files are removed;
2. ``commit.json`` is written (atomically): the commit point; it lists every file and the
   SHA-256 of its bytes;
3. each ``NAME.next`` is renamed onto ``NAME``, then ``commit.json`` is removed.

:func:`recover` finishes what a killed writer left: with ``commit.json`` present it
completes step 3 (roll forward: the new set), without it it removes stray ``.next`` files
(roll back: the old set is whole). A reader that finds ``commit.json`` knows a commit is
half-applied (:func:`pending`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from collections.abc import Callable
from pathlib import Path

from kinbi.errors import KinbiError
from kinbi.outputs import atomic_path, fsync_dir, write_text_atomic

COMMIT = "commit.json"
NEXT = ".next"


class CommitError(KinbiError):
    """A committed set of files does not match its manifest."""


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def commit_files(directory: Path, writers: dict[str, Callable[[Path], None]],
                 hook: Callable[[str], None] | None = None) -> dict[str, str]:
    """Write and commit the files ``writers`` name (``name -> write(path)``) in ``directory``
    as one unit (module doc); returns each file's SHA-256. ``hook(point)`` is called at
    every point where a kill could land (for tests: ``write NAME``, ``commit``,
    ``rename NAME``, ``done``)."""
    hook = hook or (lambda point: None)
    directory.mkdir(parents=True, exist_ok=True)
    recover(directory)
    staged: list[Path] = []
    try:
        for name, write in writers.items():
            hook(f"write {name}")
            target = directory / (name + NEXT)
            with atomic_path(target) as tmp:
                write(tmp)
            staged.append(target)
    except BaseException:
        for path in staged:
            with contextlib.suppress(OSError):
                path.unlink()
        raise
    sums = {name: file_sha256(directory / (name + NEXT)) for name in writers}
    hook("commit")
    write_text_atomic(directory / COMMIT, json.dumps({"files": sums}, indent=1))
    _apply(directory, list(writers), hook)
    hook("done")
    return sums


def _apply(directory: Path, names: list[str], hook: Callable[[str], None]) -> None:
    for name in names:
        hook(f"rename {name}")
        staged = directory / (name + NEXT)
        if staged.exists():
            staged.replace(directory / name)
    fsync_dir(directory)
    (directory / COMMIT).unlink(missing_ok=True)
    fsync_dir(directory)


def pending(directory: Path) -> bool:
    """Whether a commit in ``directory`` was cut short (its journal is still there)."""
    return (Path(directory) / COMMIT).is_file()


def recover(directory: Path) -> str | None:
    """Finish a commit that was cut short: ``"completed"`` (the journal was written: the
    new files are put in place), ``"discarded"`` (it was not: the staged files are
    removed, the old set stands) or None (nothing to do)."""
    directory = Path(directory)
    journal = directory / COMMIT
    if journal.is_file():
        try:
            names = list(json.loads(journal.read_text())["files"])
        except (OSError, ValueError, KeyError, TypeError):
            names = None  # a journal is written atomically: damaged only by hand
        if names is not None:
            _apply(directory, names, lambda point: None)
            return "completed"
        journal.unlink()
    staged = sorted(directory.glob(f"*{NEXT}"))
    for path in staged:
        path.unlink(missing_ok=True)
    return "discarded" if staged else None


def verify(directory: Path, sums: dict[str, str]) -> None:
    """Every file of ``sums`` (``name -> SHA-256``) in ``directory`` has those bytes, else
    CommitError naming the first that differs or is missing."""
    for name, expected in sums.items():
        path = Path(directory) / name
        if not path.is_file():
            raise CommitError(f"{path}: missing from its checkpoint")
        if file_sha256(path) != expected:
            raise CommitError(f"{path}: not the file its checkpoint was committed with "
                              "(damaged, or another epoch's: its content hash differs)")
