"""The entry point of a runnable script (a demo, a benchmark): a typed ``main`` through tyro,
and :func:`parse_flags`, the tyro parse with one-line errors that the ``kinbi`` command
shares.

On the ground floor beside :mod:`kinbi.errors`, so that scripts need not import the ``kinbi``
command line to run.
"""

from __future__ import annotations

import contextlib
import io
import re
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from kinbi.errors import ConfigError, KinbiError

EXIT_USAGE = 2
"""Exit status of a user error (bad arguments, a bad file): one line on stderr."""


def run_script(main_fn: Callable[[Any], int | None], args_type: type) -> None:
    """Entry point of a demo script: parse ``args_type`` with tyro, run ``main_fn(args)``,
    exit with its status; user errors print one line and exit 2."""
    warnings.filterwarnings("ignore", module="qpsolvers")
    try:
        sys.exit(main_fn(parse_flags(args_type, sys.argv[1:], Path(sys.argv[0]).name)))
    except KinbiError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(EXIT_USAGE)


def parse_flags(command: type, args: Sequence[str], prog: str):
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
