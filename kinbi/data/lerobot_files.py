"""The growing files of a LeRobot v3.0 export: parquet files and mp4 videos that roll over
to the next file index at their size limit (LeRobot's rule: a new file when the current
one's size plus the next episode's would reach the limit; a file always takes its first
episode), the next chunk after ``chunks_size`` files. Used by :mod:`kinbi.data.lerobot`.

LeRobot's writer measures a parquet file by its size on disk (compressed) plus the next
episode's estimate; kinbi by the uncompressed Arrow size, known before anything is written,
so at the same limit kinbi's files hold at most as many episodes as LeRobot's. The limit is
the writer's choice: LeRobot's reader finds every file through the episodes' indices.
"""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from kinbi.data import lerobot_format as fmt
from kinbi.data.store import DatasetError
from kinbi.outputs import disk_nearly_full

MIB = 1024 * 1024


class RollingParquet:
    """Parquet files of one path template, each closed and the next begun when the next
    table would take it past ``limit_mb`` (the uncompressed Arrow size); tables are
    buffered until they hold ``batch_rows`` rows, then written as one row group."""

    def __init__(self, root: Path, template: str, schema: pa.Schema, limit_mb: float,
                 chunks_size: int, batch_rows: int = 1):
        self.root, self.template, self.schema = root, template, schema
        self.limit, self.chunks_size, self.batch_rows = limit_mb * MIB, chunks_size, batch_rows
        self.chunk = self.file = 0
        self.files = 0
        self._writer: pq.ParquetWriter | None = None
        self._size = 0
        self._buffer: list[pa.Table] = []

    def place(self, nbytes: int) -> tuple[int, int]:
        """(chunk, file) that a table of ``nbytes`` goes to (LeRobot's rule: a new file when
        size + nbytes would reach the limit; a file always takes its first table)."""
        if self._size and self._size + nbytes >= self.limit:
            self._close_file()
            self.chunk, self.file = fmt.next_file(self.chunk, self.file, self.chunks_size)
        return self.chunk, self.file

    def write(self, table: pa.Table) -> None:
        """Append ``table`` to the current file (call :meth:`place` first)."""
        self._buffer.append(table.cast(self.schema))
        if len(self._buffer) > 1:  # one contiguous table: hundreds of one-row tables of
            # ~170 columns held ~0.15 MB each (measured), their concatenation a few kB
            self._buffer = [pa.concat_tables(self._buffer).combine_chunks()]
        self._size += table.nbytes
        if sum(t.num_rows for t in self._buffer) >= self.batch_rows:
            self._flush()

    def _flush(self) -> None:
        if not self._buffer:
            return
        if self._writer is None:
            path = self.root / self.template.format(chunk_index=self.chunk,
                                                    file_index=self.file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(path, self.schema, compression="snappy")
            self.files += 1
        self._writer.write_table(pa.concat_tables(self._buffer))
        self._buffer = []

    def _close_file(self) -> None:
        self._flush()
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        self._size = 0

    def close(self) -> None:
        self._close_file()


class RollingVideo:
    """The mp4 files of one camera. Each episode is encoded on its own first (H.264,
    yuv420p, a keyframe every 2 frames, no B-frames), so its size is known; it joins the
    current file unless that would take the file to ``limit_mb`` (then the next file
    begins), and a finished file is its episodes' segments joined without re-encoding."""

    def __init__(self, root: Path, key: str, limit_mb: float, chunks_size: int):
        self.root, self.key, self.limit, self.chunks_size = root, key, limit_mb * MIB, \
            chunks_size
        self.chunk = self.file = 0
        self.files = 0
        self.frames = 0  # in the current file
        self._segments: list[Path] = []
        self._size = 0
        self._scratch = root / ".segments" / key

    def add(self, frames: np.ndarray) -> tuple[int, int, float]:
        """Append an episode's (T, H, W, 3) uint8 frames; returns the (chunk, file,
        from_timestamp [s]) where they are."""
        import imageio.v2 as imageio

        self._scratch.mkdir(parents=True, exist_ok=True)
        segment = self._scratch / f"{self.files}-{len(self._segments)}.mp4"
        writer = imageio.get_writer(segment, format="FFMPEG", mode="I", fps=fmt.FPS,
                                    codec="libx264", pixelformat="yuv420p",
                                    macro_block_size=1, ffmpeg_log_level="error",
                                    output_params=["-g", "2", "-bf", "0"])
        try:
            for frame in frames:
                writer.append_data(frame)
        finally:
            writer.close()
        # imageio-ffmpeg does not check ffmpeg's exit status: on a full disk the segment
        # is cut short without an error (reading it back would cost ~40 % of the export)
        if disk_nearly_full(segment.parent):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(segment))
        size = segment.stat().st_size
        if self._segments and self._size + size >= self.limit:
            self._finish()
            self.chunk, self.file = fmt.next_file(self.chunk, self.file, self.chunks_size)
        start = self.frames / fmt.FPS
        self._segments.append(segment)
        self._size += size
        self.frames += len(frames)
        return self.chunk, self.file, start

    def _finish(self) -> None:
        if not self._segments:
            return
        import subprocess

        import imageio_ffmpeg

        path = self.root / fmt.VIDEO_PATH.format(video_key=self.key, chunk_index=self.chunk,
                                                 file_index=self.file)
        path.parent.mkdir(parents=True, exist_ok=True)
        # no atomic writer here: these are moves and writes inside the export's staged
        # directory, which takes the output's place as a whole (outputs.atomic_directory)
        if len(self._segments) == 1:
            os.replace(self._segments[0], path)
        else:
            listing = self._scratch / "segments.txt"  # ffmpeg's input list, scratch
            listing.write_text("".join(f"file '{p.resolve()}'\n" for p in self._segments))
            done = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel",
                                   "error", "-f", "concat", "-safe", "0", "-i", str(listing),
                                   "-c", "copy", str(path)], capture_output=True, text=True)
            if done.returncode:
                raise DatasetError(f"{path}: ffmpeg could not join the episodes' videos "
                                   f"({done.stderr.strip().splitlines()[-1:]})")
            for p in (*self._segments, listing):
                p.unlink()
        self.files += 1
        self._segments, self._size, self.frames = [], 0, 0

    def close(self) -> None:
        """Write the last file and remove this camera's scratch segments (only its own:
        the other cameras' segments are still to be joined)."""
        self._finish()
        shutil.rmtree(self._scratch, ignore_errors=True)
        scratch = self._scratch.parent
        if scratch.is_dir() and not any(scratch.iterdir()):
            scratch.rmdir()
