"""Bimanual tasks: ``make_task(name, **options)`` and ``list_tasks()``.

Importing this package registers every built-in task.
"""

from kinbi.tasks import handover, lift, peg_in_hole, quad_insert  # noqa: F401 (registers)
from kinbi.tasks.registry import list_tasks, make_task, register_task

__all__ = ["list_tasks", "make_task", "register_task"]
