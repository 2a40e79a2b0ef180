import mujoco
import numpy as np
import pinocchio as pin
import pytest

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.robots.binding import BindingError, RigBinding
from kinbi.robots.rig import SIDES, BimanualRig
from kinbi.sim.lie import random_pose
from kinbi.sim.scene import build_scene


@pytest.mark.parametrize("layout", ["opposed", "parallel"])
def test_scene_compiles_with_prefixed_arms_and_no_contact_at_home(layout):
    rig = BimanualRig.make("panda", layout=layout)
    model = build_scene(rig).compile()
    names = [model.actuator(i).name for i in range(model.nu)]
    assert names[:8] == [f"left/panda_joint{i}" for i in range(1, 8)] + ["left/gripper"]
    assert names[8:] == [f"right/panda_joint{i}" for i in range(1, 8)] + ["right/gripper"]
    assert model.neq == 2  # the finger mimic of each hand
    data = mujoco.MjData(model)
    kin = rig.build_kinematics()
    RigBinding(model, kin).set_q(data, kin.home_q())
    mujoco.mj_forward(model, data)
    assert data.ncon == 0


def test_mixed_arm_types():
    rig = BimanualRig.make("panda", right_arm="z1_tool")
    kin = rig.build_kinematics()
    assert kin.model.nq == 9 + 7
    assert BimanualRig.make("panda", right_arm="z1").build_kinematics().model.nq == 9 + 8
    model = build_scene(rig).compile()
    RigBinding(model, kin)


def test_global_transform_moves_every_base_and_tcp(rng):
    rig = BimanualRig.make("panda")
    T = random_pose(rng)
    moved = rig.transformed(T)
    kin, kin_moved = rig.build_kinematics(), moved.build_kinematics()
    q = kin.home_q()
    tcp, tcp_moved = kin.tcp_poses(q), kin_moved.tcp_poses(q)
    for side in SIDES:
        assert np.allclose((T * rig.base_pose(side)).homogeneous,
                           moved.base_pose(side).homogeneous, atol=1e-12)
        assert np.allclose((T * tcp[side]).homogeneous, tcp_moved[side].homogeneous, atol=1e-12)
    # and MuJoCo places the arms in the same spot
    model = build_scene(moved, table=None).compile()
    data = mujoco.MjData(model)
    binding = RigBinding(model, kin_moved)
    binding.set_q(data, q)
    mujoco.mj_kinematics(model, data)
    for side in SIDES:
        site = binding.tcp_site[side]
        assert np.allclose(data.site_xpos[site], tcp_moved[side].translation, atol=1e-12)


def test_per_arm_models_match_the_two_arm_model(rng):
    rig = BimanualRig.make("z1").transformed(random_pose(rng))
    kin = rig.build_kinematics()
    q = kin.home_q() + 0.1
    tcp = kin.tcp_poses(q)
    for side in SIDES:
        arm_model = kin.arm_models[side]
        arm_q = q[kin.arms[side].arm_q[0]:kin.arms[side].arm_q[0] + arm_model.nq]
        data = arm_model.createData()
        pin.framesForwardKinematics(arm_model, data, arm_q)
        T = data.oMf[arm_model.getFrameId("tcp")]
        assert np.allclose(T.homogeneous, tcp[side].homogeneous, atol=1e-12)


def test_bad_rig_options():
    with pytest.raises(UnknownNameError, match="opposed"):
        BimanualRig.make("panda", layout="stacked")
    with pytest.raises(UnknownNameError, match="panda"):
        BimanualRig.make("kuka")
    with pytest.raises(ConfigError):
        BimanualRig.make("panda", separation=-1.0)
    with pytest.raises(UnknownNameError):
        BimanualRig.make("panda").mount("middle")


def test_binding_rejects_a_model_without_the_rig():
    kin = BimanualRig.make("panda").build_kinematics()
    other = build_scene(BimanualRig.make("z1")).compile()
    with pytest.raises(BindingError, match="left/panda_joint1"):
        RigBinding(other, kin)
