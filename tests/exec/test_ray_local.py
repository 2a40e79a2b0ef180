"""`kinbi collect --executor ray` without an address: a private Ray for the command that
listens on 127.0.0.1 only, has no dashboard, leaves kinbi's SIGTERM handler in force, and
writes the same file as a local collection."""

from __future__ import annotations

import ipaddress
import os
import signal

import h5py
import numpy as np
import pytest

ray = pytest.importorskip("ray")

from kinbi.cli import main  # noqa: E402
from kinbi.data.collect import CollectConfig, collect  # noqa: E402
from kinbi.exec import ray as ray_executor  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def _listening(pids: list[int]) -> list[tuple[int, str, int]]:
    import psutil  # Ray's own copy, importable once ray is

    out = []
    for pid in pids:
        try:
            conns = psutil.Process(pid).net_connections(kind="inet")
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        out += [(pid, c.laddr.ip, c.laddr.port) for c in conns if c.status == "LISTEN"]
    return out


def test_a_private_ray_listens_on_loopback_only_and_collects_the_local_file(
        tmp_path, monkeypatch, capsys):
    import psutil

    if ray.is_initialized():
        pytest.skip("a Ray session of another test is still connected")
    seen = {}
    real_start = ray_executor.RayExecutor.start

    def start_and_look(self):
        real_start(self)
        kids = [p.pid for p in psutil.Process(os.getpid()).children(recursive=True)]
        seen["listening"] = _listening([os.getpid(), *kids])
        seen["sigterm"] = signal.getsignal(signal.SIGTERM)
        seen["resources"] = ray.cluster_resources()

    monkeypatch.setattr(ray_executor.RayExecutor, "start", start_and_look)
    out = tmp_path / "lift.hdf5"
    assert main(["collect", "--task", "lift", "--episodes", "2", "--out", str(out),
                 "--workers", "2", "--executor", "ray", "--quiet"]) == 0
    assert "2 demonstrations" in capsys.readouterr().out
    assert seen["listening"], "no Ray server found"
    loopback = [ipaddress.ip_address(ip) for _, ip, _ in seen["listening"]]
    assert all(a.is_loopback or getattr(a, "ipv4_mapped", None) and a.ipv4_mapped.is_loopback
               for a in loopback), seen["listening"]
    assert seen["resources"]["CPU"] >= 2 and "node:127.0.0.1" in seen["resources"]
    from kinbi.cli import _on_sigterm

    assert seen["sigterm"] is _on_sigterm  # ray.init's own handler was put back
    assert not ray.is_initialized()  # shut down with the command
    reference = tmp_path / "ref.hdf5"
    collect(CollectConfig("lift", 2, reference), progress=False)
    with h5py.File(out) as a, h5py.File(reference) as b:
        assert sorted(a["data"]) == sorted(b["data"])
        for name in b["data"]:
            assert np.array_equal(a["data"][name]["states"][()], b["data"][name]["states"][()])
