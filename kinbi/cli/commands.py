"""The table of ``kinbi`` commands: the words that name each, and the class that runs it.

A command class lives in its group's module (``kinbi.cli.dataset.DatasetInfo``); the module
is imported only when its command runs, so ``kinbi robots list`` does not import torch.
The usage lines read each class's docstring from its source (no import).
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
from functools import cache
from pathlib import Path

from kinbi.errors import UnknownNameError

COMMANDS: dict[tuple[str, ...], str] = {
    ("robots", "list"): "robots.RobotsList",
    ("robots", "check"): "robots.RobotsCheck",
    ("expert",): "expert.Expert",
    ("collect",): "collect.Collect",
    ("dataset", "info"): "dataset.DatasetInfo",
    ("dataset", "verify"): "dataset.DatasetVerify",
    ("dataset", "extract"): "dataset.DatasetExtract",
    ("dataset", "export"): "dataset.DatasetExport",
    ("dataset", "import"): "dataset.DatasetImport",
    ("train",): "train.Train",
    ("eval",): "eval.Eval",
    ("experiment",): "experiment.Experiment",
    ("experiment", "report"): "experiment.ExperimentReport",
    ("view",): "view.View",
    ("pretrained", "list"): "pretrained.PretrainedList",
    ("pretrained", "build"): "pretrained.PretrainedBuild",
    ("bench", "control"): "bench.BenchControl",
    ("bench", "tasks"): "bench.BenchTasks",
    ("bench", "collect"): "bench.BenchCollect",
    ("bench", "policy"): "bench.BenchPolicy",
    ("bench", "train"): "bench.BenchTrain",
    ("bench", "eval"): "bench.BenchEval",
}
"""Command words → ``module.Class`` under :mod:`kinbi.cli`."""


def command_class(words: tuple[str, ...]) -> type:
    """The class of the command ``words`` (its group's module imported now)."""
    module, name = COMMANDS[words].split(".")
    return getattr(importlib.import_module(f"kinbi.cli.{module}"), name)


@cache
def _docstrings(module: str) -> dict[str, str]:
    spec = importlib.util.find_spec(f"kinbi.cli.{module}")
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError(f"kinbi.cli.{module} has no source file")
    tree = ast.parse(Path(spec.origin).read_text())
    return {node.name: ast.get_docstring(node) or "" for node in tree.body
            if isinstance(node, ast.ClassDef)}


def summary(words: tuple[str, ...]) -> str:
    """The first paragraph of the command's docstring (on one line), read from its module's
    source."""
    module, name = COMMANDS[words].split(".")
    return " ".join(_docstrings(module)[name].split("\n\n")[0].split())


def resolve(argv: list[str]) -> tuple[tuple[str, ...], list[str]]:
    """The command words at the start of ``argv`` (two words before one) and the rest."""
    for n in (2, 1):
        words = tuple(argv[:n])
        if words in COMMANDS:
            return words, argv[n:]
    known = sorted({" ".join(w) for w in COMMANDS})
    raise UnknownNameError("command", " ".join(argv[:2]), known)


def _lines(commands: list[tuple[str, ...]]) -> list[str]:
    width = max(len(" ".join(w)) for w in COMMANDS)
    return [f"  kinbi {' '.join(w):{width}s}  {summary(w)}" for w in commands]


def usage() -> str:
    """Every command with its summary."""
    return "\n".join(["usage: kinbi COMMAND [OPTIONS]   (kinbi COMMAND --help for options)", "",
                      *_lines(list(COMMANDS))])


def group_usage(word: str) -> str | None:
    """Usage of a command group (``kinbi dataset``): its commands, and the one-word command
    of the same name (``kinbi experiment NAME``) if there is one; None if ``word`` is no
    group."""
    group: list[tuple[str, ...]] = [w for w in COMMANDS if len(w) == 2 and w[0] == word]
    if not group:
        return None
    if (word,) in COMMANDS:
        group.insert(0, (word,))
    return "\n".join([f"usage: kinbi {word} COMMAND [OPTIONS]   (kinbi {word} COMMAND --help)",
                      "", *_lines(group)])
