"""Differential IK through mink: reaching with both QP solvers, reporting, collision avoidance."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from support import assert_no_mujoco_warnings, make_tracked_scene

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.ik.diffik import DiffIKBackend, DiffIKConfig, _arm_geoms
from kinbi.ik.targets import ArmTarget, PoseTargets
from kinbi.robots.rig import SIDES, BimanualRig

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")  # qpsolvers' sparse hint


def _backend(solver="daqp", layout="opposed", **options):
    kin = BimanualRig.make("panda", layout=layout).build_kinematics()
    return DiffIKBackend(kin, DiffIKConfig(solver=solver, **options))


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_reaches_a_reachable_target_to_1mm(solver):
    model, data, tracker = make_tracked_scene("panda", _backend(solver))
    home = tracker.kin.tcp_poses(tracker.kin.home_q())
    rot = pin.utils.rotate("y", np.deg2rad(20))
    targets = PoseTargets(*(ArmTarget(pin.SE3(home[s].rotation @ rot,
                                              home[s].translation + [0.05, 0.0, 0.08]))
                            for s in SIDES))
    for _ in range(40):
        result = tracker.step(data, targets)
    assert result.ik is not None and result.ik.reached.all()
    assert np.all(result.position_error < 1e-3), result.position_error
    assert np.all(np.rad2deg(result.rotation_error) < 0.5)
    assert_no_mujoco_warnings(data)


def test_unreachable_target_is_reported():
    model, data, tracker = make_tracked_scene("panda", _backend())
    home = tracker.kin.tcp_poses(tracker.kin.home_q())
    targets = PoseTargets(ArmTarget(pin.SE3(home["left"].rotation, home["left"].translation
                                            + [0.0, 0.0, 2.0])),
                          ArmTarget(home["right"]))
    for _ in range(30):
        result = tracker.step(data, targets)
        assert not result.ik.reached[0]
    assert result.ik.reached[1]
    assert result.ik.position[0] > 1.0  # 2 m up is out of reach, and the residual says so
    assert np.all(np.isfinite(data.qpos))


def _arm_arm_contacts(model, data) -> int:
    count = 0
    for contact in data.contact[:data.ncon]:
        b1 = model.body(model.geom_bodyid[contact.geom1]).name
        b2 = model.body(model.geom_bodyid[contact.geom2]).name
        if b1.split("/")[0] in SIDES and b2.split("/")[0] in SIDES and b1[:4] != b2[:4]:
            count += 1
    return count


def _cross(avoid: bool) -> tuple[int, float]:
    backend = _backend(layout="parallel", collision_avoidance=avoid)
    model, data, tracker = make_tracked_scene("panda", backend, layout="parallel")
    home = tracker.kin.tcp_poses(tracker.kin.home_q())
    crossed = PoseTargets(ArmTarget(pin.SE3(home["left"].rotation, home["right"].translation)),
                          ArmTarget(pin.SE3(home["right"].rotation, home["left"].translation)))
    ik_model, ik_data = backend.ik_model, mujoco.MjData(backend.ik_model)
    left, right = _arm_geoms(ik_model, "left", 2), _arm_geoms(ik_model, "right", 2)
    contacts, closest = 0, np.inf
    for _ in range(60):
        tracker.step(data, crossed)
        contacts = max(contacts, _arm_arm_contacts(model, data))
        ik_data.qpos[backend.ik_binding.qpos_idx] = tracker.binding.q(data)
        mujoco.mj_kinematics(ik_model, ik_data)
        closest = min(closest, min(mujoco.mj_geomDistance(ik_model, ik_data, a, b, 0.5, np.zeros(6))
                                   for a in left for b in right))
    return contacts, closest


def test_collision_avoidance_keeps_crossing_arms_apart():
    contacts, closest = _cross(avoid=True)
    assert contacts == 0
    assert closest > 0.0
    contacts_without, closest_without = _cross(avoid=False)
    assert contacts_without > 0 and closest_without < 0.0  # the test scenario does collide


def test_bad_settings():
    with pytest.raises(UnknownNameError, match="daqp"):
        DiffIKConfig(solver="quadprog")
    with pytest.raises(ConfigError):
        DiffIKConfig(iterations=0)
    with pytest.raises(ConfigError):
        DiffIKConfig(min_distance=0.2, detection_distance=0.1)
