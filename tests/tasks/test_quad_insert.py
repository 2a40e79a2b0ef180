import mujoco
import numpy as np
import pinocchio as pin

from kinbi.sim.lie import quat_to_matrix
from kinbi.tasks import make_task


def test_one_millimetre_clearance_and_randomisation():
    env = make_task("quad_insert")
    d = env.task.dims
    assert np.isclose(2 * d.hole_half - 2 * d.pin_radius, 0.001)
    model = env.model
    pin_geom = model.geom("stand_pin0").id
    assert np.isclose(model.geom_size[pin_geom][0], d.pin_radius)
    bracket_xy, stand_xy, yaws = [], [], []
    for seed in range(30):
        obs, _ = env.reset(seed=seed)
        bracket_xy.append(obs["bracket_pos"][:2])
        stand_xy.append(obs["stand_pos"][:2])
        for key in ("bracket_quat", "stand_quat"):
            R = quat_to_matrix(obs[key])
            yaws.append(np.arctan2(R[1, 0], R[0, 0]))
        assert env.data.ncon == 0 or all(  # nothing starts interpenetrating
            c.dist > -1e-4 for c in env.data.contact[:env.data.ncon])
    bracket_xy, stand_xy = np.array(bracket_xy), np.array(stand_xy)
    assert np.all(np.abs(bracket_xy - [0, d.bracket_y]) <= 0.02 + 1e-12)
    assert np.all(np.abs(stand_xy - [0, d.stand_y]) <= 0.02 + 1e-12)
    assert np.all(np.abs(yaws) <= np.pi / 12 + 1e-12)


def test_seated_only_when_on_the_pins():
    env = make_task("quad_insert")
    env.reset(seed=0)
    task, model, data = env.task, env.model, env.data
    stand = task.stand(model, data)
    adr = model.jnt_qposadr[model.joint("bracket").id]

    def place(dx: float, dz: float) -> bool:
        T = stand * pin.SE3(np.eye(3), np.array([dx, 0.0, task.dims.seated_z + dz]))
        q = pin.Quaternion(T.rotation)
        data.qpos[adr:adr + 7] = np.r_[T.translation, q.w, q.x, q.y, q.z]
        mujoco.mj_kinematics(model, data)
        return task.success(model, data)

    assert place(0.0, 0.0)
    assert not place(0.0, 0.02)      # resting on the pin tips is not seated
    assert not place(0.003, 0.0)     # 3 mm off: a pin would be outside its hole
