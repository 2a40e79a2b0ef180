import numpy as np
import pinocchio as pin
import pytest

from kinbi.sim.lie import quat_to_matrix
from kinbi.tasks import make_task
from kinbi.tasks.expert import (
    ArmWaypoint,
    InfeasiblePlanError,
    PlanChecker,
    Waypoint,
    WaypointExpert,
    expert_action,
    reached,
)


@pytest.fixture(scope="module")
def env():
    env = make_task("lift")
    env.reset(seed=0)
    return env


def test_expert_action_is_eq_6_1_clipped(env):
    tcp = env.tcp_poses()
    left = pin.SE3(pin.exp3(np.array([0.0, 0.0, 0.1])) @ tcp["left"].rotation,
                   tcp["left"].translation + [0.01, 0.0, -0.2])
    waypoint = Waypoint(ArmWaypoint(left, 1.0), ArmWaypoint(tcp["right"], -1.0))
    a = expert_action(waypoint, tcp)
    assert np.allclose(a[:3], [0.2, 0.0, -1.0])          # 1 cm / 5 cm; -20 cm clipped
    assert np.allclose(a[3:6], [0.0, 0.0, 0.2])          # 0.1 rad / 0.5 rad
    assert a[6] == 1.0 and a[13] == -1.0                 # grippers applied at once
    assert np.allclose(a[7:13], 0.0)
    slow = expert_action(Waypoint(waypoint.left, waypoint.right, speed=0.25), tcp)
    assert np.allclose(slow[:6], a[:6] * 0.25)           # both arms scaled together
    assert not reached(waypoint, env)
    assert reached(Waypoint(ArmWaypoint(tcp["left"]), ArmWaypoint(tcp["right"])), env)


def test_infeasible_plan_is_reported_not_executed(env):
    tcp = env.tcp_poses()
    far = pin.SE3(tcp["left"].rotation, tcp["left"].translation + [0.0, 0.0, 1.5])
    plan = [Waypoint(ArmWaypoint(tcp["left"]), ArmWaypoint(tcp["right"]), name="hold"),
            Waypoint(ArmWaypoint(far), ArmWaypoint(tcp["right"]), name="too high")]
    with pytest.raises(InfeasiblePlanError, match="waypoint 1 \\(too high\\).*left arm"):
        PlanChecker(env).check(plan, env.binding.q(env.data))
    PlanChecker(env).check(plan[:1], env.binding.q(env.data))  # the feasible part passes
    pressed = Waypoint(ArmWaypoint(far), ArmWaypoint(tcp["right"]), name="press", check=False)
    PlanChecker(env).check([plan[0], pressed], env.binding.q(env.data))  # not checked


def test_rollout_records_states_and_actions_that_replay(env):
    expert = WaypointExpert(env)
    episode = expert.rollout(3, record=True)
    assert episode.success
    assert episode.actions.shape == (episode.length, 14)
    assert episode.states.shape[0] == episode.length + 1
    env.set_state(episode.states[0])
    for action in episode.actions:
        env.step(action)
    assert np.array_equal(env.get_state(), episode.states[-1])  # bit-exact replay


def test_poses_view_matches_the_observation(env):
    obs, poses = env.observe(), env.poses()
    for side in ("left", "right"):
        T = poses[f"{side}_tcp"].T_world
        assert np.allclose(T.translation, obs[f"{side}_pos"])
        assert np.allclose(T.rotation, quat_to_matrix(obs[f"{side}_quat"]))
        assert np.allclose(poses[f"{side}_tcp"].features, obs[f"{side}_gripper"])
    assert np.allclose(poses["cup"].T_world.translation, obs["cup_pos"])


def test_expert_falls_back_to_the_first_feasible_plan(monkeypatch):
    env = make_task("lift")
    env.reset(seed=1)
    task = env.task
    original = task.plan

    def plans(e):
        good = original(e)
        tcp = e.tcp_poses()
        far = pin.SE3(tcp["left"].rotation, tcp["left"].translation + [0.0, 0.0, 1.5])
        bad = [Waypoint(ArmWaypoint(far), ArmWaypoint(tcp["right"]), name="too high"), *good]
        return [bad, good]

    monkeypatch.setattr(task, "plans", plans)
    episode = WaypointExpert(env).rollout(1)
    assert episode.success
    monkeypatch.setattr(task, "plans", lambda e: plans(e)[:1])
    episode = WaypointExpert(env).rollout(1)
    assert not episode.success and "too high" in episode.reason
