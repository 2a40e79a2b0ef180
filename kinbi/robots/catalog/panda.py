"""Franka Emika Panda: the reference arm (default of every command, left arm of a mixed rig)."""

from kinbi.robots.spec import ArmSpec, register_arm

PANDA = register_arm(ArmSpec(
    name="panda",
    urdf="panda_description/urdf/panda.urdf",
    ee_parent="panda_hand_tcp",
    arm_joints=tuple(f"panda_joint{i}" for i in range(1, 8)),
    home=(0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398),
    gripper_joints=("panda_finger_joint1", "panda_finger_joint2"),
    gripper_open=0.04,
    gripper_closed=0.0,
    armature=0.1,
    damping=0.5,
    description="Franka Emika Panda, 7 DoF, parallel two-finger gripper",
))
