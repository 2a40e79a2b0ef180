"""UFactory xArm7: its flange (``xarm7_flange``, not registered) and ``xarm7``, carrying the
Panda hand."""

from kinbi.robots.catalog.grippers import PANDA_HAND
from kinbi.robots.spec import ArmNotes, ArmSpec, register_arm

XARM7_BASE_OFFSET = (0.03, 0.0, 0.0)
"""3 cm nearer the workspace than the Panda [m]: peg_in_hole's wide rig (1.5 m) is beyond the
shorter xArm7 from the Panda's base pose (0/20 plans feasible); 6 cm put the low targets
near the base (quad_insert's handles, place_ball's ball) too close for the plan check (about
1 seed in 20 refused); from 3 cm the plan check passes seeds 0-99 of every task but one
(hinged_bin seed 18)."""

XARM7_FLANGE = ArmSpec(
    name="xarm7_flange",
    urdf="xarm_description/urdf/xarm7.urdf",
    ee_parent="link_eef",
    arm_joints=tuple(f"joint{i}" for i in range(1, 8)),
    home=(0.0, -0.585, 0.0, 1.1953, 0.0, 1.7802, 0.0),
    armature=0.1,
    damping=0.5,
    base_offset=XARM7_BASE_OFFSET,
    # the URDF's 1 N m of dry friction per joint stalls a compliant OSC ~15 mm short of its
    # target (as the Z1's); kinbi models a back-drivable xArm7 with 0.05 N m
    frictionloss=0.05,
    description="UFactory xArm7, 7 DoF",
)
"""The bare xArm7, ending in its ``link_eef`` flange."""

XARM7 = register_arm(XARM7_FLANGE.with_gripper(PANDA_HAND, name="xarm7"),
                     notes=ArmNotes(cross_arm=True))
