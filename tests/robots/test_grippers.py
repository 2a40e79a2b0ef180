"""Grippers mounted on other arms' flanges, the registered arms and their rig placement."""

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from kinbi.cli import main
from kinbi.errors import ConfigError, FrameNotFoundError, UnknownNameError
from kinbi.robots.check import check_arm
from kinbi.robots.gripper import GripperMount, compose_urdf, get_gripper, list_grippers
from kinbi.robots.home import home_tcp, matched_home, reference_tcp
from kinbi.robots.loader import build_arm_mjspec, build_arm_pinocchio, spec_from_urdf
from kinbi.robots.rig import SIDES, BimanualRig, split_arms
from kinbi.robots.spec import TCP_FRAME, get_arm, list_arms
from kinbi.robots.urdf import robots_dir

COMPOSITES = ["ur5", "xarm7", "z1"]
"""Registered arms that carry the Panda hand on their flange."""


def test_registry_lists_the_arms_and_the_hand():
    assert {"panda", "ur5", "xarm7", "z1", "z1_tool"} <= set(list_arms())
    assert "panda_hand" in list_grippers()
    for name in COMPOSITES:
        spec = get_arm(name)
        assert spec.gripper_mount is not None and spec.gripper_mount.gripper.name == "panda_hand"
        assert spec.gripper_joints == ("panda_finger_joint1", "panda_finger_joint2")
    assert get_arm("z1_tool").gripper_joints == ("jointGripper",)  # the Z1's own jaw stays


@pytest.mark.parametrize("arm", COMPOSITES + ["z1_tool"])
def test_composite_engines_agree(arm):
    report = check_arm(get_arm(arm), base_poses=2, configurations=4, seed=3)
    assert report.fk_error <= 1e-9 and report.jacobian_mujoco_error <= 1e-9
    assert report.jacobian_fd_error <= 1e-6 and report.gravity_error <= 1e-6
    assert report.mass_matrix_error <= 1e-9 and report.ok, report


def test_composite_has_the_hand_and_not_what_the_flange_carried():
    z1 = build_arm_mjspec(get_arm("z1"))
    names = {b.name for b in z1.bodies}
    assert {"panda_hand", "panda_leftfinger", "panda_rightfinger", "panda_hand_tcp"} <= names
    assert not names & {"gripperStator", "gripperMover"}  # the Z1's own jaw is replaced
    assert len(z1.equalities) == 1  # the finger mimic
    assert len(z1.actuators) == 6 + 1
    model = build_arm_pinocchio(get_arm("z1"))
    assert model.nq == 6 + 2 and model.existFrame("panda_hand_tcp")


@pytest.mark.parametrize("arm", COMPOSITES)
def test_tcp_convention_and_hand_geometry_match_the_pandas(arm):
    """Fingers sit where the Panda's do in the TCP frame: +z approach, +y closing."""

    def fingers_in_tcp(spec):
        model = build_arm_pinocchio(spec)
        data = model.createData()
        q = pin.neutral(model)
        for name in spec.gripper_joints:
            q[model.joints[model.getJointId(name)].idx_q] = spec.gripper_open
        pin.framesForwardKinematics(model, data, q)
        T = data.oMf[model.getFrameId(TCP_FRAME)]
        return [T.actInv(data.oMf[model.getFrameId(f, pin.BODY)]).homogeneous
                for f in ("panda_leftfinger", "panda_rightfinger", "panda_hand")]

    for ours, panda in zip(fingers_in_tcp(get_arm(arm)), fingers_in_tcp(get_arm("panda")),
                           strict=True):
        assert np.allclose(ours, panda, atol=1e-12)


@pytest.mark.parametrize("arm", COMPOSITES)
def test_home_tcp_is_the_pandas_in_the_world(arm):
    for layout in ("opposed", "parallel"):
        panda = BimanualRig.make("panda", layout=layout).build_kinematics()
        other = BimanualRig.make(arm, layout=layout).build_kinematics()
        ref, got = panda.tcp_poses(panda.home_q()), other.tcp_poses(other.home_q())
        for side in SIDES:
            assert np.linalg.norm(ref[side].translation - got[side].translation) < 1e-3
            assert np.linalg.norm(pin.log3(ref[side].rotation.T @ got[side].rotation)) < 3e-3
    spec = get_arm(arm)
    lo = build_arm_pinocchio(spec).lowerPositionLimit
    assert np.all(np.isfinite(lo))


def test_matched_home_solves_to_the_reference():
    q = matched_home("xarm7", guesses=[get_arm("xarm7").home])
    T = home_tcp("xarm7", q)
    assert np.abs(T.actInv(reference_tcp("xarm7")).homogeneous - np.eye(4)).max() < 1e-7


def test_base_offset_moves_the_base_in_its_own_frame():
    z1 = get_arm("z1")
    for layout in ("opposed", "parallel"):
        panda, ours = BimanualRig.make("panda", layout=layout), BimanualRig.make("z1",
                                                                                layout=layout)
        for side in SIDES:
            offset = panda.base_pose(side).actInv(ours.base_pose(side).translation)
            assert np.allclose(offset, z1.base_offset, atol=1e-12)


def test_mixed_rig_by_name():
    rig = BimanualRig.make("panda+ur5")
    assert rig.left.arm.name == "panda" and rig.right.arm.name == "ur5"
    assert split_arms("xarm7") == ("xarm7", "xarm7")
    with pytest.raises(ConfigError, match="mixed rig"):
        split_arms("panda+")
    with pytest.raises(UnknownNameError):
        split_arms("panda+kuka")
    with pytest.raises(ConfigError):
        BimanualRig.make("panda+ur5", right_arm="z1")


def test_the_hand_remounted_on_the_pandas_flange_is_the_panda():
    """Bolting the hand to panda_link8 as the Panda's URDF does gives the same robot."""
    yaw = pin.Quaternion(pin.utils.rotate("z", -np.pi / 4))
    panda = get_arm("panda")
    remounted = replace(panda, name="panda_remounted").with_gripper(
        "panda_hand", flange="panda_link8", quat=(yaw.w, yaw.x, yaw.y, yaw.z))
    a, b = build_arm_pinocchio(panda), build_arm_pinocchio(remounted)
    assert a.nq == b.nq
    rng = np.random.default_rng(0)
    da, db = a.createData(), b.createData()
    for _ in range(5):
        q = rng.uniform(np.maximum(a.lowerPositionLimit, -3), np.minimum(a.upperPositionLimit, 3))
        pin.framesForwardKinematics(a, da, q)
        pin.framesForwardKinematics(b, db, q)
        for frame in (TCP_FRAME, "panda_leftfinger", "panda_rightfinger"):
            assert np.allclose(da.oMf[a.getFrameId(frame)].homogeneous,
                               db.oMf[b.getFrameId(frame)].homogeneous, atol=1e-12)
        assert np.allclose(pin.crba(a, da, q), pin.crba(b, db, q), atol=1e-12)
        assert np.allclose(pin.computeGeneralizedGravity(a, da, q),
                           pin.computeGeneralizedGravity(b, db, q), atol=1e-12)


def test_gripper_on_a_user_urdf():
    urdf = robots_dir() / "ur_description/urdf/ur3_robot.urdf"
    spec = spec_from_urdf(urdf, "tool0", name="ur3").with_gripper("panda_hand")
    assert spec.name == "ur3_panda_hand" and spec.ee_parent == "panda_hand_tcp"
    assert check_arm(spec, base_poses=1, configurations=2).ok


def test_mount_errors_name_the_problem():
    hand = get_gripper("panda_hand")
    panda_urdf = robots_dir() / "panda_description/urdf/panda.urdf"
    with pytest.raises(ConfigError, match="already has links or joints named"):
        compose_urdf(panda_urdf, GripperMount(hand, "panda_hand_tcp"))
    with pytest.raises(FrameNotFoundError):
        compose_urdf(robots_dir() / "ur_description/urdf/ur5_robot.urdf",
                     GripperMount(hand, "no_such_flange"))
    with pytest.raises(UnknownNameError):
        get_gripper("robotiq")
    with pytest.raises(ConfigError, match="quaternion"):
        GripperMount(hand, "tool0", quat=(1.0, 1.0, 0.0, 0.0))


def test_a_spacer_is_a_link_of_its_own_in_both_engines():
    """The hand sits ``spacer`` further along the flange's z; the cylinder's mass is in both
    engines, so they still agree."""
    from kinbi.robots.catalog.ur import UR5_FLANGE
    from kinbi.robots.gripper import SPACER_DENSITY

    plain = UR5_FLANGE.with_gripper("panda_hand", name="ur5_plain")
    spaced = UR5_FLANGE.with_gripper("panda_hand", name="ur5_spaced", spacer=0.05)
    assert spaced.gripper_mount.spacer == 0.05
    q = get_arm("ur5").home
    shift = home_tcp(plain, q).actInv(home_tcp(spaced, q))  # in the TCP frame, +z approach
    assert np.allclose(shift.translation, [0.0, 0.0, 0.05], atol=1e-12)
    assert np.allclose(shift.rotation, np.eye(3), atol=1e-12)
    radius = spaced.gripper_mount.spacer_radius
    mass = SPACER_DENSITY * np.pi * radius ** 2 * 0.05
    model = build_arm_pinocchio(spaced)
    assert model.existFrame("panda_hand_spacer")
    import mujoco
    mj = build_arm_mjspec(spaced).compile()
    body = mj.body("panda_hand_spacer")
    assert body.mass[0] == pytest.approx(mass, rel=1e-12)
    geoms = [g for g in range(mj.ngeom) if mj.geom_bodyid[g] == body.id]
    assert [mj.geom_type[g] for g in geoms] == [mujoco.mjtGeom.mjGEOM_CYLINDER]
    assert np.allclose(mj.geom_size[geoms[0]][:2], [radius, 0.0245])  # 0.5 mm clear each end
    total = lambda m: sum(i.mass for i in m.inertias)  # noqa: E731
    assert total(model) - total(build_arm_pinocchio(plain)) == pytest.approx(mass, rel=1e-9)
    report = check_arm(spaced, base_poses=2, configurations=4, seed=1)
    assert report.ok and report.fk_error <= 1e-9 and report.mass_matrix_error <= 1e-9


@pytest.mark.parametrize("spacer", [-0.01, float("nan"), 0.6])
def test_impossible_spacers_are_refused(spacer):
    with pytest.raises(ConfigError, match="spacer"):
        GripperMount(get_gripper("panda_hand"), "tool0", spacer=spacer)


def test_cli_checks_a_user_arm_with_the_hand(capsys):
    urdf = robots_dir() / "ur_description/urdf/ur5_robot.urdf"
    assert main(["robots", "check", "--urdf", str(urdf), "--ee", "tool0", "--gripper",
                 "panda_hand", "--base-poses", "1", "--configurations", "2"]) == 0
    out = capsys.readouterr().out
    assert "ur5_robot_panda_hand" in out and "OK" in out
    assert main(["robots", "check", "ur5", "--gripper", "panda_hand"]) == 2
    assert "--gripper goes with --urdf" in capsys.readouterr().err
    assert main(["robots", "check", "--urdf", str(urdf), "--ee", "tool0", "--gripper",
                 "panda_hand", "--spacer", "0.03", "--base-poses", "1",
                 "--configurations", "2"]) == 0
    assert "OK" in capsys.readouterr().out
    assert main(["robots", "check", "--urdf", str(urdf), "--ee", "tool0", "--spacer",
                 "0.03"]) == 2
    assert "--spacer goes with --gripper" in capsys.readouterr().err
