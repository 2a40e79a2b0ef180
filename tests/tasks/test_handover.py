import numpy as np

from kinbi.tasks import make_task
from kinbi.tasks.expert import WaypointExpert


def test_hammer_sizes_are_drawn_per_episode_within_appendix_a():
    env = make_task("handover_simple")
    sizes = []
    for seed in range(30):
        env.reset(seed=seed)
        sizes.append(env.task.params)
    sizes = np.array(sizes)
    assert np.all((sizes[:, 0] >= 0.03) & (sizes[:, 0] <= 0.04))
    assert np.all((sizes[:, 1] >= 0.10) & (sizes[:, 1] <= 0.25))
    assert np.ptp(sizes[:, 1]) > 0.1
    assert env.model.geom("hammer_handle").size[0] * 2 == env.task.params[1]


def test_state_of_another_geometry_restores_exactly():
    env = make_task("handover_simple")
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(5):
        env.step(rng.uniform(-0.2, 0.2, size=14))
    state, obs, params = env.get_state(), env.observe(), env.task.params
    env.reset(seed=2)
    assert env.task.params != params
    env.set_state(state)  # rebuilds the scene with the stored hammer
    assert env.task.params == params
    assert all(np.array_equal(obs[k], v) for k, v in env.observe().items())


def test_success_false_at_reset_true_after_a_handover():
    env = make_task("handover_simple")
    env.reset(seed=0)
    assert not env.task.success(env.model, env.data)  # the right arm still holds it
    episode = WaypointExpert(env).rollout(0)
    assert episode.success
    assert env.task.success(env.model, env.data)
