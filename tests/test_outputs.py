"""kinbi.outputs: an mp4 that ffmpeg cut short is an error, not a file."""

import errno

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
