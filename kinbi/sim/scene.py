"""Scene building: floor, table, lights, camera and the bimanual rig in one ``MjSpec``.

The physics options are fixed here for every kinbi scene: 500 Hz (``timestep`` 2 ms) with
the ``implicitfast`` integrator, which integrates joint damping implicitly. A task may pick
its :class:`FrictionModel` (friction cone and impratio), documented there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import mujoco

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.sim.timing import PHYSICS_DT


class Mountable(Protocol):
    """What a scene holds besides table and objects: anything that adds its bodies to an
    ``MjSpec`` (a :class:`~kinbi.robots.rig.BimanualRig`; the simulation floor does not know
    robots)."""

    def attach_to(self, scene: mujoco.MjSpec) -> None: ...


@dataclass(frozen=True)
class TableSpec:
    """A box table centred under the world origin, top surface at ``height``.

    Attributes:
        size: full x, y extent of the top [m].
        height: z of the top surface [m].
        thickness: thickness of the top [m].
        friction: sliding, torsional, rolling friction of the top.
    """

    size: tuple[float, float] = (0.8, 1.2)
    height: float = 0.0
    thickness: float = 0.05
    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001)

    def __post_init__(self) -> None:
        if min(self.size) <= 0 or self.thickness <= 0:
            raise ConfigError(f"table size and thickness must be > 0, got {self}")


TABLE_GEOM = "table"
CONES = ("pyramidal", "elliptic")


@dataclass(frozen=True)
class FrictionModel:
    """How MuJoCo's solver treats friction in a task's scene.

    With the default pyramidal cone and ``impratio`` 1, friction is as soft as the normal
    contact, so a grasp under a steady torque (a hammer held near one end) creeps: the
    object turns in the fingers at a rate proportional to the load, although the forces lie
    well inside the friction cone. An elliptic cone with ``impratio`` > 1 makes the friction
    dimensions stiffer than the normal one (MuJoCo's recommendation for grasping) and stops
    the creep; a held hammer then slips only when the load really exceeds the friction.

    Attributes:
        cone: ``pyramidal`` or ``elliptic``.
        impratio: ratio of frictional to normal constraint impedance (>= 1).
    """

    cone: str = "pyramidal"
    impratio: float = 1.0

    def __post_init__(self) -> None:
        if self.cone not in CONES:
            raise UnknownNameError("friction cone", self.cone, CONES)
        if not self.impratio >= 1.0:
            raise ConfigError(f"impratio must be >= 1, got {self.impratio}")

    def apply(self, spec: mujoco.MjSpec) -> None:
        spec.option.cone = (mujoco.mjtCone.mjCONE_PYRAMIDAL if self.cone == "pyramidal"
                            else mujoco.mjtCone.mjCONE_ELLIPTIC)
        spec.option.impratio = self.impratio


GRASP_FRICTION = FrictionModel("elliptic", 10.0)
"""The friction model of the tasks whose grasps carry objects by one end (the hammer)."""


def build_scene(rig: Mountable, table: TableSpec | None = TableSpec(),
                friction: FrictionModel = FrictionModel()) -> mujoco.MjSpec:
    """The rig on a table, with floor, light and a camera (``overview``).

    The arms' bases stand at the rig's base poses; with the default rig (height 0) they stand
    on the table top plane at z = ``table.height``.
    """
    spec = mujoco.MjSpec()
    spec.modelname = "kinbi"
    spec.option.timestep = PHYSICS_DT
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    friction.apply(spec)
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480
    world = spec.worldbody
    floor_z = (table.height if table else 0.0) - 0.75
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.05],
                   pos=[0, 0, floor_z], rgba=[0.25, 0.27, 0.3, 1])
    if table is not None:
        world.add_geom(name=TABLE_GEOM, type=mujoco.mjtGeom.mjGEOM_BOX,
                       size=[table.size[0] / 2, table.size[1] / 2, table.thickness / 2],
                       pos=[0, 0, table.height - table.thickness / 2],
                       friction=list(table.friction), rgba=[0.6, 0.5, 0.4, 1])
    world.add_light(name="key", pos=[0, 0, 3], dir=[0, 0, -1], castshadow=False)
    world.add_camera(name="overview", pos=[1.8, 0, 1.2], xyaxes=[0, 1, 0, -0.5, 0, 0.87])
    rig.attach_to(spec)
    return spec
