"""The one clock of every kinbi simulation: 500 Hz physics under a 20 Hz controller.

A control step (a policy or expert action, one PoseTargets) lasts ``CONTROL_DT`` and is
``SUBSTEPS`` physics steps of ``PHYSICS_DT`` each.
"""

from __future__ import annotations

PHYSICS_DT = 0.002
"""Physics step [s] (500 Hz): the ``timestep`` of every kinbi scene."""

SUBSTEPS = 25
"""Physics substeps per control step: 500 Hz physics under a 20 Hz policy."""

CONTROL_DT = 0.05
"""Control period [s] (20 Hz), ``SUBSTEPS * PHYSICS_DT``."""

CONTROL_HZ = 20
"""Control rate [1/s]: video frames per second, dataset fps."""

assert CONTROL_DT == SUBSTEPS * PHYSICS_DT and CONTROL_HZ * CONTROL_DT == 1.0
