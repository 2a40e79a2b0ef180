"""kinbi's tasks, one module each.

Every module of this package is imported when :mod:`kinbi.tasks` is, and registers its
tasks with :func:`~kinbi.tasks.registry.register_task`: a new file here is a new task, with
no list to edit. (A user's own package adds tasks through the ``kinbi.tasks`` entry-point
group instead, :mod:`kinbi.tasks.registry`.) The toolkit the tasks share (objects,
containers, the hammer, grasps, contacts, the expert) lives beside this package, in
:mod:`kinbi.tasks`.
"""

import importlib
import pkgutil

for _module in pkgutil.iter_modules(__path__, f"{__name__}."):
    importlib.import_module(_module.name)
