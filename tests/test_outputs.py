"""kinbi.outputs: an mp4 that ffmpeg cut short is an error, not a file."""

import errno
import os

import numpy as np
import pytest

from kinbi import outputs


def _mp4(path, frames: int) -> None:
    import imageio.v2 as imageio

    writer = imageio.get_writer(path, format="FFMPEG", mode="I", fps=20, codec="libx264",
                                macro_block_size=1, ffmpeg_log_level="quiet")
    rng = np.random.default_rng(0)
    for _ in range(frames):
        writer.append_data(rng.integers(0, 255, (32, 32, 3), dtype=np.uint8))
    writer.close()


def test_check_mp4_accepts_a_whole_file_and_refuses_a_cut_one(tmp_path, monkeypatch):
    path = tmp_path / "v.mp4"
    _mp4(path, 12)
    outputs.check_mp4(path, 12)
    with pytest.raises(OSError) as wrong:  # another count
        outputs.check_mp4(path, 13)
    assert wrong.value.errno == errno.EIO and "12 for 13 frames" in str(wrong.value)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # what a full disk leaves, without an error
    with pytest.raises(OSError) as cut:
        outputs.check_mp4(path, 12)
    assert cut.value.errno == errno.EIO and "unreadable" in str(cut.value)
    monkeypatch.setattr(outputs, "disk_nearly_full", lambda directory: True)
    with pytest.raises(OSError) as full:
        outputs.check_mp4(path, 12)
    assert full.value.errno == errno.ENOSPC
    assert outputs.os_reason(full.value) == "No space left on device"


def test_disk_nearly_full_reads_the_free_space(tmp_path):
    assert not outputs.disk_nearly_full(tmp_path)  # the test machine has space left
    assert not outputs.disk_nearly_full(tmp_path / "missing" / "dir")  # unknown: not full


def test_atomic_writes_keep_modes_and_links_and_leave_no_temporary(tmp_path):
    import os

    from kinbi.outputs import UMASK, atomic_path, temporaries_of, write_text_atomic

    new = tmp_path / "new.txt"
    write_text_atomic(new, "a")
    assert new.stat().st_mode & 0o777 == 0o666 & ~UMASK  # not mkstemp's 0600
    kept = tmp_path / "kept.txt"
    kept.write_text("old")
    kept.chmod(0o640)
    write_text_atomic(kept, "new")
    assert kept.read_text() == "new" and kept.stat().st_mode & 0o777 == 0o640
    target, link = tmp_path / "real.txt", tmp_path / "link.txt"
    target.write_text("x")
    os.symlink(target.name, link)
    write_text_atomic(link, "through")
    assert link.is_symlink() and target.read_text() == "through"
    with pytest.raises(RuntimeError), atomic_path(tmp_path / "fails.txt") as tmp:
        tmp.write_text("half")
        raise RuntimeError
    assert not (tmp_path / "fails.txt").exists()
    assert not temporaries_of(tmp_path / "fails.txt") and not list(tmp_path.glob("*.tmp"))
    (tmp_path / "fails.txt.tmp").write_text("a user's own file of that name")
    write_text_atomic(tmp_path / "fails.txt", "ok")
    assert (tmp_path / "fails.txt.tmp").read_text() == "a user's own file of that name"


def test_collect_writes_through_a_symbolic_link(tmp_path):
    import os

    from kinbi.cli import main

    (tmp_path / "real").mkdir()
    os.symlink("real/lift.hdf5", tmp_path / "link.hdf5")
    assert main(["collect", "--task", "lift", "--episodes", "2", "--out",
                 str(tmp_path / "link.hdf5"), "--quiet"]) == 0
    assert (tmp_path / "link.hdf5").is_symlink()
    assert main(["dataset", "info", str(tmp_path / "real" / "lift.hdf5")]) == 0


def test_a_staged_file_outlives_a_block_and_commits_or_discards(tmp_path):
    from kinbi.outputs import StagedFile

    target = tmp_path / "v.mp4"
    target.write_text("old")
    staged = StagedFile(target, suffix=".part.mp4")
    assert staged.tmp.parent == tmp_path and staged.tmp.name.endswith(".part.mp4")
    staged.tmp.write_text("half")
    staged.discard()
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == \
        ["v.mp4"]
    staged = StagedFile(target, suffix=".part.mp4")
    staged.tmp.write_text("new")
    assert staged.commit() == target and target.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.mp4"]


def test_a_directory_is_replaced_whole_or_not_at_all(tmp_path):
    from kinbi.outputs import UMASK, atomic_directory

    out = tmp_path / "export"
    with atomic_directory(out) as root:
        assert root.parent == tmp_path and root.name.endswith(".tmp") and not out.exists()
        (root / "meta").mkdir()
        (root / "meta" / "info.json").write_text("{}")
    assert (out / "meta" / "info.json").read_text() == "{}"
    assert out.stat().st_mode & 0o777 == 0o777 & ~UMASK  # not mkdtemp's 0700
    out.chmod(0o750)
    with pytest.raises(RuntimeError), atomic_directory(out) as root:
        (root / "half.parquet").write_text("cut short")
        raise RuntimeError
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export"]  # nothing left beside
    assert sorted(p.name for p in out.rglob("*")) == ["info.json", "meta"]  # untouched
    with atomic_directory(out) as root:
        (root / "new.txt").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"]  # the old tree is gone
    assert out.stat().st_mode & 0o777 == 0o750  # the replaced directory's mode
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export"]


def test_symlink_atomic_replaces_a_link_and_leaves_no_temporary(tmp_path):
    from kinbi.outputs import symlink_atomic, temporaries_of

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    link = tmp_path / "run"
    symlink_atomic(link, "a")
    assert os.readlink(link) == "a" and link.resolve() == (tmp_path / "a").resolve()
    symlink_atomic(link, "b")  # over an existing link
    assert os.readlink(link) == "b" and temporaries_of(link) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "run"]
