"""Unitree Z1: with its own one-jaw gripper (``z1_tool``, for the tool tasks), its flange
(``z1_flange``, not registered) and ``z1``, carrying the Panda hand on a pedestal."""

from dataclasses import replace

from kinbi.robots.catalog.grippers import PANDA_HAND
from kinbi.robots.spec import ArmNotes, ArmSpec, register_arm

Z1 = ArmSpec(
    name="z1",
    urdf="z1_description/urdf/z1.urdf",
    ee_parent="gripperStator",
    # between the jaws, 11 cm ahead of the stator; z (approach) along the stator's x axis
    tcp_pos=(0.11, 0.0, 0.0),
    tcp_quat=(0.7071067811865476, 0.0, 0.7071067811865476, 0.0),
    arm_joints=tuple(f"joint{i}" for i in range(1, 7)),
    home=(0.0, 1.34, -1.42, 0.99, 0.0, 0.0),
    gripper_joints=("jointGripper",),
    gripper_open=-1.5707,
    gripper_closed=0.0,
    armature=0.05,
    damping=0.3,
    # The URDF's 1-2 N m of dry friction stalls a compliant OSC several mm short of its
    # target; kinbi models a back-drivable Z1 with 0.05 N m.
    frictionloss=0.05,
    gripper_armature=0.01,
    gripper_kv=5.0,
    description="Unitree Z1, 6 DoF, one moving jaw",
)
"""The Z1 with its own jaw, as its URDF has it (registered as ``z1_tool``)."""

Z1_TOOL = register_arm(replace(
    Z1, name="z1_tool",
    description="Unitree Z1, 6 DoF, its own one-jaw gripper (a tool flange for the tool tasks)"))

Z1_FLANGE = replace(
    Z1, name="z1_flange", ee_parent="link06", tcp_pos=(0.0, 0.0, 0.0),
    tcp_quat=(1.0, 0.0, 0.0, 0.0), gripper_joints=(), gripper_open=0.0, gripper_closed=0.0,
    gripper_armature=0.0, gripper_kv=10.0, description="Unitree Z1, 6 DoF")
"""The bare Z1, ending in ``link06`` (its jaw goes when a gripper is mounted there)."""

Z1_BASE_OFFSET = (0.15, 0.0, 0.3)
"""The Z1 carrying a 20 cm hand reaches a band ~0.5 m high: it stands 15 cm nearer the
workspace than the Panda, on a 30 cm pedestal [m]."""

HANDOVER_BEYOND_REACH = "the hand-over poses are beyond the Z1 carrying the Panda hand"

Z1_HAND = register_arm(
    Z1_FLANGE.with_gripper(
        PANDA_HAND, flange="link06", pos=(0.051, 0.0, 0.0),
        # the hand's z (approach) along link06's x, as the Z1's own jaw, turned 180 deg about
        # it so that a TCP pointing down with +x forward is within joint6's +-160 deg
        quat=(0.0, 0.7071067811865476, 0.0, 0.7071067811865476), name="z1",
        home=(0.0, 1.3752, -1.1801, 1.3757, 0.0, 0.0), base_offset=Z1_BASE_OFFSET),
    notes=ArmNotes(
        cross_arm=True,
        # seed 0's plan is beyond the Z1's reach there (the plan check refuses it)
        expert_seeds={"hinged_bin": 1, "pick_place": 2, "transport": 1},
        unsolved={"handover": HANDOVER_BEYOND_REACH, "handover_simple": HANDOVER_BEYOND_REACH,
                  "quad_insert": "the handle grasps are beyond the Z1's reach"}))
"""``z1``: the Z1 with the Panda hand on ``link06`` (docs/benchmarks.md, "Other arms")."""
