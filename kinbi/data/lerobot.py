"""Export of a kinbi dataset as a LeRobotDataset v3.0 directory (layout:
:mod:`kinbi.data.lerobot_format`), written with pyarrow and imageio, no LeRobot needed.

One frame per control step (20 fps). Columns: ``observation.state`` (D,) the low-dimensional
observations concatenated in sorted key order (quaternions wxyz; the names say which value is
which: ``cup_pos.x``, ``left_quat.w``, ``left_gripper.0``), ``action`` (A,) the thesis's delta
action the dataset stores (A = 14, or 12 without grippers), ``action.pose`` (16,) the
PoseTargets it stores (per arm position [m], wxyz quaternion, gripper), ``next.reward``,
``next.done``, and LeRobot's ``timestamp`` [s], ``frame_index``, ``episode_index``, ``index``,
``task_index``. Values keep kinbi's float64, so an import gives back the very numbers
(LeRobot's reader hands them out as float32 tensors). With ``images``: one H.264 video per
camera, ``observation.images.<camera>``, from the file's ``obs/<camera>_image`` frames
(``kinbi dataset extract --view images``) or, when it has none, rendered from its states as
that extraction renders them.

The export streams: one episode in memory at a time (and the frames of the data row group
being filled, :data:`DATA_ROWS`), the next file begun when a file reaches its size limit.
It is written into a temporary directory beside the output that takes its place when
complete (:func:`kinbi.outputs.atomic_directory`: every file flushed first); an existing
output is replaced only with ``overwrite``.
"""

from __future__ import annotations

import json
import math
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from kinbi.data import lerobot_format as fmt
from kinbi.data.lerobot_files import RollingParquet, RollingVideo
from kinbi.data.store import DatasetError, demo_names, env_args, reading
from kinbi.errors import ConfigError, UnknownNameError
from kinbi.outputs import os_reason

FORMATS = ("lerobot",)
EPISODE_ROWS = 256
"""Episode rows buffered per row group of the episodes metadata."""
DATA_ROWS = 4096
"""Frames buffered per row group of the data files (about 2 MB of a lift export). A row
group per episode, as LeRobot's writer makes them, leaves ~14 kB of footer metadata per
episode in memory until the file closes (22 MB for 1600 episodes, measured)."""


@dataclass(frozen=True)
class ExportReport:
    """What an export wrote: episodes, frames, parquet data files, videos per camera."""

    out: Path
    episodes: int
    frames: int
    data_files: int
    video_files: int
    seconds: float


@contextmanager
def _writing(out: Path):
    """An OSError while writing (a full disk, a vanished directory) as a DatasetError
    naming the output (inside :func:`~kinbi.data.store.reading` it would name the source)."""
    try:
        yield
    except OSError as exc:
        raise DatasetError(f"{out}: cannot write the export ({os_reason(exc)}); "
                           "nothing was written") from None


# --------------------------------------------------------------------- schema
def _layout(group: h5py.Group) -> tuple[list[str], list[str]]:
    """(low-dimensional observation keys, image keys) of a demo, sorted."""
    obs = group["obs"]
    state = sorted(k for k in obs if obs[k].dtype.kind == "f" and obs[k].ndim in (1, 2))
    images = sorted(k for k in obs if obs[k].dtype == np.uint8 and obs[k].ndim == 4
                    and k.endswith("_image"))
    return state, images


def _features(group: h5py.Group, state: list[str], cameras: dict[str, tuple[int, int]]
              ) -> dict[str, dict]:
    """info.json's ``features`` for a file whose first demo is ``group``; ``cameras``:
    camera -> (height, width) [px]."""
    features: dict[str, dict] = {}
    if state:
        names = [n for k in state for n in fmt.component_names(k, group["obs"][k].shape[1:])]
        features["observation.state"] = {"dtype": "float64", "shape": [len(names)],
                                         "names": names}
    for camera, (h, w) in cameras.items():
        features[f"observation.images.{camera}"] = {
            "dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
            "info": {"video.height": h, "video.width": w, "video.codec": "h264",
                     "video.pix_fmt": "yuv420p", "video.is_depth_map": False,
                     "video.fps": fmt.FPS, "video.channels": 3, "has_audio": False}}
    dim = group["actions"].shape[1]
    features["action"] = {"dtype": "float64", "shape": [dim], "names": fmt.action_names(dim)}
    features["action.pose"] = {"dtype": "float64", "shape": [16], "names": fmt.POSE_NAMES}
    features["next.reward"] = {"dtype": "float64", "shape": [1], "names": None}
    features["next.done"] = {"dtype": "bool", "shape": [1], "names": None}
    features.update(json.loads(json.dumps(fmt.INDEX_FEATURES)))
    return features


def _episode_schema(features: dict) -> pa.Schema:
    fields = [("episode_index", pa.int64()), ("tasks", pa.list_(pa.string())),
              ("length", pa.int64()), ("data/chunk_index", pa.int64()),
              ("data/file_index", pa.int64()), ("dataset_from_index", pa.int64()),
              ("dataset_to_index", pa.int64())]
    for key, f in features.items():
        if f["dtype"] == "video":
            fields += [(f"videos/{key}/chunk_index", pa.int64()),
                       (f"videos/{key}/file_index", pa.int64()),
                       (f"videos/{key}/from_timestamp", pa.float64()),
                       (f"videos/{key}/to_timestamp", pa.float64())]
    for key, f in features.items():
        value = pa.list_(pa.list_(pa.list_(pa.float64()))) if f["dtype"] == "video" \
            else pa.list_(pa.float64())
        extreme = value if f["dtype"] in ("video", "float32", "float64") \
            else pa.list_(fmt.arrow_type({"dtype": f["dtype"], "shape": [1]}))
        for stat in ("min", "max", "mean", "std", *fmt.QUANTILE_KEYS):
            fields.append((f"stats/{key}/{stat}", extreme if stat in ("min", "max") else value))
        fields.append((f"stats/{key}/count", pa.list_(pa.int64())))
    fields += [("meta/episodes/chunk_index", pa.int64()), ("meta/episodes/file_index", pa.int64())]
    return pa.schema(fields)


# --------------------------------------------------------------------- export
def _frames(group: h5py.Group, e: int, start: int, state: list[str]) -> dict[str, np.ndarray]:
    """The per-frame columns of demo ``group`` (episode ``e`` from global index ``start``)."""
    T = int(group["actions"].shape[0])
    steps = np.arange(T, dtype=np.int64)
    cols: dict[str, np.ndarray] = {}
    if state:
        cols["observation.state"] = np.concatenate(
            [group["obs"][k][()].reshape(T, -1) for k in state], axis=1)
    cols["action"] = group["actions"][()]
    cols["action.pose"] = group["action_poses"][()].reshape(T, 16)
    cols["next.reward"] = group["rewards"][()]
    cols["next.done"] = group["dones"][()].astype(bool)
    cols["timestamp"] = (steps / fmt.FPS).astype(np.float32)
    cols["frame_index"] = steps
    cols["episode_index"] = np.full(T, e, dtype=np.int64)
    cols["index"] = start + steps
    cols["task_index"] = np.zeros(T, dtype=np.int64)
    return cols


class StateRenderer:
    """(T, size, size, 3) frames of ``camera`` rendered from a demo's states, as
    ``kinbi dataset extract --view images`` renders them."""

    def __init__(self, f: h5py.File, src: Path, camera: str, size: int):
        from kinbi.data.extract import ImageView
        from kinbi.data.replay import env_for

        self.src, self.camera = src, camera
        self.env = env_for(env_args(f), src)
        cams = [self.env.model.camera(i).name for i in range(self.env.model.ncam)]
        if camera not in cams:
            raise UnknownNameError("camera", camera, cams)
        self.view = ImageView(camera, size, size)

    def __call__(self, group: h5py.Group) -> np.ndarray:
        if "states" not in group:
            raise DatasetError(f"{self.src}: {group.name} has no states to render images "
                               "from (an imported dataset); export it without --images")
        out = []
        for s in group["states"][()]:
            self.env.set_state(s)
            out.append(self.view(self.env)[f"{self.camera}_image"])
        return np.stack(out)

    def close(self) -> None:
        self.view.close()


def is_lerobot_export(directory: Path) -> bool:
    """Whether ``directory`` holds a LeRobot v3.0 dataset (``meta/info.json`` of that
    codebase version): what ``--overwrite`` may replace."""
    try:
        info = json.loads((directory / fmt.INFO_PATH).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(info, dict) and info.get("codebase_version") == fmt.CODEBASE_VERSION


def export_lerobot(src: str | Path, out: str | Path, images: bool = False,
                   camera: str = "overview", size: int = 84, overwrite: bool = False,
                   data_file_size_mb: float = fmt.DATA_FILES_SIZE_MB,
                   video_file_size_mb: float = fmt.VIDEO_FILES_SIZE_MB,
                   chunks_size: int = fmt.CHUNKS_SIZE) -> ExportReport:
    """Write the dataset ``src`` as a LeRobot v3.0 directory ``out`` (module doc)."""
    from kinbi.outputs import OutputError, OutputLock, check_not_input, check_output

    start_time = time.perf_counter()
    src, out = Path(src), Path(out)
    if not (0 < data_file_size_mb < math.inf and 0 < video_file_size_mb < math.inf) \
            or chunks_size < 1:  # NaN fails every comparison
        raise ConfigError("file size limits must be finite and > 0 MB and chunks_size >= 1, "
                          f"got {data_file_size_mb}, {video_file_size_mb}, {chunks_size}")
    if images and (size < 16 or size % 2):
        raise ConfigError(f"--size {size}: video frames need an even size >= 16 px (H.264)")
    out = Path(os.path.abspath(out))  # "." and "dir/.." get a name
    check_not_input(out, [src], "output directory")
    check_output(out, overwrite, "output directory", directory=True)
    if out.exists() and any(out.iterdir()) and not is_lerobot_export(out):
        raise OutputError(f"{out}: exists and is not a LeRobot dataset; --overwrite replaces "
                          "only a dataset kinbi exported, never another folder")
    with OutputLock(out, "export"):  # one writer per output directory
        return _export_locked(src, out, images, camera, size, data_file_size_mb,
                              video_file_size_mb, chunks_size, start_time)


def _export_locked(src: Path, out: Path, images: bool, camera: str, size: int,
                   data_file_size_mb: float, video_file_size_mb: float, chunks_size: int,
                   start_time: float) -> ExportReport:
    from kinbi.outputs import atomic_directory

    render = None
    try:  # the export is filled in a temporary directory that takes out's place when whole
        with _writing(out), atomic_directory(out) as root, reading(src) as f:
            args = env_args(f)
            names = demo_names(f)
            if not names:
                raise DatasetError(f"{src}: holds no demos; nothing to export")
            first = f["data"][names[0]]
            state, image_keys = _layout(first)
            cameras: dict[str, tuple[int, int]] = {}
            if images and image_keys:
                for k in image_keys:
                    h, w = first["obs"][k].shape[1:3]
                    if h % 2 or w % 2:
                        raise ConfigError(f"{src}: {k} frames are {w}x{h} px; H.264 video "
                                          "needs even sizes")
                    cameras[k[:-len("_image")]] = (h, w)
            elif images:
                render = StateRenderer(f, src, camera, size)
                cameras[camera] = (size, size)
            features = _features(first, state, cameras)
            counts = _write(f, names, root, features, state, image_keys, cameras, render,
                            args, data_file_size_mb, video_file_size_mb, chunks_size, src, out)
    finally:
        if render is not None:
            render.close()
    return ExportReport(out, *counts, time.perf_counter() - start_time)


def _number(x: float) -> int | float:
    """``x`` as an int when it is one (info.json's sizes are integers in LeRobot's)."""
    return int(x) if float(x).is_integer() else float(x)


def _check_columns(cols: dict[str, np.ndarray], features: dict, src: Path, name: str,
                   first: str) -> None:
    """DatasetError unless demo ``name``'s columns are finite and of ``features``' sizes
    (those of the file's first demo, ``first``)."""
    for key, col in cols.items():
        if np.issubdtype(col.dtype, np.floating) and not np.isfinite(col).all():
            raise DatasetError(f"{src}: {name}'s {key} holds NaN or inf; kinbi exports "
                               "finite data only (verify the dataset)")
        if col.ndim > 1 and list(col.shape[1:]) != features[key]["shape"]:
            raise DatasetError(f"{src}: {name} has {key} of {col.shape[1]} values, "
                               f"{first} of {features[key]['shape'][0]} (one "
                               "observation set and action size per file)")


def _write(f, names, root: Path, features, state, image_keys, cameras, render, args,
           data_mb, video_mb, chunks_size, src, out) -> tuple[int, int, int, int]:
    """Fill ``root`` (the staged export directory) with the episodes ``names`` of ``f``;
    (episodes, frames, data files, video files)."""
    data = RollingParquet(root, fmt.DATA_PATH, fmt.frame_schema(features), data_mb,
                          chunks_size, DATA_ROWS)
    episodes = RollingParquet(root, fmt.EPISODES_PATH, _episode_schema(features), data_mb,
                              chunks_size, EPISODE_ROWS)
    videos = {cam: RollingVideo(root, f"observation.images.{cam}", video_mb, chunks_size)
              for cam in cameras}
    total: dict[str, dict] = {}
    frames = 0
    task = fmt.prompt(args["task"])
    for e, name in enumerate(names):
        group = f["data"][name]
        cols = _frames(group, e, frames, state)
        T = len(cols["action"])
        if T == 0:
            raise DatasetError(f"{src}: {name} has no steps; every episode needs one")
        _check_columns(cols, features, src, name, names[0])
        table = pa.table({k: fmt.column(v, features[k]) for k, v in cols.items()})
        with _writing(out):
            chunk, file = data.place(table.nbytes)
            data.write(table)
        # LeRobot's writer takes the statistics of the float64 timestamps frame_index / fps
        # before it stores them as float32: so do we (the same values, the same bins)
        stats = {k: fmt.vector_stats(cols["frame_index"] / fmt.FPS if k == "timestamp"
                                     else v) for k, v in cols.items()}
        row = {"episode_index": e, "tasks": [task], "length": T, "data/chunk_index": chunk,
               "data/file_index": file, "dataset_from_index": frames,
               "dataset_to_index": frames + T}
        for cam, video in videos.items():
            key = f"observation.images.{cam}"
            pixels = group["obs"][f"{cam}_image"][()] if image_keys else render(group)
            if len(pixels) != T:
                raise DatasetError(f"{src}: {name} has {len(pixels)} {cam} frames for {T} "
                                   "steps")
            with _writing(out):
                vc, vf, t0 = video.add(pixels)
            row.update({f"videos/{key}/chunk_index": vc, f"videos/{key}/file_index": vf,
                        f"videos/{key}/from_timestamp": t0,
                        f"videos/{key}/to_timestamp": t0 + T / fmt.FPS})
            stats[key] = fmt.image_stats(pixels)
        for key in features:
            total[key] = fmt.aggregate(total.get(key), stats[key])
            for stat, value in stats[key].items():
                row[f"stats/{key}/{stat}"] = np.asarray(value).tolist()
        row["meta/episodes/chunk_index"] = row["meta/episodes/file_index"] = 0
        probe = pa.Table.from_pylist([row], schema=episodes.schema)
        with _writing(out):
            row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = \
                episodes.place(probe.nbytes)
            episodes.write(pa.Table.from_pylist([row], schema=episodes.schema))
        frames += T
    with _writing(out):
        writers: list[RollingParquet | RollingVideo] = [data, episodes, *videos.values()]
        for writer in writers:
            writer.close()
        _write_meta(f, root, names, frames, features, total, task, args, cameras, data_mb,
                    video_mb, chunks_size, state, src)
    return len(names), frames, data.files, sum(v.files for v in videos.values())


def _write_meta(f, root: Path, names, frames: int, features, total, task: str, args,
                cameras, data_mb, video_mb, chunks_size, state, src) -> None:
    """``meta/``: info.json, stats.json, the tasks table and kinbi's own record (plain
    writes: the staged directory is moved into place as a whole)."""
    info = {"codebase_version": fmt.CODEBASE_VERSION, "robot_type": f"bimanual_{args['arm']}",
            "total_episodes": len(names), "total_frames": frames, "total_tasks": 1,
            "chunks_size": chunks_size, "data_files_size_in_mb": _number(data_mb),
            "video_files_size_in_mb": _number(video_mb), "fps": fmt.FPS,
            "splits": {"train": f"0:{len(names)}"}, "data_path": fmt.DATA_PATH,
            "video_path": fmt.VIDEO_PATH if cameras else None, "features": features}
    masks = {k: [n.decode() if isinstance(n, bytes) else str(n) for n in f["mask"][k][()]]
             for k in f["mask"]} if "mask" in f else {}
    kinbi = {"format": 1, "source": str(src), "env_args": args,
             "seeds": [int(f["data"][n].attrs.get("seed", -1)) for n in names],
             "observation_keys": state, "masks": masks}
    (root / "meta").mkdir(exist_ok=True)
    (root / fmt.INFO_PATH).write_text(json.dumps(info, indent=4) + "\n")
    (root / fmt.STATS_PATH).write_text(json.dumps(fmt.stats_json(total), indent=4) + "\n")
    pq.write_table(fmt.tasks_table([task]), root / fmt.TASKS_PATH)
    (root / fmt.KINBI_PATH).write_text(json.dumps(kinbi, indent=2) + "\n")


def export(src: str | Path, out: str | Path, format: str = "lerobot", images: bool = False,
           camera: str = "overview", size: int = 84, overwrite: bool = False,
           data_file_size_mb: float = fmt.DATA_FILES_SIZE_MB,
           video_file_size_mb: float = fmt.VIDEO_FILES_SIZE_MB) -> ExportReport:
    """Export ``src`` in ``format`` (one of :data:`FORMATS`; the rest as
    :func:`export_lerobot`)."""
    if format not in FORMATS:
        raise UnknownNameError("export format", format, FORMATS)
    return export_lerobot(src, out, images, camera, size, overwrite, data_file_size_mb,
                          video_file_size_mb)
