"""Universal Robots UR5: its flange (``ur5_flange``, not registered) and ``ur5``, carrying the
Panda hand on a 3 cm spacer."""

from kinbi.robots.catalog.grippers import PANDA_HAND
from kinbi.robots.spec import ArmNotes, ArmSpec, register_arm

UR5_FLANGE = ArmSpec(
    name="ur5_flange",
    urdf="ur_description/urdf/ur5_robot.urdf",
    ee_parent="tool0",
    arm_joints=("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
                "wrist_2_joint", "wrist_3_joint"),
    home=(-0.3636, -1.9384, 1.442, -1.0744, -1.5708, -1.9344),
    armature=0.1,
    damping=0.5,
    description="Universal Robots UR5, 6 DoF",
)
"""The bare UR5, ending in its ``tool0`` flange (a base for :meth:`ArmSpec.with_gripper`)."""

UR5_BASE_OFFSET = (0.10, 0.40, 0.0)
"""From the Panda's base pose the hand-over's presenting pose (a horizontal approach across
the UR5's reach plane) puts wrist_2 at -3.0, 0.14 rad from its singularity, and the OSC's
path crosses it (docs/benchmarks.md). Standing 40 cm to the side (its own +y) and 10 cm
nearer the workspace turns the reach plane off that approach [m]."""
UR5_SPACER = 0.03
"""Keeps the hand clear of the forearm at :data:`UR5_BASE_OFFSET`'s approach [m]."""

UR5 = register_arm(
    UR5_FLANGE.with_gripper(PANDA_HAND, name="ur5", spacer=UR5_SPACER,
                            base_offset=UR5_BASE_OFFSET,
                            home=(-1.3383, -1.575, 1.0739, -1.0697, -1.5708, -2.9091)),
    notes=ArmNotes(cross_arm=True, mixed_rig_left="panda"))
