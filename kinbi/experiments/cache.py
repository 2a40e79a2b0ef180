"""The step cache: every collect, train and evaluate step of a study, keyed by its inputs.

A step's key is the SHA-256 (first 16 hex digits) of the canonical JSON (sorted keys, no
whitespace) of its kind, :data:`CACHE_VERSION` and its inputs: the collect / train / eval
configuration plus the keys of the steps it consumes (a model names its dataset's key, an
evaluation its model's). Paths, worker counts and progress output are not inputs: they do
not change a step's result. Each step owns the directory ``ROOT/steps/<kind>-<key>/``:

    inputs.json   the step's inputs (written before it starts; for people and tools)
    done.json     written atomically after the artefact is complete: the step's record
                  (report, summary or success rates), its compute ``seconds``, the
                  ``machine`` it ran on and its ``outputs_sha256``
                  (:mod:`kinbi.experiments.provenance`)
    elapsed.json  seconds spent by attempts that did not finish, and when the attempt now
                  running began (an attempt killed outright, by SIGKILL or a lost machine,
                  runs no clean-up: the next one counts it up to its last written output,
                  :func:`killed_attempt_seconds`)
    ...           the artefact: ``demos.hdf5``, ``checkpoint/``, ``eval.json``

A step with ``done.json`` is never run again; one without it is run again in place, and the
artefact's own resume takes over (collection keeps every finished episode, training
continues bit for bit from its last epoch). Every executed step is appended to
``ROOT/steps.log`` (one JSON line: kind, key, seconds).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from kinbi.outputs import write_text_atomic

CACHE_VERSION = 1
"""Raised when a step's meaning changes, so that older artefacts are not reused."""


def killed_attempt_seconds(where: Path, started: float) -> float:
    """Seconds an attempt begun at ``started`` (Unix time) ran before it was killed outright,
    counted to the last output it wrote: the newest modification time of any file of the
    step but elapsed.json (training rewrites its checkpoint every epoch, collection its file
    every episode, evaluation its journal every shard), so a lower bound."""
    newest = started
    for path in where.rglob("*"):
        if path.name != "elapsed.json" and path.is_file():
            try:
                newest = max(newest, path.stat().st_mtime)
            except OSError:  # removed meanwhile
                pass
    return newest - started


def _attempts(where: Path) -> tuple[float, float | None] | None:
    """What the unfinished attempts of the step in ``where`` cost [s], the one elapsed.json
    says is running (or was, until killed outright) counted up to its last output, and
    when that output was written (Unix time; ``None`` where no attempt is marked running);
    ``None`` where elapsed.json is missing or unreadable."""
    try:
        state = json.loads((where / "elapsed.json").read_text())
        spent = float(state["seconds"])
        started = None if "started" not in state else float(state["started"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if started is None:
        return spent, None
    ran = killed_attempt_seconds(where, started)
    return spent + ran, started + ran


def is_pending(result: StepResult) -> bool:
    """A step a dry cache did not run (:attr:`StepCache.dry`)."""
    return bool(result.record.get("pending"))


def canonical_json(payload: dict) -> str:
    return json.dumps(payload, sort_keys=True, separators=(",", ":"))


def step_key(kind: str, inputs: dict) -> str:
    """16 hex digits identifying a step of ``kind`` with ``inputs`` (JSON-serialisable)."""
    text = canonical_json({"kind": kind, "cache_version": CACHE_VERSION, "inputs": inputs})
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def atomic_json(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(payload, indent=1) + "\n")


@dataclass(frozen=True)
class StepResult:
    """A finished step: ``record`` as stored in ``done.json``; ``executed``: run by this
    call (``False``: taken from the cache)."""

    kind: str
    key: str
    path: Path
    record: dict
    executed: bool


@dataclass
class StepCache:
    """Steps under ``root`` (see the module docstring); ``executed`` lists this object's
    runs in order, ``cached`` the steps it found finished. ``dry``: run nothing: a step not
    finished is reported (:meth:`progress`) and comes back as a record ``{"pending":
    True}`` (:func:`is_pending`), and nothing is written."""

    root: Path
    say: Callable[[str], None] | None = None
    """Progress lines (``None``: silent)."""
    executed: list[tuple[str, str]] = field(default_factory=list)
    cached: list[tuple[str, str]] = field(default_factory=list)
    dry: bool = False
    pending: list[tuple[str, str]] = field(default_factory=list)
    """(Filled by :func:`~kinbi.experiments.schedule.run_plan`.) The steps a dry run found
    unfinished."""

    def __post_init__(self) -> None:
        self.root = Path(self.root)

    def path(self, kind: str, key: str) -> Path:
        return self.root / "steps" / f"{kind}-{key}"

    def done(self, kind: str, key: str) -> dict | None:
        """The record of a finished step, or ``None``."""
        marker = self.path(kind, key) / "done.json"
        if not marker.is_file():
            return None
        try:
            return json.loads(marker.read_text())
        except ValueError:  # never written half (atomic); unreadable: run it again
            return None

    def progress(self, kind: str, key: str) -> str:
        """Where an unfinished step stands: ``to run`` (never begun), or ``begun`` with the
        time its attempts have cost and how long ago it last wrote an output (a step
        running now wrote one recently: a training every epoch, a collection every
        episode)."""
        where = self.path(kind, key)
        if not where.is_dir():
            return "to run"
        attempts = _attempts(where)
        if attempts is None:
            return "begun"
        spent, last_output = attempts
        text = f"begun, {spent / 60:.1f} min spent"
        if last_output is not None:
            text += f", last output {max(0.0, time.time() - last_output) / 60:.1f} min ago"
        return text

    def _say(self, text: str) -> None:
        if self.say is not None:
            self.say(text)

    def run(self, kind: str, inputs: dict, work: Callable[[Path], dict],
            label: str = "") -> StepResult:
        """The cached record of step (``kind``, ``inputs``), or run ``work(directory)``,
        which builds the artefact in ``directory`` and returns the record to keep;
        ``label`` names the step in progress lines."""
        key = step_key(kind, inputs)
        where = self.path(kind, key)
        record = self.done(kind, key)
        name = f"{kind} {label} [{key}]".replace("  ", " ")
        if record is not None:
            self.cached.append((kind, key))
            self._say(f"{name}: cached")
            return StepResult(kind, key, where, record, executed=False)
        if self.dry:
            self._say(f"{name}: {self.progress(kind, key)}")
            return StepResult(kind, key, where, {"pending": True}, executed=False)
        self._say(f"{name}: running")
        where.mkdir(parents=True, exist_ok=True)
        atomic_json(where / "inputs.json", {"kind": kind, "key": key, "inputs": inputs})
        elapsed_path = where / "elapsed.json"
        earlier = (_attempts(where) or (0.0, None))[0]
        atomic_json(elapsed_path, {"seconds": earlier, "started": time.time()})
        start = time.perf_counter()
        finished = False
        try:
            record = dict(work(where))
            finished = True
        finally:
            seconds = time.perf_counter() - start
            if not finished:  # interrupted or failed: keep what the attempt cost
                atomic_json(elapsed_path, {"seconds": earlier + seconds})
        from kinbi.experiments.provenance import machine

        record["seconds"] = earlier + seconds
        record["attempt_seconds"] = seconds
        record["machine"] = machine()
        atomic_json(where / "done.json", record)
        elapsed_path.unlink(missing_ok=True)
        self.executed.append((kind, key))
        self._say(f"{name}: done in {seconds:.1f} s")
        with open(self.root / "steps.log", "a") as log:
            log.write(canonical_json({"kind": kind, "key": key, "seconds": seconds,
                                      "time": time.time()}) + "\n")
        return StepResult(kind, key, where, record, executed=True)
