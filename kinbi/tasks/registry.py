"""Task registry: ``register_task``, ``make_task(name, **options)``, ``list_tasks()``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields

import pinocchio as pin

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.tasks.base import BimanualTask, TaskConfig, TaskDef

_TASKS: dict[str, Callable[[], tuple[TaskDef, pin.SE3 | None]]] = {}
_OPTIONS = {f.name for f in fields(TaskConfig)}


def register_task(name: str, factory: Callable[[], TaskDef],
                  transform: pin.SE3 | None = None) -> None:
    """Register ``factory`` under ``name``; ``transform`` is a built-in global transform
    (composed before any user-given one), as for ``lift_rotated``."""
    if name in _TASKS:
        raise ConfigError(f"task {name!r} is already registered")
    _TASKS[name] = lambda: (factory(), transform)


def list_tasks() -> list[str]:
    return sorted(_TASKS)


def make_task(name: str, render_mode: str | None = None, **options) -> BimanualTask:
    """Build the environment of task ``name``; options are :class:`TaskConfig` fields."""
    if name not in _TASKS:
        raise UnknownNameError("task", name, _TASKS)
    unknown = set(options) - _OPTIONS
    if unknown:
        raise UnknownNameError("task option", sorted(unknown)[0], _OPTIONS)
    task, builtin = _TASKS[name]()
    if builtin is not None:
        options["global_transform"] = options.get("global_transform", pin.SE3.Identity()) \
            * builtin
    return BimanualTask(task, TaskConfig(**options), render_mode=render_mode)
