"""The guide's example task is executed as written, so docs/adding-a-task.md cannot rot: in
this process, and installed as the guide says (a package of its own on sys.path whose
``kinbi.tasks`` entry point names the module), through the CLI and a spawned worker."""

import os
import re
import subprocess
import sys
import tomllib
import types
from pathlib import Path

import numpy as np

import kinbi
from kinbi.tasks import list_tasks, make_task
from kinbi.tasks.expert import WaypointExpert

GUIDE = Path(__file__).resolve().parents[2] / "docs" / "adding-a-task.md"


def _block(language: str) -> str:
    code = re.findall(rf"```{language}\n(.*?)```", GUIDE.read_text(), flags=re.S)
    assert len(code) == 1, f"the guide should hold exactly one {language} block"
    return code[0]


def _load_example() -> None:
    if "cube_lift" in list_tasks():
        return
    module = types.ModuleType("cube_lift_example")
    exec(compile(_block("python"), str(GUIDE), "exec"), module.__dict__)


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


def _install_guide_package(root: Path) -> None:
    """The guide's module as the guide's entry point names it, in a distribution on
    ``root`` (what ``pip install`` of the user's package leaves in site-packages)."""
    points = tomllib.loads(_block("toml"))["project"]["entry-points"]["kinbi.tasks"]
    (name, target), = points.items()
    package, module = target.split(".")
    (root / package).mkdir()
    (root / package / "__init__.py").write_text("")
    (root / package / f"{module}.py").write_text(_block("python"))
    dist = root / f"{package}-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {package}\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(f"[kinbi.tasks]\n{name} = {target}\n")


def test_a_packaged_task_reaches_the_cli_and_spawned_workers(tmp_path, monkeypatch):
    from kinbi.data.collect import run_episode
    from kinbi.data.records import EpisodeRecord
    from kinbi.exec import make_executor

    list_tasks()  # this process's entry points are loaded before the package is on the path
    _install_guide_package(tmp_path)
    source = Path(kinbi.__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(source)])}
    cli = subprocess.run([sys.executable, "-m", "kinbi.cli", "expert", "--task", "cube_lift",
                          "--episodes", "1"], env=env, capture_output=True, text=True,
                         timeout=300)
    assert cli.returncode == 0, cli.stderr[-2000:]
    assert "cube_lift (osc): success 100.00% of 1 episodes" in cli.stdout
    # a spawned worker is a fresh interpreter: its first lookup loads the entry point
    monkeypatch.syspath_prepend(str(tmp_path))
    with make_executor("local", 2, context="spawn") as executor:
        record, = executor.map(run_episode, [("cube_lift", "osc", "panda", 0)])
    assert isinstance(record, EpisodeRecord) and record.success
    assert "cube_pos" in record.obs
