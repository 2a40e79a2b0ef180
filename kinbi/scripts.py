"""The entry point of a runnable script (a demo, a benchmark): a typed ``main`` through tyro.

On the ground floor beside :mod:`kinbi.errors`, so that scripts need not import the ``kinbi``
command line to run.
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Callable
from typing import Any

import tyro

from kinbi.errors import KinbiError

EXIT_USAGE = 2
"""Exit status of a user error (bad arguments, a bad file): one line on stderr."""


def run_script(main_fn: Callable[[Any], int | None], args_type: type) -> None:
    """Entry point of a demo script: parse ``args_type`` with tyro, run ``main_fn(args)``,
    exit with its status; user errors print one line and exit 2."""
    warnings.filterwarnings("ignore", module="qpsolvers")
    try:
        sys.exit(main_fn(tyro.cli(args_type)))
    except KinbiError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(EXIT_USAGE)
