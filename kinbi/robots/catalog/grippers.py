"""Grippers that mount on any arm's flange (:class:`~kinbi.robots.gripper.GripperSpec`)."""

from kinbi.robots.gripper import GripperSpec, register_gripper

PANDA_HAND = register_gripper(GripperSpec(
    name="panda_hand",
    urdf="panda_description/urdf/panda.urdf",
    root_link="panda_hand",
    tcp_link="panda_hand_tcp",
    joints=("panda_finger_joint1", "panda_finger_joint2"),
    open=0.04,
    closed=0.0,
    description="Franka hand, two parallel fingers, 8 cm stroke",
))
"""The Franka hand from the Panda's own URDF; the hand every cross-arm type carries."""
