"""Arms and grippers: their descriptions, the two engines' models of them, and rigs of two.

Importing this package registers the built-in catalogue (:mod:`kinbi.robots.catalog`), so
:func:`get_arm` and :func:`get_gripper` know every built-in name wherever they are imported
from; a user's own package adds more through the ``kinbi.arms`` / ``kinbi.grippers``
entry-point groups (docs/adding-an-arm.md).
"""

from kinbi.robots import catalog  # noqa: F401 (registers the built-in arms and grippers)
from kinbi.robots.gripper import GripperSpec, get_gripper, list_grippers, register_gripper
from kinbi.robots.spec import ArmNotes, ArmSpec, arm_notes, get_arm, list_arms, register_arm

__all__ = ["ArmNotes", "ArmSpec", "GripperSpec", "arm_notes", "get_arm", "get_gripper",
           "list_arms", "list_grippers", "register_arm", "register_gripper"]
