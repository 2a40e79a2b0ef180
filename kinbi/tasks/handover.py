"""``handover_simple`` (thesis A.3): the right arm hands a hammer to the left arm.

The hammer starts in the right gripper (held near its head, from above). Handle thickness
and length are drawn per episode in [3, 4] cm and [10, 25] cm. The right arm presents the
hammer with the handle horizontal, pointing at the left arm, gripping it from the −x side;
the left arm grips the free end from the +x side (both grippers close vertically, so the two
hands sit on opposite sides of the handle and only the fingers share its length), then the
right arm lets go and backs away. Success: the left gripper holds the handle at least 10 cm
above the table and the right arm no longer touches the hammer.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin

from kinbi.errors import ConfigError
from kinbi.ik.lie import matrix_to_quat
from kinbi.robots.spec import TCP_FRAME
from kinbi.tasks.base import BimanualTask, PoseFeature, TaskDef
from kinbi.tasks.expert import ArmWaypoint, Waypoint
from kinbi.tasks.hammer import HammerSpec, build_hammer, hammer_geoms, side_grasp
from kinbi.tasks.objects import body_pose, set_free_pose, site_pose
from kinbi.tasks.registry import register_task

HOLD_HEIGHT = 0.10
HANDOVER_HEIGHT = 0.40
T_TCP_HAMMER_ROT = pin.utils.rotate("z", np.pi)
"""Hammer axes in the holding TCP's frame: handle (+x, toward the head) along −x_tcp."""


def gripper_joints(model: mujoco.MjModel, side: str) -> list[int]:
    """The actuated finger joint of ``side`` and the joints tied to it by an equality."""
    act = model.actuator(f"{side}/gripper").id
    first = int(model.actuator_trnid[act, 0])
    joints = [first]
    for e in range(model.neq):
        if model.eq_type[e] == mujoco.mjtEq.mjEQ_JOINT and first in model.eq_obj1id[e:e + 1]:
            joints.append(int(model.eq_obj2id[e]))
        elif model.eq_type[e] == mujoco.mjtEq.mjEQ_JOINT and model.eq_obj2id[e] == first:
            joints.append(int(model.eq_obj1id[e]))
    return joints


def touching(model: mujoco.MjModel, data: mujoco.MjData, geoms: set[int],
             prefix: str) -> set[str]:
    """Names of the bodies starting with ``prefix`` that touch any of ``geoms``."""
    out = set()
    for c in data.contact[:data.ncon]:
        for a, b in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
            if a in geoms:
                name = model.body(model.geom_bodyid[b]).name
                if name.startswith(prefix):
                    out.add(name)
    return out


class HandoverSimpleTask(TaskDef):
    name = "handover_simple"
    horizon = 150

    def __init__(self):
        self.hammer = HammerSpec()

    def sample_params(self, rng: np.random.Generator) -> tuple[float, ...]:
        return (float(rng.uniform(0.03, 0.04)), float(rng.uniform(0.10, 0.25)))

    def build(self, spec: mujoco.MjSpec) -> None:
        if self.params:
            self.hammer = HammerSpec(thickness=self.params[0], length=self.params[1])
        build_hammer(spec, self.hammer)

    def initial_grippers(self) -> dict[str, float]:
        return {"left": -1.0, "right": 1.0}

    def T_tcp_hammer(self) -> pin.SE3:
        grasp = self.hammer.grasp_point("head")
        return pin.SE3(T_TCP_HAMMER_ROT, -T_TCP_HAMMER_ROT @ grasp)

    def randomize(self, model, data, rng, T_world_task) -> None:
        mujoco.mj_kinematics(model, data)
        T = site_pose(model, data, f"right/{TCP_FRAME}") * self.T_tcp_hammer()
        set_free_pose(model, data, "hammer", T.translation, matrix_to_quat(T.rotation))
        for j in gripper_joints(model, "right"):
            if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_SLIDE:
                raise ConfigError(f"{self.name} needs a parallel-finger gripper on the right arm")
            data.qpos[model.jnt_qposadr[j]] = self.hammer.thickness / 2

    def observe(self, model, data) -> dict[str, np.ndarray]:
        T = body_pose(model, data, "hammer")
        return {"hammer_pos": T.translation, "hammer_quat": matrix_to_quat(T.rotation)}

    def poses(self, model, data) -> dict[str, PoseFeature]:
        size = np.array([self.hammer.thickness, self.hammer.length])
        return {"hammer": PoseFeature(body_pose(model, data, "hammer"), size)}

    def success(self, model, data) -> bool:
        geoms = set(hammer_geoms(model))
        left = touching(model, data, geoms, "left/")
        right = touching(model, data, geoms, "right/")
        fingers = {model.body(model.jnt_bodyid[j]).name for j in gripper_joints(model, "left")}
        high = body_pose(model, data, "hammer").translation[2] >= HOLD_HEIGHT
        return bool(high and fingers <= left and not right)

    def _aim(self, name: str, gripper: float, right: pin.SE3):
        """Dynamic waypoint: the left TCP on the free end of the hammer as it is now."""

        def update(env: BimanualTask) -> Waypoint:
            hammer = body_pose(env.model, env.data, "hammer")
            x = env.rig.T_world_rig.rotation[:, 0]
            point = hammer.act(self.hammer.grasp_point("free"))
            grasp = side_grasp(point, hammer.rotation[:, 0], -x, env.tcp_poses()["left"].rotation)
            return Waypoint(ArmWaypoint(grasp, gripper), ArmWaypoint(right, 1.0), name=name,
                            pos_tol=0.003, judged=("left",), update=update)

        return update

    def plan(self, env: BimanualTask) -> list[Waypoint]:
        T = env.rig.T_world_rig
        x, y, z = (T.rotation[:, i] for i in range(3))
        # handle centre over the rig centre, head toward the right arm (-y)
        R_hammer = np.column_stack([-y, -z, x])
        T_hammer = pin.SE3(R_hammer, T.act(np.array([0.0, 0.0, HANDOVER_HEIGHT])))
        right_present = T_hammer * self.T_tcp_hammer().inverse()
        tcp = env.tcp_poses()
        free_end = T_hammer.act(self.hammer.grasp_point("free"))
        left_grasp = side_grasp(free_end, -y, -x, tcp["left"].rotation)
        back = pin.SE3(left_grasp.rotation, left_grasp.translation + 0.10 * x)
        right_back = pin.SE3(right_present.rotation, right_present.translation - 0.12 * x)

        def wp(left: pin.SE3, g_left: float, right: pin.SE3, g_right: float, **kw) -> Waypoint:
            return Waypoint(ArmWaypoint(left, g_left), ArmWaypoint(right, g_right), **kw)

        return [
            # the right arm sags a few mm under the hammer: the left arm's grasp is aimed
            # at the hammer as observed (updated every step), and only the left is judged
            wp(back, -1.0, right_present, 1.0, name="present", pos_tol=0.02,
               rot_tol=np.deg2rad(4.0), speed=0.5),
            wp(left_grasp, -1.0, right_present, 1.0, name="reach", pos_tol=0.003,
               judged=("left",), update=self._aim("reach", -1.0, right_present)),
            # grip and release are waits; the receiving arm may sag under the load
            wp(left_grasp, 1.0, right_present, 1.0, name="grip", pos_tol=0.03, min_steps=12,
               judged=("left",)),
            wp(left_grasp, 1.0, right_present, -1.0, name="release", pos_tol=0.03,
               min_steps=12, judged=("left",)),
            wp(left_grasp, 1.0, right_back, -1.0, name="retreat", pos_tol=0.01,
               judged=("right",)),
        ]


register_task("handover_simple", HandoverSimpleTask)
