"""Bimanual tasks: ``make_task(name, **options)`` and ``list_tasks()``.

Importing this package registers every task of :mod:`kinbi.tasks.catalog`; the tasks of
installed packages (entry-point group ``kinbi.tasks``) join on the first lookup.
"""

from kinbi.tasks import catalog  # noqa: F401 (registers the catalogue's tasks)
from kinbi.tasks.registry import list_tasks, make_task, register_task, task_prompt

__all__ = ["list_tasks", "make_task", "register_task", "task_prompt"]
