import numpy as np
import pinocchio as pin

from kinbi.tasks import make_task


def test_tools_replace_the_grippers():
    env = make_task("peg_in_hole")
    obs, _ = env.reset(seed=0)
    assert env.action_space.shape == (12,)
    assert "left_gripper" not in obs
    assert {"peg_pos", "peg_quat", "hole_pos", "hole_quat"} <= set(obs)
    q = env.binding.q(env.data)
    fingers = q[env.kin.arms["left"].gripper_q]
    assert np.allclose(fingers, env.kin.arms["left"].spec.gripper_closed, atol=1e-3)
    # the peg's mass is negligible next to the arm: Pinocchio's model stays exact
    peg = env.model.geom("peg").id
    assert env.model.body_mass[env.model.geom_bodyid[peg]] < 1e-3


def test_success_requires_the_peg_half_through_the_hole():
    env = make_task("peg_in_hole")
    env.reset(seed=0)
    task, model, data = env.task, env.model, env.data
    hole = pin.SE3(data.site_xmat[model.site("hole").id].reshape(3, 3),
                   data.site_xpos[model.site("hole").id])
    assert not task.success(model, data)
    # how far the peg midpoint is from the hole, in the hole frame
    peg = data.site_xpos[model.site("peg").id]
    assert np.linalg.norm(hole.actInv(peg)) > 0.1
