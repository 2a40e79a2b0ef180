"""Policies that ship with kinbi, named ``pretrained:<name>`` wherever a checkpoint is
accepted (``kinbi eval --checkpoint``, ``kinbi view --checkpoint``,
``kinbi.learn.load_policy``); ``kinbi pretrained list`` shows them.

Each is a directory here holding what a checkpoint needs to act (``policy.json`` and the
evaluated, EMA weights ``ema.safetensors``; no optimiser state) and ``provenance.json``:
the study, preset and cell it was trained in, its dataset's SHA-256, its training config,
optimiser steps, core-minutes (steps times the measured CPU cost of one) and the wall
minutes it took on the shared machine, and its success on the held-out evaluation seeds.
:data:`CATALOGUE` names the cells; ``kinbi pretrained build --source OUT`` copies them
again from a study's step cache (:func:`kinbi.experiments.pretrained.build`).
"""

from __future__ import annotations

import json
from pathlib import Path

from kinbi.errors import UnknownNameError

HERE = Path(__file__).parent
PREFIX = "pretrained:"

CATALOGUE = {
    "dp-lift": {"study": "sanity", "preset": "budget", "task": "lift",
                "policy": "dp[lr=0.001]", "seed": 0},
    "fm-lift": {"study": "sanity", "preset": "budget", "task": "lift",
                "policy": "fm[lr=0.001]", "seed": 0},
    "noipa-lift": {"study": "sanity", "preset": "budget", "task": "lift",
                   "policy": "noipa[batch_size=32]", "seed": 0},
    "actionflow-lift": {"study": "recipe", "preset": "cpu", "task": "lift",
                        "policy": "actionflow", "seed": 0},
    "actionflow-handover_simple": {"study": "sanity", "preset": "budget",
                                   "task": "handover_simple",
                                   "policy": "actionflow[batch_size=32]", "seed": 0},
    "noipa-handover_simple": {"study": "sanity", "preset": "budget", "task": "handover_simple",
                              "policy": "noipa[batch_size=32]", "seed": 0},
}
"""name -> the study cell it is copied from (the policy as the study names it)."""


def names() -> list[str]:
    """The shipped policies' names (those with a directory here)."""
    return sorted(p.name for p in HERE.iterdir() if (p / "provenance.json").is_file())


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint directory for ``path``: ``pretrained:<name>`` is the shipped one of that
    name (UnknownNameError listing them if none), anything else is a path."""
    text = str(path)
    if not text.startswith(PREFIX):
        return Path(path)
    name = text[len(PREFIX):]
    if name not in names():
        raise UnknownNameError("pretrained policy", name, names())
    return HERE / name


def provenance(name: str) -> dict:
    """What ``provenance.json`` of a shipped policy says (module doc)."""
    return json.loads((resolve_checkpoint(PREFIX + name) / "provenance.json").read_text())
