import json
import subprocess
import sys

import pytest

from kinbi.cli import main


def test_robots_list(capsys):
    from kinbi.robots.gripper import list_grippers
    from kinbi.robots.spec import get_arm, list_arms

    assert main(["robots", "list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    arms = [line.split()[0] for line in lines if not line.startswith("gripper ")]
    assert arms == list_arms() and {"panda", "z1"} <= set(arms)
    assert all(get_arm(a).description in line for a, line in zip(arms, lines, strict=False))
    assert [line.split()[1].rstrip(":") for line in lines[len(arms):]] == list_grippers()


def test_robots_check_passes_and_writes_json(tmp_path, capsys):
    path = tmp_path / "check.json"
    assert main(["robots", "check", "z1", "--base-poses", "1", "--configurations", "3",
                 "--json", str(path)]) == 0
    report = json.loads(path.read_text())
    assert report["ok"] and report["fk_error"] < 1e-9


def test_robots_check_any_urdf(capsys):
    from kinbi.robots.urdf import robots_dir

    urdf = robots_dir() / "ur_description/urdf/ur5_robot.urdf"
    assert main(["robots", "check", "--urdf", str(urdf), "--ee", "tool0", "--base-poses", "1",
                 "--configurations", "2"]) == 0


@pytest.mark.parametrize("argv, message", [
    (["robots", "check", "kuka"], "unknown robot 'kuka'; valid: panda, ur5, xarm7, z1, z1_tool"),
    (["robots", "check"], "give either"),
    (["bench", "control", "--backend", "mpc"], "unknown tracker backend 'mpc'; valid: ik, osc"),
    (["bench", "control", "--solver", "cvxopt"], "unknown QP solver"),
    (["fly"], "unknown command"),
])
def test_user_errors_print_one_line_and_exit_2(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_missing_ee_frame_names_the_frames(capsys):
    from kinbi.robots.urdf import robots_dir

    urdf = robots_dir() / "panda_description/urdf/panda.urdf"
    assert main(["robots", "check", "--urdf", str(urdf), "--ee", "flange"]) == 2
    assert "panda_hand_tcp" in capsys.readouterr().err


def test_bench_control_json(tmp_path):
    path = tmp_path / "bench.json"
    assert main(["bench", "control", "--steps", "20", "--json", str(path)]) == 0
    result = json.loads(path.read_text())
    assert result["steps_per_second"] > 0 and result["mujoco_warnings"] == 0
    assert set(result["per_substep_us"]) == {"controller", "physics"}


def test_bench_policy_json(tmp_path):
    """`kinbi bench policy`: per policy the train step and chunk latency next to the bare
    encoder's; ActionFlow's chunk runs in the C sampler and beats the bare encoder's 25
    passes, whose per-call overhead it does not pay."""
    path = tmp_path / "policy.json"
    assert main(["bench", "policy", "--policies", "actionflow", "actionflow[ipa=points]", "fm",
                 "--repeats", "1", "--json", str(path)]) == 0
    result = json.loads(path.read_text())
    assert set(result) == {"actionflow", "actionflow[ipa=points]", "fm"}
    assert result["actionflow"]["config"]["ipa"] == "thesis"
    assert "ipa" not in result["actionflow[ipa=points]"]["config"]
    for r in result.values():
        for key in ("train_step_ms", "chunk_latency_ms", "bare_train_step_ms",
                    "bare_chunk_latency_ms"):
            assert r[key] > 0, key
        assert r["inference_steps"] == 25
    af = result["actionflow"]
    assert af["tokens"] == 36
    for r in (af, result["fm"]):
        if r["sampler"] == "native":  # where the C samplers build (x86-64, AVX2, cc)
            assert r["chunk_latency_ms"] < r["bare_chunk_latency_ms"]


def test_console_script_runs():
    out = subprocess.run([sys.executable, "-m", "kinbi.cli", "robots", "list"],
                         capture_output=True, text=True, check=True)
    assert "panda" in out.stdout


def test_expert_command_reports_success_and_speed(tmp_path):
    path = tmp_path / "expert.json"
    assert main(["expert", "--task", "lift", "--episodes", "2", "--seed", "5",
                 "--json", str(path)]) == 0
    result = json.loads(path.read_text())
    assert result["success_rate"] == 1.0 and result["episodes"] == 2
    assert result["mean_length"] > 10 and result["seconds_per_episode"] > 0
    assert result["failed_seeds"] == [] and result["mujoco_warnings"] == 0


def test_bench_tasks_command(tmp_path):
    path = tmp_path / "tasks.json"
    assert main(["bench", "tasks", "--task", "peg_in_hole", "--env-steps", "20",
                 "--episodes", "1", "--json", str(path)]) == 0
    result = json.loads(path.read_text())["peg_in_hole"]
    assert result["env_steps_per_second"] > 0 and result["episodes_per_minute"] > 0


def test_expert_and_bench_tasks_reject_unknown_tasks(capsys):
    assert main(["expert", "--task", "juggle"]) == 2
    err = capsys.readouterr().err
    assert "unknown task 'juggle'" in err and "quad_insert" in err and "lift" in err
    assert main(["bench", "tasks", "--task", "juggle"]) == 2


def test_a_tyro_error_box_reads_as_one_line_in_both_of_its_drawings():
    """tyro draws its error box with box-drawing characters on a terminal and as plain
    lines elsewhere (CI, pipes under pytest); both give the same one line."""
    from kinbi.scripts import usage_error_line

    terminal = (
        "╭─ Unrecognized options ────────────────────────╮\n"
        "│ Unrecognized options: --episdes, 3            │\n"
        "│ ───────────────────────────────────────────── │\n"
        "│ Perhaps you meant:                            │\n"
        "│     --episodes INT                            │\n"
        "│         rollouts, with seeds seed, seed + 1.  │\n"
        "│ ───────────────────────────────────────────── │\n"
        "│ For full helptext, run kinbi eval --help      │\n"
        "╰───────────────────────────────────────────────╯\n")
    plain = ("Unrecognized options\n-----\nUnrecognized options: --episdes, 3\n-----\n"
             "Perhaps you meant:\n    --episodes INT\n        rollouts, with seeds seed.\n"
             "-----\nFor full helptext, run kinbi eval --help\n")
    want = ("Unrecognized options: --episdes, 3; perhaps you meant --episodes; "
            "see kinbi eval --help")
    assert usage_error_line(terminal, "kinbi eval") == want
    assert usage_error_line(plain, "kinbi eval") == want
    assert usage_error_line("", "kinbi eval") == \
        "cannot parse the arguments; see kinbi eval --help"
