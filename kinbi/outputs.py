"""Output paths, checked before any work: never overwrite by accident, never crash late.

:func:`check_output` is what every command that writes a file calls first: an existing
output is refused unless ``overwrite`` (and is then replaced atomically by the writer:
written beside, renamed), a missing directory is created, and an unwritable or impossible
location is an :class:`OutputError` naming it. :func:`write_json_atomic` is the atomic
writer of JSON results.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path

from kinbi.errors import KinbiError


class OutputError(KinbiError, ValueError):
    """An output path cannot be written: it exists (and overwriting was not asked for), is
    a directory where a file is wanted (or the reverse), or its directory is not writable."""


def os_reason(exc: BaseException) -> str:
    """One line saying why an OS-level write failed: ``strerror`` where the error has it,
    else the ``errno = N`` that HDF5 puts inside its multi-line messages (as
    ``os.strerror(N)``), else the message's first line."""
    reason = getattr(exc, "strerror", None)
    if reason:
        return str(reason)
    text = str(exc)
    found = re.search(r"errno = (\d+)", text)
    if found:
        return os.strerror(int(found.group(1)))
    return text.splitlines()[0] if text.strip() else type(exc).__name__


def check_writable_dir(directory: str | Path) -> None:
    """Create ``directory`` if needed and check a file can be created in it (else
    OutputError naming it)."""
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputError(f"{directory}: exists and is not a directory") from None
    except OSError as exc:
        raise OutputError(f"{directory}: cannot create the output directory "
                          f"({os_reason(exc)})") from None
    try:
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".kinbi-write-test-"):
            pass
    except OSError as exc:
        raise OutputError(f"{directory}: not writable ({os_reason(exc)})") from None


def check_output(path: str | Path | None, overwrite: bool = False, what: str = "output",
                 directory: bool = False) -> Path | None:
    """``path`` if it can be written (see the module doc), else OutputError; None passes.

    ``directory``: the output is a directory (an existing one is refused unless
    ``overwrite``); else a file.
    """
    if path is None:
        return None
    path = Path(path)
    if path.exists():
        if path.is_dir() != directory:
            kind = "a directory" if path.is_dir() else "a file"
            raise OutputError(f"{path}: the {what} exists and is {kind}; choose another path")
        if not overwrite:
            raise OutputError(f"{path}: the {what} exists; pass --overwrite to replace it "
                              "or choose another path")
    check_writable_dir(path if directory and path.exists() else path.parent)
    return path


def write_json_atomic(path: Path, payload: dict) -> None:
    """``payload`` as indented JSON at ``path``: written beside it and renamed, so an
    existing file is never left half-written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(json.dumps(payload, indent=2) + "\n")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot write ({os_reason(exc)})") from None
