"""What every ``kinbi`` command shares: exit statuses, the SIGTERM exception, JSON results."""

from __future__ import annotations

import contextlib
import io
import re
import sys
from pathlib import Path

from kinbi.errors import ConfigError
from kinbi.outputs import write_json_atomic

EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
"""128 + SIGINT, as a shell reports Ctrl-C."""
EXIT_TERMINATED = 143
"""128 + SIGTERM."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C so that every command stops the same
    way (workers ended, files consistent) and exits with 143."""


def on_sigterm(signum, frame):
    raise Terminated()


def write_json(path: Path | None, payload: dict) -> None:
    """``payload`` as JSON at ``path`` (None: nowhere)."""
    if path is not None:
        write_json_atomic(path, payload)  # an existing file is never left half-written


def parse_flags(command: type, args: list[str], prog: str):
    """``tyro.cli(command, args)``; a flag tyro cannot parse (unknown, mistyped, missing)
    is a :class:`~kinbi.errors.ConfigError` on one line instead of tyro's box of lines.
    ``--help`` prints and exits as ever; whatever else tyro writes to stderr is passed on."""
    import tyro

    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return tyro.cli(command, args=args, prog=prog)
    except SystemExit as exc:
        if exc.code not in (0, None):
            raise ConfigError(usage_error_line(captured.getvalue(), prog)) from None
        raise
    finally:
        if not isinstance(sys.exc_info()[1], ConfigError):
            sys.stderr.write(captured.getvalue())


def usage_error_line(box: str, prog: str) -> str:
    """The message of a tyro error box on one line: its first section, the flags it
    suggests ("Perhaps you meant"), and where the help is. tyro draws the box with
    box-drawing characters on a terminal and as plain lines (the title, then sections
    between lines of dashes) elsewhere; both read the same here."""
    lines = [re.sub(r"[\u2500-\u257f]", "", line).strip().strip("|").strip()
             for line in box.splitlines() if line.strip()]
    sections: list[list[str]] = [[]]
    for text in lines[1:]:  # the first line is the box's title
        if set(text) <= set("-"):  # a rule (empty once its box characters are gone)
            sections.append([])
        else:
            sections[-1].append(text)
    sections = [s for s in sections if s and not s[0].startswith("For full helptext")]
    if not sections:
        return f"cannot parse the arguments; see {prog} --help"
    message = " ".join(sections[0]).rstrip(".")
    for section in sections[1:]:
        if section[0].startswith("Perhaps you meant"):
            flags = [t.split()[0] for t in section[1:] if t.startswith("--")]
            if flags:
                message += f"; perhaps you meant {', '.join(flags)}"
    return f"{message}; see {prog} --help"
