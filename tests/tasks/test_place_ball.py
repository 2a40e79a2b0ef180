import mujoco
import numpy as np
import pinocchio as pin
import pytest
from support import assert_no_mujoco_warnings

from kinbi.sim.lie import quat_to_matrix
from kinbi.tasks import make_task
from kinbi.tasks.containers import set_mocap_pose
from kinbi.tasks.expert import WaypointExpert
from kinbi.tasks.objects import free_joint_qvel, set_free_pose

PANDA_OPENING = 0.08


@pytest.fixture(scope="module")
def env():
    env = make_task("place_ball")
    yield env
    env.close()


def test_ball_box_and_randomisation_match_appendix_a(env):
    task, model = env.task, env.model
    ball, box = task.ball_spec, task.box_spec
    assert 2 * ball.radius > PANDA_OPENING  # too large for one gripper
    assert box.wall_height < ball.radius  # walls below the ball's equator
    assert box.inner_half > ball.radius  # the ball fits
    geom = model.geom("ball").id
    assert model.geom_condim[geom] == ball.contact.condim == 6
    assert model.geom_priority[geom] == ball.priority > 0
    assert np.allclose(model.geom_friction[geom], ball.contact.friction)
    balls, boxes, yaws = [], [], []
    for seed in range(40):
        obs, info = env.reset(seed=seed)
        assert set(obs) >= {"ball_pos", "box_pos", "box_quat"}
        assert not info["success"]
        balls.append(obs["ball_pos"])
        boxes.append(obs["box_pos"])
        R = quat_to_matrix(obs["box_quat"])
        yaws.append(np.arctan2(R[1, 0], R[0, 0]))
        assert env.data.ncon == 0 or all(  # nothing starts interpenetrating
            c.dist > -1e-4 for c in env.data.contact[:env.data.ncon])
    balls, boxes, yaws = np.array(balls), np.array(boxes), np.array(yaws)
    for xy, spec in ((balls[:, :2], ball), (boxes[:, :2], box)):  # 10 x 10 cm squares
        assert np.all(np.abs(xy - spec.region) <= spec.half_range + 1e-12)
        assert np.ptp(xy, axis=0).min() > 0.07
    assert np.allclose(balls[:, 2], ball.radius)  # on the table
    assert np.all(boxes[:, 0] > balls[:, 0])  # the box in front of the ball
    assert np.ptp(yaws) > 1.5 * np.pi  # yaw in ±180°


def place(env, dx=0.0, dy=0.0, dz=0.0):
    """Ball at rest on the box floor, moved by (dx, dy, dz) in the box frame; arms at
    home."""
    task, model, data = env.task, env.model, env.data
    box = task.box(model, data)
    centre = box.act(np.array([dx, dy, task.ball_spec.radius + dz]))
    set_free_pose(model, data, "ball", centre, np.array([1.0, 0.0, 0.0, 0.0]))
    mujoco.mj_forward(model, data)
    return task.success(model, data)


def test_success_needs_the_ball_resting_in_the_box_untouched(env):
    env.reset(seed=0)
    task, model, data = env.task, env.model, env.data
    assert not task.success(model, data)  # on the table beside the box
    inner, r = task.box_spec.inner_half, task.ball_spec.radius
    assert place(env)
    assert place(env, dx=inner - r, dy=-(inner - r))  # in a corner, against the walls
    assert not place(env, dx=inner + 0.02)  # centre outside the inner footprint
    assert not place(env, dz=task.box_spec.wall_height + 0.01)  # held above the floor
    assert place(env)
    data.qvel[free_joint_qvel(model, "ball")][:3] = [0.0, 0.0, -0.5]  # falling through
    assert not task.success(model, data)
    data.qvel[free_joint_qvel(model, "ball")] = 0.0
    assert task.success(model, data)


def lowest_finger_point(model, data, side: str) -> np.ndarray:
    """The lowest corner of ``side``'s finger boxes (world)."""
    corners = []
    for g in range(model.ngeom):
        body = model.body(model.geom_bodyid[g]).name
        if body.startswith(f"{side}/") and "finger" in body \
                and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            signs = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T
            R = data.geom_xmat[g].reshape(3, 3)
            corners.append(data.geom_xpos[g] + (signs * model.geom_size[g]) @ R.T)
    corners = np.concatenate(corners)
    return corners[np.argmin(corners[:, 2])]


def test_no_success_while_an_arm_touches_the_ball(env):
    env.reset(seed=0)
    task, model, data = env.task, env.model, env.data
    r = task.ball_spec.radius

    def put(centre):
        """The box floating under the ball, the ball resting on its floor."""
        set_mocap_pose(model, data, "box", pin.SE3(np.eye(3), centre - [0.0, 0.0, r]))
        set_free_pose(model, data, "ball", centre, np.array([1.0, 0.0, 0.0, 0.0]))
        mujoco.mj_forward(model, data)

    tip = lowest_finger_point(model, data, "left")
    put(tip - [0.0, 0.0, r - 0.001])  # a fingertip 1 mm into the ball
    assert task.in_box(model, data)
    assert not task.success(model, data)
    put(tip - [0.0, 0.0, r + 0.002])  # 2 mm below it
    assert task.success(model, data)


@pytest.mark.parametrize("backend", ["osc", "ik"])
def test_expert_places_the_ball(backend):
    env = make_task("place_ball", backend=backend)
    expert = WaypointExpert(env)
    ball = env.model.geom("ball").id
    for seed in range(2):
        episode = expert.rollout(seed)
        assert episode.success, (seed, episode.reason)
        assert episode.length < env.horizon
        assert_no_mujoco_warnings(env.data)
        task = env.task
        assert task.in_box(env.model, env.data)
        # only the closed fingers held it: no arm touches the placed ball
        assert not any(ball in (c.geom1, c.geom2) and env.model.body(
            env.model.geom_bodyid[c.geom2 if c.geom1 == ball else c.geom1]).name.startswith(
            ("left/", "right/")) for c in env.data.contact[:env.data.ncon])
