"""Bad input to `kinbi view` fails with one clear line, before any server starts."""

import socket

import pytest

from kinbi.cli import main
from kinbi.viewer.server import free_port, port_is_free


def _view(argv, capsys) -> str:
    assert main(["view", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_port_in_use_names_the_port(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        err = _view(["--task", "lift", "--port", str(port)], capsys)
    assert f"port {port} on 127.0.0.1 is already in use" in err


@pytest.mark.parametrize("argv, message", [
    (["--task", "fly"], "unknown task 'fly'; valid: "),
    ([], "give --task NAME"),
    (["--task", "lift", "--backend", "mpc"], "unknown tracker backend 'mpc'"),
    (["--task", "lift", "--speed", "0"], "--speed must be > 0"),
    (["--task", "lift", "--expert", "--teleop"], "choose one source"),
])
def test_unknown_names_and_impossible_settings(argv, message, capsys):
    port = free_port()
    assert message in _view([*argv, "--port", str(port)], capsys)
    assert port_is_free("127.0.0.1", port)


def test_missing_checkpoint(tmp_path, capsys):
    err = _view(["--checkpoint", str(tmp_path / "runs" / "nope"), "--port", str(free_port())],
                capsys)
    assert "runs/nope: no such checkpoint directory" in err
    (tmp_path / "empty").mkdir()
    err = _view(["--checkpoint", str(tmp_path / "empty"), "--port", str(free_port())], capsys)
    assert "not a kinbi checkpoint" in err


def test_dataset_episode_out_of_range_and_missing_dataset(lift2, tmp_path, capsys):
    port = free_port()
    err = _view(["--dataset", str(lift2), "--episode", "3", "--port", str(port)], capsys)
    assert "episode 3 is out of range; the dataset has 2 episodes (0 … 1)" in err
    err = _view(["--dataset", str(tmp_path / "none.hdf5"), "--port", str(port)], capsys)
    assert "none.hdf5: no such dataset file" in err
    err = _view(["--dataset", str(lift2), "--task", "quad_insert", "--port", str(port)], capsys)
    assert "holds 'lift' demos, not 'quad_insert'" in err
    assert port_is_free("127.0.0.1", port)
