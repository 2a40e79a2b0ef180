import mujoco
import numpy as np
import pytest
from support import assert_no_mujoco_warnings

from kinbi.sim.lie import matrix_to_quat, quat_to_matrix
from kinbi.tasks import make_task
from kinbi.tasks.expert import WaypointExpert
from kinbi.tasks.objects import body_pose, set_free_pose


@pytest.fixture(scope="module")
def env():
    env = make_task("hinged_bin")
    yield env
    env.close()


def _yaw(quat: np.ndarray) -> float:
    R = quat_to_matrix(quat)
    return float(np.arctan2(R[1, 0], R[0, 0]))


def test_randomisation_within_appendix_a(env):
    task = env.task
    (hx, hy), hr = task.hammer_region
    bx, by = task.bin_spec.region
    for seed in range(20):
        obs, info = env.reset(seed=seed)
        assert not info["success"]
        t, length = task.params
        assert 0.03 <= t <= 0.04 and 0.10 <= length <= 0.15
        assert np.all(np.abs(obs["hammer_pos"][:2] - [hx, hy]) <= hr + 1e-12)
        assert np.all(np.abs(obs["bin_pos"][:2] - [bx, by]) <= task.bin_spec.half_range + 1e-12)
        yaw0, yaw_range = task.hammer_yaw
        assert abs(np.angle(np.exp(1j * (_yaw(obs["hammer_quat"]) - yaw0)))) <= yaw_range + 1e-9
        assert abs(_yaw(obs["bin_quat"]) - task.bin_spec.yaw) <= task.bin_spec.yaw_range + 1e-9
        assert task.lid_angle(env.model, env.data) == 0.0
        assert all(c.dist > -1e-4 for c in env.data.contact[:env.data.ncon])
        assert not task.success(env.model, env.data)  # the hammer is on the table


def _place_hammer_in_bin(env, dx: float = 0.0) -> None:
    task, model, data = env.task, env.model, env.data
    B = task.bin(model, data)
    H = task.hammer_goal(B, 0.0)
    set_free_pose(model, data, "hammer", H.translation + dx * B.rotation[:, 0],
                  matrix_to_quat(H.rotation))
    mujoco.mj_forward(model, data)


def _set_lid(env, angle: float) -> None:
    model, data = env.model, env.data
    data.qpos[model.jnt_qposadr[model.joint("bin_hinge").id]] = angle
    mujoco.mj_forward(model, data)


def test_success_only_with_the_hammer_inside_and_the_lid_closed(env):
    env.reset(seed=3)
    task, model, data = env.task, env.model, env.data
    _place_hammer_in_bin(env)  # the arms stay at home, away from bin and hammer
    assert task.hammer_inside(model, data) and task.lid_closed(model, data)
    assert task.success(model, data)
    _set_lid(env, np.deg2rad(10.0))
    assert not task.success(model, data)  # lid open
    _set_lid(env, 0.0)
    assert task.success(model, data)
    _place_hammer_in_bin(env, dx=-0.10)  # head through the front wall
    assert not task.hammer_inside(model, data) and not task.success(model, data)
    env.reset(seed=3)
    assert not task.success(model, data)  # lid closed, hammer on the table


def test_lid_falls_closed_when_released_from_its_limit():
    env = make_task("hinged_bin")
    env.reset(seed=0)
    task, model, data = env.task, env.model, env.data
    _set_lid(env, task.lid.max_angle)
    angles = []
    for _ in range(20):  # 1 s, the arms holding still
        env.step(np.zeros(env.action_dim))
        angles.append(task.lid_angle(model, data))
    assert angles[0] > np.deg2rad(50.0)  # damped: it swings, it does not jump shut
    assert angles[-1] < task.lid.closed_angle and angles[-1] > -np.deg2rad(0.5)
    assert not task.success(model, data)  # closed, but the hammer is not in
    assert_no_mujoco_warnings(data)


def test_observations_are_poses_in_the_world(env):
    obs, _ = env.reset(seed=1)
    task, model, data = env.task, env.model, env.data
    for key in ("hammer", "bin", "lid_handle"):
        assert obs[f"{key}_pos"].shape == (3,) and obs[f"{key}_quat"].shape == (4,)
    assert np.allclose(obs["hammer_pos"], body_pose(model, data, "hammer").translation)
    poses = env.poses()
    assert np.allclose(poses["lid_handle"].T_world.translation, obs["lid_handle_pos"])
    assert np.allclose(poses["hammer"].features, task.params)


@pytest.mark.parametrize("backend", ["osc", "ik"])
def test_expert_puts_the_hammer_in_and_closes_the_lid(backend):
    env = make_task("hinged_bin", backend=backend)
    expert = WaypointExpert(env)
    for seed in (0, 1):
        episode = expert.rollout(seed)
        assert episode.success, (backend, seed, episode.reason)
        assert episode.length <= env.horizon
        assert env.task.hammer_inside(env.model, env.data)
        assert env.task.lid_closed(env.model, env.data)
        assert_no_mujoco_warnings(env.data)
