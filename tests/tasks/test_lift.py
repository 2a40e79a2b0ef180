import numpy as np
import pinocchio as pin

from kinbi.sim.lie import quat_to_matrix
from kinbi.tasks import make_task
from kinbi.tasks.catalog.lift import ROTATED_TRANSFORM


def test_cup_randomisation_matches_appendix_a():
    env = make_task("lift")
    xs, yaws = [], []
    for seed in range(40):
        obs, _ = env.reset(seed=seed)
        xs.append(obs["cup_pos"][:2])
        R = quat_to_matrix(obs["cup_quat"])
        yaws.append(np.arctan2(R[1, 0], R[0, 0]))
    xs, yaws = np.array(xs), np.array(yaws)
    assert np.all(np.abs(xs) <= 0.03 + 1e-12) and np.ptp(xs, axis=0).min() > 0.03  # 6x6 cm
    assert np.all(np.abs(yaws) <= np.pi / 3 + 1e-12) and np.ptp(yaws) > np.pi / 2  # ±60°


def test_rotated_lift_is_lift_under_the_global_transform():
    lift, rotated = make_task("lift"), make_task("lift_rotated")
    T = ROTATED_TRANSFORM
    for seed in range(3):
        a, _ = lift.reset(seed=seed)
        b, _ = rotated.reset(seed=seed)
        for key in ("left", "right"):
            pa = pin.SE3(quat_to_matrix(a[f"{key}_quat"]), a[f"{key}_pos"])
            pb = pin.SE3(quat_to_matrix(b[f"{key}_quat"]), b[f"{key}_pos"])
            assert np.allclose((T * pa).homogeneous, pb.homogeneous, atol=1e-9)
        cup_a = pin.SE3(quat_to_matrix(a["cup_quat"]), a["cup_pos"])
        cup_b = pin.SE3(quat_to_matrix(b["cup_quat"]), b["cup_pos"])
        assert np.allclose((T * cup_a).homogeneous, cup_b.homogeneous, atol=1e-9)
        for h in ("handle_left_pos", "handle_right_pos"):
            assert np.allclose(T.act(a[h]), b[h], atol=1e-9)
        # and the world frame did not move: the rotated cup sits elsewhere on the table
        assert np.linalg.norm(a["cup_pos"][:2] - b["cup_pos"][:2]) > 0.2


def test_success_needs_10cm():
    env = make_task("lift")
    env.reset(seed=0)
    model, data = env.model, env.data
    adr = model.jnt_qposadr[model.joint("cup").id]
    data.qpos[adr + 2] += 0.09
    assert not env.task.success(model, data)
    data.qpos[adr + 2] += 0.02
    import mujoco

    mujoco.mj_kinematics(model, data)
    assert env.task.success(model, data)
