"""The guide's example task is executed as written, so docs/adding-a-task.md cannot rot."""

import re
import types
from pathlib import Path

import numpy as np

from kinbi.tasks import list_tasks, make_task
from kinbi.tasks.expert import WaypointExpert

GUIDE = Path(__file__).resolve().parents[2] / "docs" / "adding-a-task.md"


def _load_example() -> None:
    if "cube_lift" in list_tasks():
        return
    code = re.findall(r"```python\n(.*?)```", GUIDE.read_text(), flags=re.S)
    assert len(code) == 1, "the guide should hold exactly one python block"
    module = types.ModuleType("cube_lift_example")
    exec(compile(code[0], str(GUIDE), "exec"), module.__dict__)


def test_guide_example_builds_runs_and_is_solved_by_its_expert():
    _load_example()
    env = make_task("cube_lift")
    obs, _ = env.reset(seed=0)
    assert {"cube_pos", "cube_quat", "left_pos", "right_gripper"} <= set(obs)
    assert not env.task.success(env.model, env.data)
    expert = WaypointExpert(env)
    for seed in range(3):
        episode = expert.rollout(seed)
        assert episode.success, episode.reason
    assert env.observe()["cube_pos"][2] > 0.12
    for backend in ("ik",):
        assert WaypointExpert(make_task("cube_lift", backend=backend)).rollout(0).success
    assert np.isfinite(env.get_state()).all()
