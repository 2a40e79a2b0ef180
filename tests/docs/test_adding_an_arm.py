"""The guide's example arm is executed as written, so docs/adding-an-arm.md cannot rot: its
code block registers an arm that does a task step and whose expert solves a seed, and its
``pyproject.toml`` lines bring that arm to the CLI of a fresh process."""

import os
import re
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import numpy as np
import pytest

import kinbi
import kinbi.robots.spec as spec
from kinbi.robots.check import check_arm
from kinbi.robots.home import home_tcp, matched_home, reference_tcp
from kinbi.robots.rig import split_arms
from kinbi.tasks import make_task
from kinbi.tasks.expert import WaypointExpert

GUIDE = Path(__file__).resolve().parents[2] / "docs" / "adding-an-arm.md"


def _blocks(language: str) -> list[str]:
    return [textwrap.dedent(b) for b in
            re.findall(rf"```{language}\n(.*?)```", GUIDE.read_text(), flags=re.S)]


@pytest.fixture
def guide_arm(monkeypatch) -> types.ModuleType:
    """The guide's module, executed; its registrations go with the test (other tests list
    the registered arms)."""
    spec.list_arms()  # entry points loaded first, so that restoring keeps them
    monkeypatch.setattr(spec.ARMS, "_entries", dict(spec.ARMS._entries))
    monkeypatch.setattr(spec, "_NOTES", dict(spec._NOTES))
    code = _blocks("python")
    assert len(code) == 1, "the guide should hold exactly one python block"
    module = types.ModuleType("my_arms")
    exec(compile(code[0], str(GUIDE), "exec"), module.__dict__)
    return module


def test_guide_arm_is_registered_matched_and_checked(guide_arm):
    ur10 = spec.get_arm("ur10")
    assert ur10 is guide_arm.UR10 and ur10.gripper_mount.gripper.name == "panda_hand"
    T, target = home_tcp(ur10), reference_tcp(ur10)
    assert np.linalg.norm(T.translation - target.translation) < 1e-3  # the matched home
    assert np.allclose(T.rotation, target.rotation, atol=1e-3)
    solved = matched_home(ur10, guesses=[guide_arm.UR10_FLANGE.home])
    assert np.allclose(solved, ur10.home, atol=1e-4)  # as the comment says it was found
    assert check_arm(ur10, base_poses=1, configurations=2).ok


def test_guide_arm_does_a_task_step_and_its_expert_solves_lift(guide_arm):
    for arm in ("ur10", "panda+ur10"):
        env = make_task("lift", arm=arm)
        obs, _ = env.reset(seed=0)
        assert env.rig.right.arm.name == split_arms(arm)[1] == "ur10"
        obs, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape))
        assert env.observation_space.contains(obs) and not terminated
    episode = WaypointExpert(make_task("lift", arm="ur10")).rollout(0)
    assert episode.success, episode.reason


def test_guide_entry_point_brings_the_arm_to_the_cli(tmp_path):
    """The guide's module as an installed package with the guide's entry-point lines."""
    (toml,) = _blocks("toml")
    group, line = re.fullmatch(r'\[project\.entry-points\."([\w.]+)"\]\n(.+)\n', toml).groups()
    name, target = (s.strip().strip('"') for s in line.split("="))
    (tmp_path / f"{target}.py").write_text(_blocks("python")[0])
    dist = tmp_path / "my_arms-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-arms\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(f"[{group}]\n{name} = {target}\n")
    root = Path(kinbi.__file__).resolve().parents[1]
    env = os.environ | {"PYTHONPATH": os.pathsep.join([str(tmp_path), str(root)])}
    script = textwrap.dedent('''
        import sys
        from kinbi.cli import main
        sys.exit(main(["robots", "list"]) or main(["robots", "check", "ur10", "--base-poses",
                 "1", "--configurations", "2"]) or main(["expert", "--task", "lift", "--arm",
                 "panda+ur10", "--episodes", "1"]))
    ''')
    run = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "Universal Robots UR10, 6 DoF + Franka hand" in run.stdout
    assert "ur10: 2 configurations" in run.stdout
    assert "success 100.00% of 1 episodes" in run.stdout
