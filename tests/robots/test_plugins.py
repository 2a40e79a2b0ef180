"""A user's own installed package brings arms and grippers (the ``kinbi.arms`` and
``kinbi.grippers`` entry-point groups) to every process: spawned workers, and the CLI."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import kinbi
from kinbi.exec import make_executor

PLUGIN = textwrap.dedent('''
    """A user's package: a gripper and an arm carrying it, registered on import."""
    from dataclasses import replace

    from kinbi.robots.catalog.ur import UR5, UR5_FLANGE
    from kinbi.robots.gripper import get_gripper, register_gripper
    from kinbi.robots.spec import ArmNotes, register_arm

    register_gripper(replace(get_gripper("panda_hand"), name="plugin_hand",
                             description="a plugin's hand"))

    PLUGIN_UR5 = register_arm(
        UR5_FLANGE.with_gripper("plugin_hand", name="plugin_ur5", spacer=0.03,
                                base_offset=UR5.base_offset, home=UR5.home,
                                description="a plugin's UR5"),
        notes=ArmNotes(cross_arm=True))
''')


@pytest.fixture
def plugin_path(tmp_path):
    """A distribution ``kinbi-test-arms`` on a folder of its own (not yet on sys.path)."""
    (tmp_path / "kinbi_test_arms.py").write_text(PLUGIN)
    dist = tmp_path / "kinbi_test_arms-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: kinbi-test-arms\n"
                                   "Version: 1.0\n")
    (dist / "entry_points.txt").write_text(
        "[kinbi.arms]\nmine = kinbi_test_arms\n\n"
        "[kinbi.grippers]\nmine = kinbi_test_arms\n")
    return tmp_path


def test_spawned_workers_load_the_entry_points(plugin_path, monkeypatch):
    """Fresh interpreters (spawn, as evaluation's forkserver and Ray workers are) look arms
    up through the same registries, so the entry points load there on the first lookup."""
    from kinbi.robots.cross_arm import cross_arm_rigs
    from kinbi.robots.spec import get_arm, list_arms

    ur5_home = get_arm("ur5").home  # this process's registry is loaded before the prepend
    monkeypatch.syspath_prepend(str(plugin_path))
    with make_executor("local", workers=2, context="spawn") as pool:
        arms, rigs, spec = pool.map(list_arms, [()]) + pool.map(cross_arm_rigs, [()]) + \
            pool.map(get_arm, [("plugin_ur5",)])
    assert arms == ["panda", "plugin_ur5", "ur5", "xarm7", "z1", "z1_tool"]
    assert rigs == ("plugin_ur5", "ur5", "xarm7", "z1", "panda+ur5")
    assert spec.name == "plugin_ur5" and spec.gripper_mount.gripper.name == "plugin_hand"
    assert spec.home == ur5_home
    assert "plugin_ur5" not in list_arms() and "kinbi_test_arms" not in sys.modules


CLI = textwrap.dedent('''
    import sys
    from kinbi.cli import main
    sys.exit(main(["robots", "list"])
             or main(["robots", "check", "plugin_ur5", "--base-poses", "1",
                      "--configurations", "2"])
             or main(["expert", "--task", "lift", "--arm", "plugin_ur5", "--episodes", "1"]))
''')


def test_the_cli_knows_the_plugins_arms(plugin_path):
    """``kinbi robots list``, ``robots check NAME`` and ``--arm NAME`` in a fresh process."""
    root = Path(kinbi.__file__).resolve().parents[1]
    env = os.environ | {"PYTHONPATH": os.pathsep.join([str(plugin_path), str(root)])}
    run = subprocess.run([sys.executable, "-c", CLI], env=env, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "plugin_ur5" in run.stdout and "a plugin's UR5" in run.stdout
    assert "gripper plugin_hand: a plugin's hand" in run.stdout
    assert "plugin_ur5: 2 configurations" in run.stdout and "OK" in run.stdout
    assert "lift (osc): success 100.00% of 1 episodes" in run.stdout
