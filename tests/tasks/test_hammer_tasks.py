"""handover, pick_place and transport: randomisation, success criteria, experts."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from kinbi.sim.lie import matrix_to_quat, quat_to_matrix
from kinbi.tasks import make_task
from kinbi.tasks.contacts import gripper_joints
from kinbi.tasks.containers import mocap_pose
from kinbi.tasks.expert import WaypointExpert
from kinbi.tasks.hammer import HEAD_LENGTH
from kinbi.tasks.hammer_pick import hand_points, resting_in_box, top_grasp, wrist_headroom
from kinbi.tasks.objects import body_pose, set_free_pose, site_pose


def _yaw(q: np.ndarray) -> float:
    R = quat_to_matrix(q)
    return float(np.arctan2(R[1, 0], R[0, 0]))


def test_handover_hammer_lies_in_front_of_the_right_arm_any_yaw_both_ways_up():
    env = make_task("handover")
    pos, yaws, ups = [], [], []
    for seed in range(40):
        obs, _ = env.reset(seed=seed)
        pos.append(obs["hammer_pos"][:2])
        yaws.append(_yaw(obs["hammer_quat"]))
        ups.append(quat_to_matrix(obs["hammer_quat"])[2, 2])
        assert obs["hammer_pos"][2] == pytest.approx(env.task.params[0] / 2)
    pos = np.array(pos)
    (x0, x1), (y0, y1) = env.task.region
    assert np.all((pos[:, 0] >= x0) & (pos[:, 0] <= x1) & (pos[:, 1] >= y0) & (pos[:, 1] <= y1))
    assert np.ptp(pos[:, 0]) > 0.15 and np.ptp(pos[:, 1]) > 0.07  # the 20 x 10 cm region
    assert np.ptp(yaws) > 1.8 * np.pi  # any yaw
    assert {round(u) for u in ups} == {-1, 1}  # tip pointing either way


def _hold_in_left_hand(env) -> None:
    """Put the hammer between the closed left fingers, 0.4 m above the table."""
    model, data = env.model, env.data
    hammer = env.task.hammer
    tcp = site_pose(model, data, "left/tcp")
    grasp = top_grasp(tcp.translation, tcp.rotation[:, 0], tcp.rotation)
    assert np.allclose(grasp.rotation[:, 2], [0, 0, -1])
    # the hammer under the TCP, handle across the fingers' closing direction (TCP y)
    R = np.column_stack([tcp.rotation[:, 0], tcp.rotation[:, 1], tcp.rotation[:, 2]])
    H = pin.SE3(R, tcp.translation)
    set_free_pose(model, data, "hammer", H.translation, matrix_to_quat(H.rotation))
    for j in gripper_joints(model, "left"):
        data.qpos[model.jnt_qposadr[j]] = hammer.thickness / 2 - 0.001
    mujoco.mj_forward(model, data)


def test_handover_success_false_at_reset_true_when_the_left_hand_holds_it_high():
    env = make_task("handover")
    env.reset(seed=0)
    assert not env.task.success(env.model, env.data)  # on the table, nobody holds it
    _hold_in_left_hand(env)
    assert site_pose(env.model, env.data, "left/tcp").translation[2] > 0.1
    assert env.task.success(env.model, env.data)


def test_hand_points_straddle_the_centre_of_mass_inside_the_handle():
    env = make_task("pick_place")
    env.reset(seed=0)
    model, hammer = env.model, env.task.hammer
    x_com = model.body_ipos[model.body("hammer").id][0]
    assert x_com > 0.0  # the head is heavier than the handle
    for end, sign in (("head", 1.0), ("free", -1.0)):
        giver, taker = hand_points(model, hammer, end, 0.09)
        assert giver[0] - taker[0] == pytest.approx(sign * 0.09)
        assert min(giver[0], taker[0]) <= x_com <= max(giver[0], taker[0])
        assert max(abs(giver[0]), abs(taker[0])) <= hammer.length / 2 - 0.025 + 1e-12
    env = make_task("handover")  # a 10 cm handle: the hands end up at both ends
    env.reset(seed=next(s for s in range(50) if env.reset(seed=s) and
                        env.task.params[1] < 0.11))
    giver, taker = hand_points(env.model, env.task.hammer, "head", 0.08)
    half = env.task.hammer.length / 2 - 0.025
    assert giver[0] == pytest.approx(half) and taker[0] == pytest.approx(-half)


def test_wrist_headroom_is_the_last_joint_distance_to_its_limit():
    env = make_task("pick_place")
    env.reset(seed=0)
    arm = env.kin.arms["left"]
    q = env.binding.q(env.data)[arm.arm_q[-1]]
    hi = env.kin.model.upperPositionLimit[arm.arm_q[-1]]
    lo = env.kin.model.lowerPositionLimit[arm.arm_q[-1]]
    R = env.tcp_poses()["left"].rotation
    assert wrist_headroom(env, "left", R) == pytest.approx(min(q - lo, hi - q))
    # turning the tool about its own axis moves the last joint by the same angle
    turn = R @ pin.utils.rotate("z", 0.5)
    assert wrist_headroom(env, "left", turn) == pytest.approx(min(q + 0.5 - lo, hi - q - 0.5),
                                                              abs=1e-9)


def test_pick_place_layout_and_success():
    env = make_task("pick_place")
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        assert not env.task.success(env.model, env.data)
        assert obs["hammer_pos"][1] < 0 < obs["box_pos"][1]  # right arm's / left arm's side
    model, data = env.model, env.data
    B = mocap_pose(model, data, "box")
    H = resting_in_box(B, env.task.hammer, np.eye(3), 1.0)
    set_free_pose(model, data, "hammer", H.translation, matrix_to_quat(H.rotation))
    mujoco.mj_forward(model, data)
    assert env.task.success(model, data)
    shifted = H.translation + B.rotation[:, 0] * 0.06  # the head pokes over the wall
    set_free_pose(model, data, "hammer", shifted, matrix_to_quat(H.rotation))
    mujoco.mj_forward(model, data)
    assert not env.task.success(model, data)


def test_transport_success_needs_both_cube_and_hammer_placed():
    env = make_task("transport")
    env.reset(seed=0)
    model, data = env.model, env.data
    assert not env.task.success(model, data)
    front, rear = mocap_pose(model, data, "front_box"), mocap_pose(model, data, "rear_box")
    H = resting_in_box(rear, env.task.hammer, np.eye(3), 1.0)
    set_free_pose(model, data, "hammer", H.translation, matrix_to_quat(H.rotation))
    mujoco.mj_forward(model, data)
    assert not env.task.success(model, data)  # the cube is still in the rear box
    cube = front.translation + np.array([0, 0, env.task.spec.cube / 2])
    set_free_pose(model, data, "cube", cube, np.array([1.0, 0, 0, 0]))
    mujoco.mj_forward(model, data)
    assert env.task.success(model, data)


def test_transport_randomisation_is_small_and_the_lid_covers_the_hammer():
    env = make_task("transport")
    first, _ = env.reset(seed=0)
    yaws = []
    for seed in range(30):
        obs, _ = env.reset(seed=seed)
        for key in ("rear_box_pos", "front_box_pos"):
            assert np.all(np.abs(obs[key][:2] - first[key][:2]) <= 0.0101)  # 1 x 1 cm
        yaws.append(_yaw(obs["hammer_quat"]))
        lid = body_pose(env.model, env.data, "lid").translation
        assert np.linalg.norm(lid[:2] - obs["hammer_pos"][:2]) < 0.05
        assert lid[2] > obs["hammer_pos"][2] + 0.03
    assert max(np.abs(yaws)) <= 0.3 * np.pi + 1e-9 and np.ptp(yaws) > 0.4 * np.pi  # ±54°


def test_transport_sets_the_lid_down_away_from_the_right_arms_shoulder():
    """Behind the hammer box for arms on the standard base line; in front of it for the UR5,
    which stands 40 cm to that side; where the lid ends up, off the box, on the table."""
    from kinbi.tasks.catalog.transport import LAYOUT, lid_aside_spots

    behind, front = (np.r_[LAYOUT[k], 0.0] for k in ("lid_aside", "lid_aside_front"))
    for arm, first in (("panda", behind), ("xarm7", behind), ("ur5", front),
                       ("panda+ur5", front)):
        env = make_task("transport", arm=arm)
        env.reset(seed=0)
        spots = lid_aside_spots(env)
        assert np.allclose(spots[0], first) and len(spots) == 2, arm
        plans = env.task.plans(env)
        assert len(plans) == 8  # 2 hammer ends x 2 lid grips x 2 spots
        drop = plans[0][5].right.T_world_tcp.translation  # "lower cube and lid"
        assert np.allclose(drop[:2], first[:2])
    # the whole rig moved: the same choice, moved with it
    T = pin.SE3(pin.utils.rotate("z", 0.7), np.array([0.3, -0.2, 0.1]))
    env = make_task("transport", arm="ur5", global_transform=T)
    env.reset(seed=0)
    assert np.allclose(lid_aside_spots(env)[0], T.act(front), atol=1e-12)
    # the front spot clears the hammer box's wall and keeps the lid on the table
    s = env.task.spec
    box_x = LAYOUT["hammer_box"][0] + s.hammer_box.inner[0] / 2 + s.hammer_box.wall
    assert front[0] - s.lid[0] - box_x >= 0.01
    assert front[0] + s.lid[0] <= env.task.table.size[0] / 2


@pytest.mark.parametrize("backend", ["osc", "ik"])
@pytest.mark.parametrize("name,seed", [("handover", 0), ("pick_place", 1), ("transport", 2)])
def test_hammer_task_experts_succeed(name, seed, backend):
    env = make_task(name, backend=backend)
    episode = WaypointExpert(env).rollout(seed)
    assert episode.success, episode.reason
    assert episode.length < env.horizon
    assert env.task.success(env.model, env.data)
    assert not any(w.number for w in env.data.warning)


def test_hammer_head_sits_inside_a_placed_box_pose():
    env = make_task("pick_place")
    env.reset(seed=3)
    B = mocap_pose(env.model, env.data, "box")
    H = resting_in_box(B, env.task.hammer, np.eye(3), -1.0)
    assert np.allclose(H.rotation[:, 0], -B.rotation[:, 0])
    # the hammer's whole length (handle and head) is centred on the box
    mid = H.act(np.array([HEAD_LENGTH / 2, 0.0, 0.0]))
    assert np.allclose(mid[:2], B.translation[:2], atol=1e-12)
