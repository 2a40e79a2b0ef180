"""A real full disk (a 40 KiB tmpfs, where root may mount one): every writer answers with
one line, exits 2, and leaves no temporary or lock behind (a segfault of the HDF5 library
on ENOSPC used to end `dataset import`)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

SMALL = "40k"


@pytest.fixture
def full_disk(tmp_path):
    mount = tmp_path / "small"
    mount.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={SMALL}", "tmpfs", str(mount)],
                          capture_output=True, text=True)
    if made.returncode:
        pytest.skip(f"cannot mount a tmpfs here ({made.stderr.strip()})")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], check=False)


def _kinbi(*argv, cwd=None):
    return subprocess.run([sys.executable, "-m", "kinbi.cli", *argv], capture_output=True,
                          text=True, timeout=300, cwd=cwd)


@pytest.fixture(scope="module")
def export_dir(world, tmp_path_factory):
    out = tmp_path_factory.mktemp("lr") / "lr"
    assert _kinbi("dataset", "export", str(world / "lift.hdf5"), "--out", str(out)).returncode \
        == 0
    return out


@pytest.mark.parametrize("command", ["import", "extract", "export", "collect", "train"])
def test_writers_on_a_full_disk_say_so_in_one_line(world, export_dir, full_disk, command):
    data = str(world / "lift.hdf5")
    argv = {"import": ["dataset", "import", str(export_dir), "--task", "lift", "--out",
                       str(full_disk / "x.hdf5")],
            "extract": ["dataset", "extract", data, "--out", str(full_disk / "e.hdf5")],
            "export": ["dataset", "export", data, "--out", str(full_disk / "lr")],
            "collect": ["collect", "--task", "lift", "--episodes", "3", "--out",
                        str(full_disk / "c.hdf5"), "--quiet"],
            "train": ["train", "--dataset", data, "--out", str(full_disk / "run"), "--epochs",
                      "2", "--batch-size", "16", "--quiet"]}[command]
    r = _kinbi(*argv)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    err = r.stderr.strip()
    assert err.count("\n") == 0 and "No space left on device" in err, err
    left = [p.name for p in full_disk.rglob("*") if p.name.endswith((".tmp", ".lock", ".next"))]
    assert not left, left
