"""Every task on every registered arm type and on a mixed rig: the generic env checks
(shapes, no NaN or MuJoCo warning, determinism, exact state replay), the expert on one seed
where it solves the cell, and the viewer's scene for each arm."""

import numpy as np
import pytest
from support import assert_no_mujoco_warnings

from kinbi.robots.cross_arm import cross_arm_rigs, rig_notes
from kinbi.tasks import list_tasks, make_task
from kinbi.tasks.expert import WaypointExpert

ARMS = cross_arm_rigs()
PAIRS = [(task, arm) for arm in ARMS for task in list_tasks()]


def _rollout(env, seed: int, actions: np.ndarray) -> np.ndarray:
    env.reset(seed=seed)
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        assert all(np.all(np.isfinite(v)) for v in obs.values())
        assert isinstance(reward, float) and "success" in info
    return env.get_state()


@pytest.mark.parametrize("task,arm", PAIRS)
def test_task_on_arm_steps_replays_and_repeats(task, arm):
    env = make_task(task, arm=arm)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert env.rig.left.arm.name == arm.split("+")[0]
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(24, *env.action_space.shape))
    end = _rollout(env, 0, actions)
    assert_no_mujoco_warnings(env.data)
    # exact replay from a stored state
    _rollout(env, 0, actions[:12])
    state, obs = env.get_state(), env.observe()
    for a in actions[12:]:
        env.step(a)
    assert np.array_equal(env.get_state(), end)
    env.set_state(state)
    assert all(np.array_equal(obs[k], v) for k, v in env.observe().items())
    for a in actions[12:]:
        env.step(a)
    assert np.array_equal(env.get_state(), end)
    # the same seed in a fresh env gives the same episode, bit for bit
    assert np.array_equal(_rollout(make_task(task, arm=arm), 0, actions), end)


@pytest.mark.parametrize("task,arm", [(t, a) for t, a in PAIRS
                                      if t not in rig_notes(a).unsolved])
def test_expert_solves_seed_0(task, arm):
    """Seed 0, or the arm's noted seed where seed 0 is out of its reach (the catalogue's
    ArmNotes: docs/benchmarks.md, "Other arms", says why a cell is unsolved)."""
    expert = WaypointExpert(make_task(task, arm=arm))
    episode = expert.rollout(rig_notes(arm).expert_seeds.get(task, 0))
    assert episode.success, episode.reason
    assert_no_mujoco_warnings(expert.env.data)


@pytest.mark.parametrize("task", ["lift", "transport", "quad_insert"])
def test_the_same_seed_lays_out_the_same_scene_on_every_arm(task):
    """Object poses are drawn after the arms' joint noise; 6-joint arms take as many draws
    as the Panda's 7, so a seed means one scene on every rig (paired comparisons)."""
    def objects(arm):
        obs, _ = make_task(task, arm=arm).reset(seed=12345)
        return {k: v for k, v in obs.items() if not k.startswith(("left_", "right_"))}

    panda = objects("panda")
    assert panda
    for arm in ARMS:
        got = objects(arm)
        assert got.keys() == panda.keys()
        assert all(np.array_equal(got[k], panda[k]) for k in panda), arm


@pytest.mark.parametrize("arm", ARMS)
def test_viewer_builds_the_scene_of_every_arm(arm, tmp_path):
    from kinbi.viewer.app import Viewer, ViewerConfig
    from kinbi.viewer.geoms import geom_visuals
    from kinbi.viewer.server import free_port

    v = Viewer(ViewerConfig(task="lift", arm=arm, port=free_port(),
                            video_dir=tmp_path / "videos", teleop_out=tmp_path / "t.hdf5"))
    try:
        visuals, unsupported = geom_visuals(v.env.model)
        assert unsupported == [] and visuals
        names = {v.env.model.body(b).name for b in range(v.env.model.nbody)}
        assert {"left/panda_leftfinger", "right/panda_rightfinger"} <= names
        for _ in range(3):
            assert v.step() is not None
            v.publish()
        assert v.mirror.messages > 0
    finally:
        v.close()
