"""The ``kinbi`` command.

    kinbi robots list
    kinbi robots check NAME | --urdf PATH --ee FRAME   [--json FILE]
    kinbi bench control [--backend osc|ik] [--arm NAME] [--solver daqp|osqp] [--json FILE]
    kinbi bench tasks [--task NAME] [--json FILE]
    kinbi bench collect [--task NAME] [--episodes N] [--workers 1 2] [--executor local|ray]
                        [--json FILE]
    kinbi expert --task NAME --episodes N --seed S [--backend osc|ik] [--json FILE]
    kinbi collect --task NAME --episodes N --out FILE [--workers W] [--seed S]
                  [--backend osc|ik] [--arm panda|z1] [--executor local|ray]
                  [--ray-address ADDR]
    kinbi dataset info FILE [--json OUT]
    kinbi dataset verify FILE
    kinbi dataset extract FILE --out NEW --view poses|images
    kinbi dataset export FILE --format lerobot --out DIR [--images]
    kinbi dataset import DIR --task NAME --out FILE
    kinbi train --dataset FILE --policy dp|fm|actionflow|noipa [--epochs E] [--out DIR]
    kinbi eval --checkpoint DIR --episodes N [--task T] [--transform "x y z yaw"]
               [--video FILE.mp4] [--executor local|ray] [--ray-address ADDR]
    kinbi experiment sanity|sample_efficiency|invariance --preset ci|cpu|thesis [--out DIR]
                     [--workers W] [--transform "x y z yaw_deg" ...]
                     [--executor local|ray] [--ray-address ADDR]
                     [--tasks T ...] [--policies P ...]
    kinbi view --task NAME [--expert | --checkpoint DIR | --dataset FILE | --teleop]
               [--seed S] [--host 127.0.0.1] [--port 8080] [--screenshot PNG]

User errors (unknown names, bad files, impossible settings) print one line on stderr and exit
with status 2; a failed check exits with status 1.

One module per command group (:mod:`kinbi.cli.robots`, ``expert``, ``collect``, ``dataset``,
``train``, ``eval``, ``experiment``, ``view``, ``bench``), each command a dataclass that tyro
parses and whose ``run()`` returns the exit status; where a config dataclass exists the
command's flags are made from it (:mod:`kinbi.cli.flags`). :mod:`kinbi.cli.commands` maps
the command words to the classes, :mod:`kinbi.cli.checks` holds the checks every command
passes before it runs.
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Sequence

from kinbi.cli.base import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    EXIT_USAGE,
    Terminated,
    on_sigterm,
)
from kinbi.cli.checks import check_arguments, check_outputs
from kinbi.cli.commands import command_class, group_usage, resolve, usage
from kinbi.cli.flags import tidy_help
from kinbi.errors import KinbiError
from kinbi.scripts import (
    parse_flags,
    run_script,  # noqa: F401 (kinbi.cli.run_script, as before kinbi.scripts)
)

RESUMABLE = ("collect", "train")
"""Commands whose interrupted run the same command continues (experiment says so itself)."""

_on_sigterm = on_sigterm  # the name tests and callers used before the package


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``kinbi`` console script; returns the exit status."""
    import signal

    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0 if argv else EXIT_USAGE
    group = group_usage(argv[0])
    if group is not None and (len(argv) == 1 or argv[1] in ("-h", "--help")):
        print(group)
        return 0 if len(argv) > 1 else EXIT_USAGE
    warnings.filterwarnings("ignore", module="qpsolvers")
    from kinbi.sim.render import default_offscreen_gl

    default_offscreen_gl()  # headless: render offscreen through OSMesa (videos, images)
    if threading_main():
        signal.signal(signal.SIGTERM, on_sigterm)
    words: Sequence[str] = ()
    try:
        words, rest = resolve(argv)
        command = parse_flags(tidy_help(command_class(words)), rest,
                              f"kinbi {' '.join(words)}")
        check_arguments(command)
        check_outputs(command)
        return command.run()
    except KinbiError as exc:
        print(f"kinbi: error: {' '.join(str(exc).split())}", file=sys.stderr)  # one line
        return EXIT_USAGE
    except KeyboardInterrupt as exc:
        code = EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED
        again = ("; run the same command again to continue" if words and words[0] in RESUMABLE
                 else "")  # collect and train continue; the others start over
        print(f"kinbi: {'terminated' if code == EXIT_TERMINATED else 'interrupted'}: "
              f"files written so far are complete{again}", file=sys.stderr)
        return code
    except BrokenPipeError:  # `kinbi ... | head`: the reader left; say nothing more
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_FAILED


def threading_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
