import pytest

from kinbi.errors import ConfigError, FrameNotFoundError, UnknownNameError
from kinbi.robots.loader import spec_from_urdf
from kinbi.robots.spec import ArmSpec, get_arm, list_arms
from kinbi.robots.urdf import robots_dir


def test_registry_has_panda_and_z1_with_grippers():
    assert {"panda", "z1"} <= set(list_arms())
    for name in ("panda", "z1"):
        spec = get_arm(name)
        assert spec.has_gripper and spec.urdf_path.is_file()
        assert len(spec.home) == len(spec.arm_joints)


def test_unknown_robot_lists_valid_names():
    with pytest.raises(UnknownNameError) as info:
        get_arm("ur10e")
    assert "panda" in str(info.value) and "z1" in str(info.value)


def test_from_urdf_finds_the_chain_to_the_frame():
    spec = spec_from_urdf(robots_dir() / "ur_description/urdf/ur5_robot.urdf", "tool0")
    assert spec.arm_joints == ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
                               "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")


def test_from_urdf_unknown_frame_names_the_frames_it_has():
    with pytest.raises(FrameNotFoundError) as info:
        spec_from_urdf(robots_dir() / "panda_description/urdf/panda.urdf", "flange")
    assert "panda_hand_tcp" in str(info.value) and "panda_link7" in str(info.value)


def test_spec_validation():
    with pytest.raises(ConfigError, match="home"):
        ArmSpec(name="x", urdf="a.urdf", ee_parent="l", arm_joints=("a", "b"), home=(0.0,))
    with pytest.raises(ConfigError, match="quaternion"):
        ArmSpec(name="x", urdf="a.urdf", ee_parent="l", arm_joints=("a",), home=(0.0,),
                tcp_quat=(1.0, 1.0, 0.0, 0.0))
