"""Output paths, checked before any work: never overwrite by accident, never crash late.

:func:`check_output` is what every command that writes a file calls first: an existing
output is refused unless ``overwrite`` (and is then replaced atomically by the writer:
written beside, renamed), a missing directory is created, and an unwritable or impossible
location is an :class:`OutputError` naming it. :func:`check_mp4` tells an mp4 that ffmpeg
finished from one it cut short (imageio-ffmpeg does not check ffmpeg's exit status: on a
full disk it leaves a truncated file and no error).

The one atomic writer: every file kinbi writes goes through :class:`StagedFile` (a unique
temporary beside the target, flushed to disk with ``fsync``, renamed onto the target in
one step, its directory flushed: after a kill or a power cut the target is the old file or
the new one, never a part), mostly as the block :func:`atomic_path`; a directory written as
a whole (an export) through :func:`atomic_directory`. :func:`write_text_atomic` and
:func:`write_json_atomic` (JSON results, with a fallback place) are written on them.
"""

from __future__ import annotations

import contextlib
import errno
import glob
import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import IO

from kinbi.errors import KinbiError


class OutputError(KinbiError, ValueError):
    """An output path cannot be written: it exists (and overwriting was not asked for), is
    a directory where a file is wanted (or the reverse), or its directory is not writable."""


def os_reason(exc: BaseException) -> str:
    """One line saying why an OS-level operation failed: the text of its ``errno`` (HDF5
    puts its multi-line messages in ``strerror``, and sometimes the errno only inside them,
    as ``errno = N`` or ``[Errno N]``), else the first line of its message."""
    code = errno_of(exc)
    text = str(getattr(exc, "strerror", None) or exc)
    if code is not None:
        return os.strerror(code)
    return text.splitlines()[0] if text.strip() else type(exc).__name__


WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS})
"""errno values that only a write gives (a full disk or quota, a file too large, a
read-only file system): an error with one of them is the output's fault, never a sign
that an input is damaged."""


def is_write_failure(exc: BaseException) -> bool:
    """Whether ``exc`` is an OSError of :data:`WRITE_ERRNOS` (its ``errno``, or the
    ``errno = N`` / ``[Errno N]`` inside an HDF5 message)."""
    return isinstance(exc, OSError) and errno_of(exc) in WRITE_ERRNOS


def errno_of(exc: BaseException) -> int | None:
    """The errno of ``exc``: its attribute, else one written inside its message."""
    code = getattr(exc, "errno", None)
    if code is None:
        found = re.search(r"errno = (\d+)|\[Errno (\d+)\]", str(exc))
        code = int(found.group(1) or found.group(2)) if found else None
    return code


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


def check_not_input(output: str | Path | None, inputs, what: str = "output") -> None:
    """OutputError unless ``output`` is apart from every path of ``inputs`` (None entries
    skipped), whatever ``--overwrite`` says: not the same file, not a directory holding an
    input, not inside an input directory. Paths are compared resolved (symlinks followed,
    ``.`` and ``..`` taken out)."""
    if output is None:
        return
    out = Path(output).resolve()
    for given in inputs:
        if given is None:
            continue
        src = Path(given).resolve()
        if out == src:
            raise OutputError(f"{output}: the {what} is the input {given}; choose another path "
                              "(kinbi never writes over what it reads)")
        if out in src.parents:
            raise OutputError(f"{output}: the {what} holds the input {given}; replacing it "
                              "would destroy the input; choose another path")
        if src.is_dir() and src in out.parents:
            raise OutputError(f"{output}: the {what} lies inside the input {given}; choose a "
                              "path outside it")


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


TMP_SUFFIX = ".tmp"
"""Every temporary file kinbi writes ends so (readers of a directory skip them), but for
an mp4 being recorded, whose name ffmpeg needs to end in ``.mp4``
(``kinbi.learn.video.PART_SUFFIX``)."""


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


UMASK = _umask()
"""The process's file-creation mask (read once: setting it is the only way to read it)."""


def written_path(path: str | Path) -> Path:
    """Where a write to ``path`` lands: a symbolic link's target (the link is kept and
    still points at the new file), else ``path`` itself."""
    path = Path(path)
    return Path(os.path.realpath(path)) if path.is_symlink() else path


def temporary_beside(path: Path, suffix: str = TMP_SUFFIX) -> Path:
    """A new, empty file with a unique name in ``path``'s directory
    (``.<name>.<random><suffix>``): no user's file of any name is touched, and two writers
    of one target never share a temporary. It gets the mode of the file it will replace, or
    the mode a new file gets (0666 less the umask), not ``mkstemp``'s 0600."""
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    try:
        mode = path.stat().st_mode & 0o7777 if path.is_file() else 0o666 & ~UMASK
        os.fchmod(fd, mode)
    finally:
        os.close(fd)
    return Path(name)


def temporaries_of(path: Path) -> list[Path]:
    """The temporaries :func:`temporary_beside` made for ``path`` (an interrupted write's)."""
    return sorted(path.parent.glob(f".{glob.escape(path.name)}.*{TMP_SUFFIX}"))


def fsync_dir(directory: Path) -> None:
    """Flush a directory's entries (a rename in it survives a power cut); best effort."""
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def fsync_file(path: Path) -> None:
    """Flush a file's bytes to disk (``fsync`` on a read-only descriptor: a file whose
    mode forbids writing is flushed too)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class StagedFile:
    """A file written under a unique temporary beside its target
    (:func:`temporary_beside`), then :meth:`commit`-ed (flushed, renamed onto the target,
    its directory flushed) or :meth:`discard`-ed (the temporary removed, the target
    untouched). A symbolic link is written through: its target is replaced, the link kept.

    For a writer whose file outlives one block (a video streamed over an episode);
    otherwise use :func:`atomic_path`. ``suffix``: the temporary's ending (a writer that
    takes the format from the name, as ffmpeg does, needs the target's); ``fsync``: False
    only for a file that may be lost on a power cut."""

    def __init__(self, path: str | Path, suffix: str = TMP_SUFFIX, fsync: bool = True):
        self.target = written_path(path)
        self.tmp = temporary_beside(self.target, suffix)
        self.fsync = fsync

    def commit(self) -> Path:
        """Put the written temporary in the target's place; returns the target. On an
        error the temporary is removed and the target untouched."""
        try:
            if self.fsync:
                fsync_file(self.tmp)
            os.replace(self.tmp, self.target)
        except BaseException:
            self.discard()
            raise
        if self.fsync:
            fsync_dir(self.target.parent)
        return self.target

    def discard(self) -> None:
        """Remove the temporary (the target stays as it was)."""
        with contextlib.suppress(OSError):
            self.tmp.unlink()


@contextlib.contextmanager
def atomic_path(path: str | Path, fsync: bool = True, suffix: str = TMP_SUFFIX):
    """The one atomic writer as a block: yields a unique temporary path beside ``path``
    (:class:`StagedFile`) for the caller to write; when the block ends normally the file is
    flushed to disk and renamed onto ``path`` in one step (readers see the old file or the
    new one, never a part), and on any exception the temporary is removed and ``path`` is
    untouched."""
    staged = StagedFile(path, suffix, fsync)
    try:
        yield staged.tmp
    except BaseException:
        staged.discard()
        raise
    staged.commit()


def fsync_tree(directory: Path) -> None:
    """Flush every file and directory below ``directory``, and ``directory`` itself."""
    for root, _, files in os.walk(directory):
        for name in files:
            fsync_file(Path(root) / name)
        fsync_dir(Path(root))


@contextlib.contextmanager
def atomic_directory(path: str | Path, fsync: bool = True):
    """A directory written whole or not at all: yields a new, empty directory beside
    ``path`` (``.<name>.<random>.tmp``, the mode of the directory it replaces, or a new
    one's) for the caller to fill; when the block ends normally every file in it is
    flushed (``fsync``) and it takes ``path``'s place: an existing ``path`` is first
    renamed aside, removed once the new one stands (put back if the new one cannot be
    moved in). On any exception the temporary is removed and ``path`` is untouched. A
    symbolic link at ``path`` is replaced itself (a directory is not written through)."""
    path = Path(path)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX, dir=path.parent))
    try:
        os.chmod(tmp, path.stat().st_mode & 0o7777 if path.is_dir() and not path.is_symlink()
                 else 0o777 & ~UMASK)
        yield tmp
        if fsync:
            fsync_tree(tmp)
        if os.path.lexists(path):
            old = tmp.with_name(tmp.name[:-len(TMP_SUFFIX)] + ".old" + TMP_SUFFIX)  # unique
            os.replace(path, old)
            try:
                os.replace(tmp, path)
            except BaseException:
                os.replace(old, path)
                raise
            if old.is_symlink():
                old.unlink()
            else:
                shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if fsync:
        fsync_dir(path.parent)


class OutputBusyError(OutputError):
    """Another kinbi process is writing the same output."""


class OutputLock:
    """One writer per output: an exclusive, non-blocking ``flock`` on ``.<name>.lock``
    beside ``target`` (a file or a directory), held for the ``with`` block; a second writer
    gets :class:`OutputBusyError` at once, naming ``what`` (the lock dies with its process,
    so a killed writer blocks no one; its file is removed on a clean exit)."""

    def __init__(self, target: str | Path, what: str = "output"):
        self.target = Path(target)
        self.path = self.target.with_name(f".{self.target.name}.lock")
        self.what = what
        self._file: IO[str] | None = None

    def __enter__(self) -> OutputLock:
        import fcntl

        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "a")
        except OSError as exc:
            raise OutputError(f"{self.target}: cannot write the {self.what} there "
                              f"({os_reason(exc)})") from None
        try:
            fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._file.close()
            self._file = None
            raise OutputBusyError(f"{self.target}: another kinbi process is writing this "
                                  f"{self.what}; wait for it or choose another output") from None
        return self

    def __exit__(self, *exc) -> None:
        import fcntl

        if self._file is not None:
            with contextlib.suppress(OSError):
                self.path.unlink()
            fcntl.flock(self._file, fcntl.LOCK_UN)
            self._file.close()
            self._file = None


def symlink_atomic(link: str | Path, target: str) -> None:
    """Point ``link`` at ``target`` (a path as a symbolic link holds it, e.g. relative):
    a link made under a unique temporary name beside it and renamed over it, so that a
    reader sees the old link or the new one, never none."""
    link = Path(link)
    tmp = temporary_beside(link)
    try:
        tmp.unlink()  # the name is ours; the link takes its place
        os.symlink(target, tmp)
        os.replace(tmp, link)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(link.parent)


def write_text_atomic(path: str | Path, text: str) -> None:
    """``text`` at ``path`` through :func:`atomic_path`."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json_atomic(path: Path, payload: dict) -> None:
    """``payload`` as indented JSON at ``path``: written beside it and renamed, so an
    existing file is never left half-written. Where that fails late (a disk that filled
    during the run), the result is not lost: it goes to :func:`fallback_path` and the
    OutputError says where (or, failing that too, that nothing could be saved)."""
    text = json.dumps(payload, indent=2) + "\n"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(path, text)
    except OSError as exc:
        saved = _save_elsewhere(path, text)
        raise OutputError(f"{path}: cannot write ({os_reason(exc)}); "
                          + (f"the result is saved in {saved} instead" if saved else
                             "no other place to save the result could be written either")
                          ) from None


def fallback_path(path: Path) -> Path:
    """Where a result meant for ``path`` goes when ``path`` cannot be written: the
    system's temporary directory (``$TMPDIR``), a name no other run takes."""
    fd, name = tempfile.mkstemp(prefix=f"kinbi-{path.stem}-", suffix=path.suffix or ".json")
    os.close(fd)
    return Path(name)


def _save_elsewhere(path: Path, text: str) -> Path | None:
    try:
        other = fallback_path(path)
    except OSError:
        return None
    try:
        other.write_text(text)
    except OSError:
        with contextlib.suppress(OSError):
            other.unlink()
        return None
    return other


LOW_SPACE = 1 << 20
"""Free bytes [B] below which a directory's disk counts as full (:func:`disk_nearly_full`)."""


def disk_nearly_full(directory: str | Path) -> bool:
    """Whether the disk holding ``directory`` has less than :data:`LOW_SPACE` free (a
    writer that only reports a broken pipe, as ffmpeg does, then most likely ran out)."""
    try:
        return shutil.disk_usage(directory).free < LOW_SPACE
    except OSError:
        return False


def check_mp4(path: str | Path, frames: int) -> None:
    """Raise an ``OSError`` unless the mp4 at ``path`` holds ``frames`` frames as ffmpeg
    reads it back: ``ENOSPC`` where the disk is (nearly) full, else ``EIO`` naming what
    was found. Costs one ``ffmpeg -c copy`` pass over the file (~0.2 s for 150 frames at
    640 x 480)."""
    import imageio_ffmpeg

    path = Path(path)
    try:
        found = imageio_ffmpeg.count_frames_and_secs(str(path))[0]
    except (RuntimeError, OSError, ValueError):  # unreadable: cut short before its index
        found = None
    if found == frames:
        return
    if disk_nearly_full(path.parent):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
    raise OSError(errno.EIO, f"ffmpeg wrote {'an unreadable file' if found is None else found}"
                             f" for {frames} frames", str(path))
