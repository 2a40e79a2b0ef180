"""The executor interface on this machine (kinbi.exec.local): results as shards finish,
shards submitted while iterating, a shard's own error as it was raised, a pool process
killed mid-shard retried on a new pool (bounded), and the one-line errors of the CLI's
executor options. Ray's own tests: test_ray_cluster.py."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest

from kinbi.cli import main
from kinbi.exec import ExecutorError, MissingExtraError, make_executor


def square(x: int) -> int:
    return x * x


def pid_of(_: int) -> int:
    return os.getpid()


def fail(message: str) -> None:
    raise ValueError(message)


def die_once(marker: str, x: int) -> int:
    """Kills its own process the first time it runs (the marker file says it ran)."""
    path = Path(marker)
    if not path.exists():
        path.write_text("died")
        os.kill(os.getpid(), signal.SIGKILL)
    return x * x


def always_die(x: int) -> int:
    os.kill(os.getpid(), signal.SIGKILL)
    return x


def test_one_worker_runs_inline_in_order():
    with make_executor("local", 1) as ex:
        assert ex.inline
        seen = []
        ex.submit(square, (3,), tag="a")
        for tag, result in ex.as_completed():
            seen.append((tag, result))
            if tag == "a":  # submitted while iterating: picked up
                ex.submit(square, (4,), tag="b")
        assert seen == [("a", 9), ("b", 16)]
        assert ex.map(pid_of, [(0,), (1,)]) == [os.getpid()] * 2


@pytest.mark.parametrize("workers", [1, 2])
def test_shards_submitted_first_run_ahead_of_the_queue_in_their_order(workers):
    with make_executor("local", workers) as ex:
        for i, first in enumerate([False, False, False, True, True]):
            ex.submit(square, (i,), tag=i, first=first)
        assert [shard.tag for shard in ex._queue] == [3, 4, 0, 1, 2]  # nothing started yet
        done = sorted(tag for tag, _ in ex.as_completed())
    assert done == [0, 1, 2, 3, 4]


def test_shards_queue_by_rank_within_first_and_by_submission_within_a_rank():
    with make_executor("local", 1) as ex:
        for tag, first, rank in [("t5", False, 5), ("t1", False, 1), ("t1b", False, 1),
                                 ("e", True, 0), ("t0", False, 0), ("e2", True, 0),
                                 ("t3", False, 3)]:
            ex.submit(square, (1,), tag=tag, first=first, rank=rank)
        assert [s.tag for s in ex._queue] == ["e", "e2", "t0", "t1", "t1b", "t3", "t5"]
        assert sorted(tag for tag, _ in ex.as_completed()) == sorted(
            ["e", "e2", "t0", "t1", "t1b", "t3", "t5"])


def test_a_pool_maps_in_order_in_other_processes():
    with make_executor("local", 2, context="fork") as ex:
        assert ex.map(square, [(i,) for i in range(7)]) == [i * i for i in range(7)]
        assert os.getpid() not in ex.map(pid_of, [(i,) for i in range(4)])
        assert ex.retried == []


@pytest.mark.parametrize("workers", [1, 2])
def test_a_shards_own_error_is_raised_as_it_was_never_retried(workers):
    with pytest.raises(ValueError, match="bad shard"):
        with make_executor("local", workers, context="fork") as ex:
            ex.map(fail, [("bad shard",)])
    assert ex.retried == []


def test_a_killed_pool_process_is_replaced_and_its_shard_runs_again(tmp_path):
    marker = str(tmp_path / "died")
    with make_executor("local", 2, context="fork") as ex:
        out = ex.map(die_once, [(marker, i) for i in range(6)])
    assert out == [i * i for i in range(6)]  # every shard once, none lost
    assert len(ex.retried) >= 1 and all(r.attempt == 0 for r in ex.retried)
    assert "pool process died" in ex.retried[0].reason


def test_retries_are_bounded():
    with pytest.raises(ExecutorError, match="lost its worker 2 times"):
        with make_executor("local", 2, context="fork", retries=1) as ex:
            ex.map(always_die, [(1,)])


def test_without_ray_the_ray_executor_is_a_one_line_error_naming_the_extra(
        tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails as if not installed
    with pytest.raises(MissingExtraError, match=r"kinbi\[ray\]"):
        make_executor("ray", 2)
    out = tmp_path / "lift.hdf5"
    assert main(["collect", "--task", "lift", "--episodes", "1", "--out", str(out),
                 "--executor", "ray"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "pip install 'kinbi[ray]'" in err, err
    assert not out.exists()


@pytest.mark.parametrize("argv, message", [
    (["--executor", "dask"], "unknown executor 'dask'; valid: local, ray"),
    (["--ray-address", "10.0.0.1:6379"], "--ray-address needs --executor ray"),
])
def test_bad_executor_options_are_one_line_errors(argv, message, tmp_path, capsys):
    out = tmp_path / "lift.hdf5"
    assert main(["collect", "--task", "lift", "--episodes", "1", "--out", str(out),
                 *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err, err
    assert not out.exists()


def test_an_executor_says_where_its_shards_run_and_what_a_device_asks_for():
    """What depends on the executor's kind is asked of the executor: a local pool runs its
    shards here (its devices are theirs) and asks for nothing beyond a core; Ray places a
    shard on any node, one with a GPU for a shard on cuda."""
    from kinbi.exec import CPU, Resources

    for workers in (1, 3):
        local = make_executor("local", workers)
        assert local.runs_here and local.shard_resources("cuda:0") == CPU
    pytest.importorskip("ray")
    ray = make_executor("ray", 2)  # nothing starts before it is entered
    assert not ray.runs_here and not ray.inline
    assert ray.shard_resources("cuda") == ray.shard_resources("cuda:1") == Resources(gpus=1.0)
    assert ray.shard_resources("cpu") == ray.shard_resources("auto") == CPU
