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
    _, err = proc.communicate(timeout=60)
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
