"""Bimanual tasks: ``make_task(name, **options)`` and ``list_tasks()``.

Importing this package registers every built-in task.
"""

from kinbi.tasks import (  # noqa: F401 (registers)
    handover,
    hinged_bin,
    lift,
    peg_in_hole,
    pick_place,
    place_ball,
    quad_insert,
    transport,
)
from kinbi.tasks.registry import list_tasks, make_task, register_task

__all__ = ["list_tasks", "make_task", "register_task"]
