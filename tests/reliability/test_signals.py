"""The bad-input battery, part three: signals. A multi-worker collection stopped by SIGINT
or SIGTERM exits 130 / 143 with one line and leaves no worker behind; killed by SIGKILL,
its workers follow it; the file keeps every finished episode and the same command
continues it to the same demonstrations."""

import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest


def _children(pid: int) -> set[int]:
    out = set()
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
                if int(fields[1]) == pid:
                    out.add(int(entry))
            except OSError:
                continue
    return out


def _alive(pids: set[int]) -> set[int]:
    alive = set()
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] != "Z":
                    alive.add(pid)
        except OSError:
            continue
    return alive


@pytest.fixture(autouse=True)
def _no_leftovers(monkeypatch):
    """Every process a test starts is killed at its end, whatever happened."""
    started = []
    popen = subprocess.Popen

    def tracked(*args, **kwargs):
        proc = popen(*args, **kwargs)
        started.append(proc)
        return proc

    monkeypatch.setattr(subprocess, "Popen", tracked)
    yield
    for proc in started:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def _start_collect(out, episodes=30):
    return subprocess.Popen(
        [sys.executable, "-m", "kinbi.cli", "collect", "--task", "lift", "--episodes",
         str(episodes), "--out", str(out), "--workers", "2", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _wait_for_parts(out, proc, n=2, timeout=90):
    parts = out.with_name(out.name + ".parts")
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if parts.is_dir() and len(list(parts.glob("seed_*.hdf5"))) >= n:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    pytest.fail("no episodes written in time")


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_collection_ends_cleanly(tmp_path, sig, code):
    out = tmp_path / "lift.hdf5"
    proc = _start_collect(out)
    _wait_for_parts(out, proc)
    workers = _children(proc.pid)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)  # a loaded 2-core machine is slow to stop
    assert proc.returncode == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "run the same command again" in lines[0], err
    time.sleep(0.5)
    assert not _alive(workers), "workers left running"
    with h5py.File(out) as f:  # readable, every finished episode
        assert len(f["data"]) >= 2


def test_killed_collection_leaves_no_worker_and_resumes_to_the_same_data(tmp_path):
    out = tmp_path / "lift.hdf5"
    proc = _start_collect(out, episodes=6)
    _wait_for_parts(out, proc)
    workers = _children(proc.pid)
    assert workers
    proc.kill()
    proc.communicate(timeout=30)
    end = time.monotonic() + 10
    while _alive(workers) and time.monotonic() < end:
        time.sleep(0.2)
    assert not _alive(workers), "workers outlived a SIGKILLed parent"
    from kinbi.data.collect import CollectConfig, collect

    collect(CollectConfig("lift", 6, out, workers=2), progress=False)
    reference = tmp_path / "ref.hdf5"
    collect(CollectConfig("lift", 6, reference), progress=False)
    with h5py.File(out) as a, h5py.File(reference) as b:
        assert sorted(a["data"]) == sorted(b["data"])
        for name in b["data"]:
            assert np.array_equal(a["data"][name]["states"][()], b["data"][name]["states"][()])


def _enospc(*args, **kwargs):
    import errno

    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_full_disk_during_collection_is_one_line_and_keeps_the_episodes(tmp_path, capsys,
                                                                          monkeypatch):
    from kinbi.cli import main
    from kinbi.data import store

    out = tmp_path / "lift.hdf5"
    write, calls = store._write_episode, {"n": 0}

    def filling(path, record):
        calls["n"] += 1
        if calls["n"] == 3:
            _enospc()
        return write(path, record)

    monkeypatch.setattr(store, "_write_episode", filling)
    assert main(["collect", "--task", "lift", "--episodes", "4", "--out", str(out),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "No space left on device" in err, err
    assert "keeps the 2 episodes" in err
    with h5py.File(out) as f:
        assert len(f["data"]) == 2


def test_a_full_disk_during_training_keeps_the_last_epoch(world, tmp_path, capsys,
                                                          monkeypatch):
    import json
    import shutil

    from kinbi.cli import main
    from kinbi.learn import checkpoint

    shutil.copy(world / "lift.hdf5", tmp_path / "lift.hdf5")
    out = tmp_path / "run"
    argv = ["train", "--dataset", str(tmp_path / "lift.hdf5"), "--out", str(out),
            "--batch-size", "32", "--quiet", "--policy", "fm"]
    assert main([*argv, "--epochs", "1"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    monkeypatch.setattr(checkpoint, "save_file", _enospc)
    assert main([*argv, "--epochs", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "cannot write the checkpoint of epoch 2" in err, err
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert {k: v for k, v in after.items() if k != "log.csv"} == \
        {k: v for k, v in before.items() if k != "log.csv"}
    assert json.loads((out / "train_state.json").read_text())["epoch"] == 1


def test_a_full_disk_during_an_eval_video_keeps_the_evaluation(world, tmp_path, capsys,
                                                              monkeypatch):
    """ffmpeg, out of space, stops and breaks its pipe: the video is dropped (no partial
    file), the rollouts go on, the JSON is written and the error is one line (it was a
    traceback that lost the evaluation)."""
    import json
    import shutil
    from collections import namedtuple

    from kinbi.cli import main
    from kinbi.learn import video

    made = video.EpisodeVideo.__init__

    class Filling:
        def __init__(self, writer):
            self.writer, self.frames = writer, 0

        def append_data(self, image):
            self.frames += 1
            if self.frames == 4:
                raise OSError("[Errno 32] Broken pipe\n\nFFMPEG COMMAND: ...")
            self.writer.append_data(image)

        def close(self):
            self.writer.close()

    def filling(self, *args, **kwargs):
        made(self, *args, **kwargs)
        self._writer = Filling(self._writer)

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(video.EpisodeVideo, "__init__", filling)
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10**9, 10**9, 4096))
    out, result = tmp_path / "first.mp4", tmp_path / "eval.json"
    assert main(["eval", "--checkpoint", str(world / "fm"), "--episodes", "3", "--horizon",
                 "8", "--video", str(out), "--json", str(result), "--device", "cpu"]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert err.count("\n") == 0 and "not written (No space left on device)" in err, err
    assert "the evaluation finished" in err and "success" in captured.out
    r = json.loads(result.read_text())
    assert r["episodes"] == 3 and len(r["lengths"]) == 3 and r["video"] is None
    assert "No space left on device" in r["video_error"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eval.json"]


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_training_ends_in_one_line_with_its_checkpoint(world, tmp_path, sig,
                                                                   code):
    import shutil

    from kinbi.learn.checkpoint import load_policy

    shutil.copy(world / "lift.hdf5", tmp_path / "lift.hdf5")
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinbi.cli", "train", "--dataset", str(tmp_path / "lift.hdf5"),
         "--out", str(out), "--epochs", "500", "--batch-size", "32", "--policy", "fm",
         "--device", "cpu", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    end = time.monotonic() + 120
    while not (out / "train_state.json").is_file():
        assert proc.poll() is None and time.monotonic() < end, proc.communicate()
        time.sleep(0.2)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "run the same command again" in lines[0], err
    assert load_policy(out).policy is not None  # the last epoch's checkpoint is whole


def test_the_viewer_refuses_a_damaged_dataset_before_serving(tmp_path, capsys):
    import shutil

    from kinbi.cli import main
    from kinbi.data.collect import CollectConfig, collect

    data = tmp_path / "lift.hdf5"
    collect(CollectConfig("lift", 1, data), progress=False)
    with h5py.File(data, "r+") as f:
        f["data"].attrs["env_args"] = "{nope"
    copy = tmp_path / "copy.hdf5"
    shutil.copy(data, copy)
    assert main(["view", "--dataset", str(data), "--port", "18766"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "env_args is damaged" in err, err
    assert data.read_bytes() == copy.read_bytes()


def test_an_interrupted_pool_ends_its_running_workers_at_once():
    """Ctrl-C / SIGTERM in `kinbi experiment --workers 2` (trainings) or `kinbi eval
    --workers 2` leaves the pool's block by an exception: the workers are ended then, not
    after their running task (a training of half an hour) finishes."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from kinbi.workers import stopped_on_exit_by_error

    start = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool, \
                stopped_on_exit_by_error(pool):
            futures = [pool.submit(time.sleep, 120) for _ in range(2)]
            while not all(f.running() for f in futures):
                time.sleep(0.05)
            workers = list(pool._processes.values())
            raise KeyboardInterrupt
    assert time.monotonic() - start < 30
    # the pool's own manager thread may reap a worker between our join and is_alive (its
    # waitpid then wins and ours sees ECHILD for a moment), so give the bookkeeping 5 s
    deadline = time.monotonic() + 5
    while any(w.is_alive() for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(w.is_alive() for w in workers)
    assert time.monotonic() - start < 35


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_the_viewer_stops_on_a_signal_with_the_documented_status(tmp_path, sig, code):
    from kinbi.viewer.server import free_port

    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinbi.cli", "view", "--expert", "--task", "lift", "--port",
         str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    end = time.monotonic() + 90
    while time.monotonic() < end:  # serving once the URL is printed
        line = proc.stdout.readline()
        if "kinbi view:" in line or proc.poll() is not None:
            break
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def _descendants(pid: int) -> set[int]:
    found, todo = set(), [pid]
    while todo:
        for child in _children(todo.pop()):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def test_a_killed_evaluation_leaves_no_process_behind(world):
    """``kinbi eval --workers 2`` SIGKILLed: its forkserver, the workers the server forked
    and the resource tracker all end within seconds."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinbi.cli", "eval", "--checkpoint", str(world / "fm"),
         "--episodes", "40", "--workers", "2"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    end = time.monotonic() + 60
    while time.monotonic() < end and len(_descendants(proc.pid)) < 4:  # server + 2 workers
        time.sleep(0.2)
    family = _descendants(proc.pid)
    assert len(family) >= 4, family
    proc.kill()
    proc.wait(timeout=30)
    end = time.monotonic() + 15
    while _alive(family) and time.monotonic() < end:
        time.sleep(0.2)
    assert not _alive(family), "processes outlived a SIGKILLed evaluation"


def _sleep_and_return(seconds):
    time.sleep(seconds)
    return seconds


def test_stopped_pool_never_waits_on_a_half_written_result():
    """A worker terminated half-way through writing its result leaves a partial message in
    the result pipe; the pool's manager thread, blocked reading the rest of it, must still
    end once the pool is stopped (the interpreter joins it at exit: a hung command)."""
    import multiprocessing
    import struct
    from concurrent.futures import ProcessPoolExecutor

    from kinbi.workers import stop_pool

    pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork"))
    assert pool.submit(_sleep_and_return, 0.0).result(timeout=60) == 0.0
    manager = pool._executor_manager_thread
    running = pool.submit(_sleep_and_return, 30.0)
    writer = pool._result_queue._writer
    os.write(writer.fileno(), struct.pack("!i", 1000) + b"\x80" * 10)  # 10 of 1000 bytes
    time.sleep(0.5)  # the manager is reading the rest now
    assert manager.is_alive()
    stop_pool(pool)
    manager.join(timeout=20)
    assert not manager.is_alive(), "the pool's manager thread still waits on the pipe"
    assert running.done()
