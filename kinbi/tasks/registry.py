"""Task registry: ``register_task(TaskClass)``, ``make_task(name, **options)``, ``list_tasks()``.

A task is registered once, by its class: the name is the class's ``name`` attribute (a
variant of a task, such as ``lift_rotated``, is a second registration of the class under
another name with a built-in global transform). Where tasks come from:

* kinbi's catalogue, :mod:`kinbi.tasks.catalog` (one module per task, every module of it
  imported with :mod:`kinbi.tasks`);
* the entry-point group ``kinbi.tasks`` of installed packages, loaded on the first lookup
  in every process (the CLI, and each worker process that makes a task), so that a user's
  own package adds tasks with one line of its ``pyproject.toml``::

      [project.entry-points."kinbi.tasks"]
      my_tasks = "my_package.tasks"     # a module that calls register_task
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any, NamedTuple

import pinocchio as pin

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.registry import Registry
from kinbi.tasks.base import BimanualTask, TaskConfig, TaskDef

GROUP = "kinbi.tasks"
"""The entry-point group of installed packages' tasks."""


class TaskEntry(NamedTuple):
    """A registered task: its definition's class and a built-in global transform (composed
    before any user-given one; None for most tasks)."""

    task: type[TaskDef]
    transform: pin.SE3 | None = None


TASKS: Registry[TaskEntry] = Registry("task", group=GROUP)
"""Every task by name."""
_OPTIONS = {f.name for f in fields(TaskConfig)}


def register_task(task: type[TaskDef], name: str | None = None,
                  transform: pin.SE3 | None = None) -> type[TaskDef]:
    """Register the :class:`TaskDef` subclass ``task`` under its ``name`` attribute.

    ``name`` registers a variant under another name, with ``transform`` a built-in global
    transform (``register_task(LiftTask, name="lift_rotated", transform=...)``). Returns
    the class, so that it may decorate it."""
    if not (isinstance(task, type) and issubclass(task, TaskDef)):
        raise ConfigError(f"register_task takes a TaskDef subclass, whose `name` attribute "
                          f"is its name (register_task(MyTask)), got {task!r}")
    name = getattr(task, "name", None) if name is None else name
    if not isinstance(name, str) or not name:
        raise ConfigError(f"task class {task.__name__} has no `name` attribute")
    TASKS.register(name, TaskEntry(task, transform))
    return task


def list_tasks() -> list[str]:
    """Every registered task's name, sorted (installed packages' included)."""
    return TASKS.names()


def task_prompt(name: str) -> str | None:
    """The natural-language instruction of task ``name`` (its class's ``prompt``)."""
    return TASKS.get(name).task.prompt


def make_task(name: str, render_mode: str | None = None, **options: Any) -> BimanualTask:
    """Build the environment of task ``name``; options are :class:`TaskConfig` fields."""
    entry = TASKS.get(name)
    unknown = set(options) - _OPTIONS
    if unknown:
        raise UnknownNameError("task option", sorted(unknown)[0], _OPTIONS)
    if entry.transform is not None:
        options["global_transform"] = options.get("global_transform", pin.SE3.Identity()) \
            * entry.transform
    return BimanualTask(entry.task(), TaskConfig(**options), render_mode=render_mode)
