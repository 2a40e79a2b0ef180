import mujoco
import numpy as np
import pinocchio as pin
import pytest

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.robots.rig import BimanualRig, yaw_pose
from kinbi.sim.scene import FrictionModel, build_scene
from kinbi.tasks.containers import (
    OpenBoxSpec,
    build_open_box,
    footprints_apart,
    inside,
    mocap_pose,
    set_mocap_pose,
)


def test_open_box_is_a_mocap_body_whose_pose_is_state():
    spec = build_scene(BimanualRig.make("panda"))
    box = OpenBoxSpec(inner=(0.2, 0.1), height=0.04)
    build_open_box(spec, "bin", box)
    model = spec.compile()
    data = mujoco.MjData(model)
    T = yaw_pose(0.1, -0.2, 0.01, 0.7)
    set_mocap_pose(model, data, "bin", T)
    mujoco.mj_forward(model, data)
    assert np.allclose(mocap_pose(model, data, "bin").homogeneous, T.homogeneous)
    floor = model.geom("bin_floor").id
    assert data.geom_xpos[floor][2] == pytest.approx(0.01 - box.wall / 2)
    with pytest.raises(ConfigError):
        set_mocap_pose(model, data, "left/panda_link0", T)
    with pytest.raises(ConfigError):
        OpenBoxSpec(inner=(0.0, 0.1))


def test_inside_checks_every_point_against_the_inner_volume():
    T = yaw_pose(0.3, 0.1, 0.0, np.pi / 2)
    box = OpenBoxSpec(inner=(0.2, 0.1), height=0.05)
    assert inside(T, box, np.array([0.3, 0.1, 0.02]))
    assert inside(T, box, np.array([[0.3, 0.19, 0.01], [0.34, 0.1, 0.04]]))  # box x = world y
    assert not inside(T, box, np.array([0.38, 0.1, 0.02]))  # beyond the 5 cm half-width
    assert not inside(T, box, np.array([0.3, 0.1, 0.06]))  # above the walls
    assert not inside(T, box, np.array([0.3, 0.19, 0.02]), margin=0.02)


def test_footprints_apart_is_a_separating_axis_test():
    a = (pin.SE3.Identity(), np.array([-0.1, -0.05]), np.array([0.1, 0.05]))
    b_far = (yaw_pose(0.3, 0.0, 0.0, 0.4), np.array([-0.1, -0.05]), np.array([0.1, 0.05]))
    assert footprints_apart(a, b_far, 0.01)
    b_near = (yaw_pose(0.19, 0.0, 0.0, 0.0), np.array([-0.1, -0.05]), np.array([0.1, 0.05]))
    assert not footprints_apart(a, b_near, 0.0)  # overlapping by 1 cm
    assert not footprints_apart(a, (yaw_pose(0.21, 0, 0, 0), *b_near[1:]), 0.02)
    assert footprints_apart(a, (yaw_pose(0.21, 0, 0, 0), *b_near[1:]), 0.005)
    # a rotated rectangle whose bounding boxes overlap but which does not touch
    diamond = (yaw_pose(0.22, 0.12, 0.0, np.pi / 4), np.array([-0.05, -0.05]),
               np.array([0.05, 0.05]))
    assert footprints_apart(a, diamond, 0.0)


def test_friction_model_sets_the_solver_cone():
    rig = BimanualRig.make("panda")
    default = build_scene(rig).compile()
    assert default.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and default.opt.impratio == 1
    grasp = build_scene(rig, friction=FrictionModel("elliptic", 10.0)).compile()
    assert grasp.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and grasp.opt.impratio == 10
    with pytest.raises(UnknownNameError):
        FrictionModel("round")
    with pytest.raises(ConfigError):
        FrictionModel("elliptic", 0.5)
