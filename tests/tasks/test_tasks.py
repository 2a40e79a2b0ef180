"""Generic properties of every registered task (in the manner of mujoco_playground)."""

import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from support import assert_no_mujoco_warnings

from kinbi.errors import ConfigError, InvalidTargetError, UnknownNameError
from kinbi.tasks import list_tasks, make_task
from kinbi.tasks.expert import WaypointExpert

TASKS = list_tasks()


@pytest.fixture(scope="module", params=TASKS)
def env(request):
    env = make_task(request.param)
    yield env
    env.close()


def test_reset_and_step_shapes(env):
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for side in ("left", "right"):
        assert obs[f"{side}_pos"].shape == (3,) and obs[f"{side}_quat"].shape == (4,)
        assert np.isclose(np.linalg.norm(obs[f"{side}_quat"]), 1.0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    assert isinstance(reward, float) and isinstance(terminated, bool)
    assert isinstance(truncated, bool) and "success" in info


def test_random_actions_no_nan_no_warnings(env):
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(200):
        obs, *_ = env.step(rng.uniform(-1, 1, size=env.action_space.shape))
        assert all(np.all(np.isfinite(v)) for v in obs.values())
    assert np.all(np.isfinite(env.data.qpos)) and np.all(np.isfinite(env.data.qvel))
    assert_no_mujoco_warnings(env.data)


def _run(name: str, seed: int, steps: int) -> np.ndarray:
    env = make_task(name)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        env.step(rng.uniform(-1, 1, size=env.action_space.shape))
    return env.get_state()


@pytest.mark.parametrize("name", TASKS)
def test_same_seed_same_state_bit_for_bit(name):
    a, b = _run(name, 3, 50), _run(name, 3, 50)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, _run(name, 4, 50))


def test_state_round_trip_is_exact_and_replays(env):
    env.reset(seed=5)
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, size=(30, *env.action_space.shape))
    for a in actions[:10]:
        env.step(a)
    state, obs = env.get_state(), env.observe()
    for a in actions[10:]:
        env.step(a)
    after = env.get_state()
    env.set_state(state)
    assert all(np.array_equal(obs[k], v) for k, v in env.observe().items())
    for a in actions[10:]:
        env.step(a)
    assert np.array_equal(env.get_state(), after)  # exact replay from a stored state


def test_gymnasium_env_checker(env):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # float64 Box precision hints
        check_env(env, skip_render_check=True)


@pytest.mark.parametrize("name", TASKS)
def test_expert_solves_a_few_seeds(name):
    expert = WaypointExpert(make_task(name))
    for seed in range(3):
        episode = expert.rollout(seed)
        assert episode.success, (seed, episode.reason)


def test_pose_action_mode():
    env = make_task("lift", action_mode="pose")
    env.reset(seed=0)
    assert env.action_space.shape == (2, 8)
    targets = np.stack([np.r_[env.observe()[f"{s}_pos"] + [0, 0, 0.05],
                              env.observe()[f"{s}_quat"], -1.0] for s in ("left", "right")])
    for _ in range(20):
        env.step(targets)
    assert np.allclose(env.observe()["left_pos"], targets[0, :3], atol=2e-3)


def test_bad_input():
    with pytest.raises(UnknownNameError, match="lift"):
        make_task("stack_cubes")
    with pytest.raises(UnknownNameError, match="horizon"):
        make_task("lift", horizn=10)
    with pytest.raises(ConfigError):
        make_task("lift", horizon=-5)
    with pytest.raises(UnknownNameError):
        make_task("lift", backend="mpc")
    env = make_task("lift")
    env.reset(seed=0)
    before = env.get_state()
    with pytest.raises(InvalidTargetError):
        env.step(np.zeros(13))
    with pytest.raises(InvalidTargetError):
        env.step(np.full(14, np.nan))
    with pytest.raises(InvalidTargetError):
        env.set_state(before[:-3])
    assert np.array_equal(env.get_state(), before)  # nothing reached the simulator


def test_out_of_range_delta_actions_are_clipped_and_counted():
    env = make_task("lift")
    env.reset(seed=0)
    action = np.zeros(14)
    action[0], action[8] = 3.0, -2.0
    *_, info = env.step(action)
    assert info["action_clipped"] == 2


def test_thesis_pose_limits_clip_and_count_far_targets():
    with pytest.raises(UnknownNameError, match="pose limits"):
        make_task("lift", action_mode="pose", pose_limits="loose")
    free = make_task("lift", action_mode="pose")
    limited = make_task("lift", action_mode="pose", pose_limits="thesis")
    for env in (free, limited):
        env.reset(seed=0)
    obs = free.observe()
    targets = np.stack([np.r_[obs[f"{s}_pos"] + [0.0, 0.0, 0.3], obs[f"{s}_quat"], -1.0]
                        for s in ("left", "right")])
    *_, info_free = free.step(targets)
    *_, info = limited.step(targets)
    assert info_free["action_clipped"] == 0 and info["action_clipped"] == 2  # z of each arm
    # the limited target is 5 cm up, where the free one is 30 cm: the TCP rose less
    rise = limited.observe()["left_pos"][2] - obs["left_pos"][2]
    assert 0.0 < rise < free.observe()["left_pos"][2] - obs["left_pos"][2]
    assert np.allclose(limited.last_targets.left.T_world_tcp.translation,
                       obs["left_pos"] + [0.0, 0.0, 0.05], atol=1e-12)
    near = targets.copy()
    near[:, 2] -= 0.28  # 2 cm above: within the range, unchanged
    limited.reset(seed=0)
    *_, info = limited.step(near)
    assert info["action_clipped"] == 0


def test_failure_reasons_name_what_is_missing(env):
    env.reset(seed=0)
    reason = env.failure()
    assert isinstance(reason, str) and reason and reason != "not solved", env.task.name


def test_horizon_truncates():
    env = make_task("lift", horizon=3)
    env.reset(seed=0)
    flags = [env.step(np.zeros(14))[3] for _ in range(3)]
    assert flags == [False, False, True]


def test_registered_env_is_a_gymnasium_env():
    assert isinstance(make_task("lift"), gym.Env)
    assert mujoco.mj_name2id(make_task("lift").model, mujoco.mjtObj.mjOBJ_BODY, "cup") >= 0


@pytest.mark.parametrize("name", TASKS)
def test_global_transform_moves_rig_and_objects_together(name):
    from kinbi.robots.rig import yaw_pose
    from kinbi.sim.lie import quat_to_matrix

    T = yaw_pose(0.07, -0.05, 0.0, 0.6)
    plain, moved = make_task(name), make_task(name, global_transform=T)
    a, _ = plain.reset(seed=2)
    b, _ = moved.reset(seed=2)
    for key, value in a.items():
        if key.endswith("_pos"):
            assert np.allclose(T.act(value), b[key], atol=1e-9), key
        elif key.endswith("_quat"):
            assert np.allclose(T.rotation @ quat_to_matrix(value), quat_to_matrix(b[key]),
                               atol=1e-9), key
        else:
            assert np.allclose(value, b[key], atol=1e-9), key


def _model_bytes(model: mujoco.MjModel) -> bytes:
    buf = np.zeros(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buf)
    return buf.tobytes()


@pytest.mark.parametrize("name", TASKS)
def test_a_replica_is_a_newly_made_env_bit_for_bit(name):
    """A replica (made from a used env's first build, no compile) has the fresh env's model
    bytes, task definition and Pinocchio model, and steps to the same states bit for bit,
    also after a reset that changes the task geometry (seed 0 does on the hammer tasks)."""
    template = make_task(name)
    template.reset(seed=5)  # used: its task state and maybe its geometry have moved on
    fresh, twin = make_task(name), template.replica()
    assert _model_bytes(twin.model) == _model_bytes(fresh.model)
    assert repr(vars(twin.task)) == repr(vars(fresh.task))
    assert str(twin.kin.model) == str(fresh.kin.model) and twin.kin.model is not fresh.kin.model
    for seed in (0, 7):
        runs = []
        for env in (fresh, twin):
            env.reset(seed=seed)
            rng = np.random.default_rng(seed)
            for _ in range(15):
                env.step(rng.uniform(-1.0, 1.0, env.action_dim))
            runs.append((env.get_state().tobytes(), _model_bytes(env.model)))
        assert runs[0] == runs[1]
    assert twin.data is not fresh.data and twin.model is not template.model
