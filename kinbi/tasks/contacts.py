"""Contacts between the arms and a task's objects: who touches what, and a gripper's fingers.

Success checks ask these of the MuJoCo state (``data.contact``): an object counts as held
or let go of by the bodies of an arm, whose names start with its side (``left/``,
``right/``).
"""

from __future__ import annotations

import mujoco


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
