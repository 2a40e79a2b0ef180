"""The built-in arms and grippers, one module per family, each registering what it declares.

Every module of this package is imported (no list to edit: a new family's module is found
by :func:`pkgutil.iter_modules`), and importing :mod:`kinbi.robots` imports this package, so
the built-in entries are registered before anything of kinbi looks an arm up. A user's own
arms belong in the user's own package, registered through the ``kinbi.arms`` and
``kinbi.grippers`` entry-point groups (docs/adding-an-arm.md).

Every arm here that carries the Panda hand has a home that puts its TCP at the Panda's home
TCP pose in the world (:func:`kinbi.robots.home.matched_home`, checked by
tests/robots/test_grippers.py), and a ``base_offset`` where it could not reach the tasks'
workspace from the Panda's base pose (docs/benchmarks.md, "Other arms").
"""

from __future__ import annotations

import importlib
import pkgutil


def _import_every_module() -> tuple[str, ...]:
    """Import each module of this package once (sorted by name); their names."""
    names = tuple(sorted(m.name for m in pkgutil.iter_modules(__path__)))
    for name in names:
        importlib.import_module(f"{__name__}.{name}")
    return names


FAMILIES = _import_every_module()
"""The catalogue's modules (arm families, and ``grippers``)."""
