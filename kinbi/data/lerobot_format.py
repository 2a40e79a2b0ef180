"""LeRobotDataset v3.0 on disk: paths, features, statistics and the checks of a directory.

Shared by the export (:mod:`kinbi.data.lerobot`) and the import
(:mod:`kinbi.data.lerobot_import`); it follows LeRobot's documentation of v3.0. A dataset
is a directory::

    meta/info.json        codebase_version "v3.0", fps, features (dtype, shape, names),
                          totals, chunk and file sizes, path templates, splits
    meta/stats.json       per feature min, max, mean, std, count, q01 q10 q50 q90 q99
    meta/tasks.parquet    one row per task: index ``task`` (the prompt), column task_index
    meta/episodes/chunk-CCC/file-FFF.parquet   one row per episode: episode_index, tasks,
                          length, data/ and videos/<key>/ file indices, dataset_from_index /
                          dataset_to_index, meta/episodes/ file indices, stats/<feature>/<stat>
    meta/kinbi.json       kinbi's own: env_args, seeds, observation keys (LeRobot ignores it)
    data/chunk-CCC/file-FFF.parquet            one row per frame, episodes in order
    videos/<key>/chunk-CCC/file-FFF.mp4        the frames of the episodes of that file, in order

Episodes are appended to a file until it would pass its size limit (``data_files_size_in_mb``,
``video_files_size_in_mb``; kinbi measures data by its uncompressed Arrow size, LeRobot's
writer by the compressed file, :mod:`kinbi.data.lerobot_files`), then the next file begins;
a chunk holds at most ``chunks_size`` files.

Statistics are LeRobot's: per episode over its frames (vectors per dimension; images per
channel over frames sampled as LeRobot samples them, scaled to [0, 1], shape (3, 1, 1)),
quantiles by LeRobot's histogram estimate; the dataset's by LeRobot's aggregation
(count-weighted mean, pooled variance, min of min, max of max, quantiles: the
count-weighted mean of the episodes', as lerobot-dataset 0.5 computes them), the
timestamps' from their float64 values, as LeRobot's writer takes them before it stores
float32. ``bench/lerobot_read_check.py`` writes the same frames with LeRobot's own writer
(lerobot-dataset 0.4.4; its statistics code is 0.5.0's): the statistics agree to 1e-9
(LeRobot's one-pass std), except images' std, which that release computes as 0 (uint8
squares overflow; fixed upstream in lerobot PR 3697) and kinbi as the true value.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa

from kinbi.data.store import DatasetError

CODEBASE_VERSION = "v3.0"
FPS = 20
"""Frames per second: kinbi's control rate (``kinbi.sim.timing.CONTROL_DT`` = 0.05 s)."""
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_MB = 100
VIDEO_FILES_SIZE_MB = 200
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE + ".parquet"
INFO_PATH, STATS_PATH, TASKS_PATH = "meta/info.json", "meta/stats.json", "meta/tasks.parquet"
KINBI_PATH = "meta/kinbi.json"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{int(round(q * 100)):02d}" for q in QUANTILES)

INDEX_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
"""The columns every LeRobot dataset has (its ``DEFAULT_FEATURES``)."""


class LeRobotFormatError(DatasetError):
    """A directory is not a readable LeRobot v3.0 dataset (of kinbi data), or one of its
    files is missing or damaged."""


def prompt(task: str) -> str:
    """The task string (``meta/tasks.parquet``) of kinbi task ``task``: its class's
    ``prompt`` (:attr:`kinbi.tasks.base.TaskDef.prompt`), else a generic one."""
    from kinbi.tasks import list_tasks, task_prompt

    known = task_prompt(task) if task in list_tasks() else None
    return known or f"Perform the kinbi task {task!r} with both arms."


def next_file(chunk: int, file: int, chunks_size: int) -> tuple[int, int]:
    """The (chunk, file) index after ``(chunk, file)``: a new chunk after ``chunks_size``
    files."""
    return (chunk + 1, 0) if file >= chunks_size - 1 else (chunk, file + 1)


# ------------------------------------------------------------------- features
def component_names(key: str, shape: tuple[int, ...]) -> list[str]:
    """Names of the values of observation ``key`` per step: ``key`` for a scalar (T,),
    ``key.x …`` for positions, ``key.w …`` for wxyz quaternions, else ``key.0 …``."""
    if len(shape) == 0:
        return [key]
    n = int(np.prod(shape))
    parts: Sequence[str]
    if key.endswith("_pos") and n == 3:
        parts = "xyz"
    elif key.endswith("_quat") and n == 4:
        parts = "wxyz"
    else:
        parts = [str(i) for i in range(n)]
    return [f"{key}.{p}" for p in parts]


def split_names(names: list[str]) -> list[tuple[str, int | None]]:
    """Inverse of :func:`component_names` over a concatenation: (key, width) in order, width
    None for a scalar key."""
    out: list[tuple[str, int | None]] = []
    for name in names:
        key = name.rsplit(".", 1)[0] if "." in name else name
        scalar = "." not in name
        if out and out[-1][0] == key and not scalar and out[-1][1] is not None:
            out[-1] = (key, out[-1][1] + 1)
        else:
            out.append((key, None if scalar else 1))
    return out


def action_names(dim: int) -> list[str]:
    """Names of the thesis's delta action (7 per arm, 6 without grippers:
    :class:`~kinbi.ik.actions.DeltaAction`'s two layouts)."""
    from kinbi.ik.actions import DeltaAction

    grippers = DeltaAction.of_width(dim).grippers
    per = ["dx", "dy", "dz", "drx", "dry", "drz"] + (["gripper"] if grippers else [])
    return [f"{side}.{p}" for side in ("left", "right") for p in per]


POSE_NAMES = [f"{side}.{p}" for side in ("left", "right")
              for p in ("x", "y", "z", "qw", "qx", "qy", "qz", "gripper")]
"""Names of ``action.pose``: per arm the PoseTargets (position [m], wxyz quaternion,
gripper), flattened from (2, 8)."""

_ARROW = {"float64": pa.float64(), "float32": pa.float32(), "int64": pa.int64(),
          "bool": pa.bool_()}


def arrow_type(feature: dict) -> pa.DataType:
    """The column type LeRobot's reader expects: a scalar for shape [1], a fixed-size list
    for a vector."""
    value = _ARROW[feature["dtype"]]
    shape = list(feature["shape"])
    return value if shape == [1] else pa.list_(value, int(np.prod(shape)))


def frame_schema(features: dict) -> pa.Schema:
    """Schema of the data files: every non-video feature, in the order of ``features``."""
    return pa.schema([(k, arrow_type(f)) for k, f in features.items() if f["dtype"] != "video"])


def column(values: np.ndarray, feature: dict) -> pa.Array:
    """(T, ...) values as the Arrow column of ``feature``."""
    typ = arrow_type(feature)
    flat = np.ascontiguousarray(values, dtype=feature["dtype"])
    if not pa.types.is_fixed_size_list(typ):
        return pa.array(flat.reshape(len(flat)), type=typ)
    inner = pa.array(flat.reshape(-1), type=typ.value_type)
    return pa.FixedSizeListArray.from_arrays(inner, typ.list_size)


def tasks_table(prompts: list[str]) -> pa.Table:
    """``meta/tasks.parquet`` as pandas writes the frame LeRobot keeps: column task_index,
    index ``task`` (recorded in the pandas metadata, so ``pd.read_parquet`` restores it)."""
    table = pa.table({"task_index": pa.array(range(len(prompts)), type=pa.int64()),
                      "task": pa.array(prompts, type=pa.string())})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                     "numpy_type": "int64", "metadata": None},
                    {"name": "task", "field_name": "task", "pandas_type": "unicode",
                     "numpy_type": "object", "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


# ----------------------------------------------------------------- statistics
QUANTILE_BINS = 5000
"""Histogram bins of LeRobot's quantile estimate (its ``RunningQuantileStats``)."""


def _quantiles(x: np.ndarray) -> dict[str, np.ndarray]:
    """Quantiles of (N, D) samples per dimension, estimated as LeRobot estimates them: a
    histogram of :data:`QUANTILE_BINS` bins over [min, max] (padded by 1e-10), the
    quantile linearly interpolated inside the first bin where the cumulative count reaches
    q·N (the lowest edge if that is the first bin); with fewer than 2 samples, the mean.
    The histogram is never built: each sample's bin (``edges[b] <= x < edges[b + 1]``, as
    ``np.histogram`` bins) is enough."""
    n, dims = x.shape
    if n < 2:
        mean = x.mean(axis=0)
        return {k: mean for k in QUANTILE_KEYS}
    out = {k: np.empty(dims) for k in QUANTILE_KEYS}
    targets = np.array(QUANTILES) * n
    for d in range(dims):
        edges = np.linspace(x[:, d].min() - 1e-10, x[:, d].max() + 1e-10, QUANTILE_BINS + 1)
        bins = np.sort(np.clip(np.searchsorted(edges, x[:, d], side="right") - 1, 0,
                               QUANTILE_BINS - 1))
        # the first bin whose cumulative count reaches the target
        b = bins[np.clip(np.ceil(targets - 1e-12).astype(int) - 1, 0, n - 1)]
        before = np.searchsorted(bins, b, side="left")  # samples in lower bins
        inside = np.searchsorted(bins, b, side="right") - before
        value = edges[b] + (targets - before) / inside * (edges[b + 1] - edges[b])
        value[b == 0] = edges[0]
        for j, key in enumerate(QUANTILE_KEYS):
            out[key][d] = value[j]
    return out


def vector_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Statistics of one episode's (T,) or (T, n) values: per dimension, each (1,) or (n,);
    min and max keep the values' dtype (integers, booleans), as LeRobot's do; ``count``
    (1,) = T."""
    x = np.asarray(values)
    x = x.reshape(len(x), -1)
    f = x.astype(np.float64)
    out = {"min": x.min(axis=0), "max": x.max(axis=0), "mean": f.mean(axis=0),
           "std": f.std(axis=0)}
    out.update(_quantiles(f))
    out["count"] = np.array([len(x)], dtype=np.int64)
    return out


def sample_indices(length: int) -> np.ndarray:
    """The frames of an episode of ``length`` LeRobot reads for image statistics."""
    n = length if length < 100 else max(100, min(int(length ** 0.75), 10_000))
    return np.round(np.linspace(0, length - 1, n)).astype(int)


def image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Statistics of one episode's (T, H, W, 3) uint8 frames: per channel over the sampled
    frames, in [0, 1], each (3, 1, 1); ``count`` (1,) = frames sampled."""
    x = frames[sample_indices(len(frames))]
    h, w = x.shape[1:3]
    if max(h, w) >= 300:  # LeRobot's auto_downsample_height_width
        step = int(w / 150) if w > h else int(h / 150)
        x = x[:, ::step, ::step]
    pixels = x.reshape(-1, x.shape[-1]).astype(np.float64) / 255.0  # (N·H·W, 3)
    out = {"min": pixels.min(axis=0), "max": pixels.max(axis=0),
           "mean": pixels.mean(axis=0), "std": pixels.std(axis=0)}
    out.update(_quantiles(pixels))
    out = {k: v.reshape(-1, 1, 1) for k, v in out.items()}
    out["count"] = np.array([len(x)], dtype=np.int64)
    return out


def aggregate(a: dict[str, np.ndarray] | None, b: dict[str, np.ndarray]
              ) -> dict[str, np.ndarray]:
    """Statistics of the union of the samples of ``a`` and ``b`` (LeRobot's rule)."""
    if a is None:
        return b
    na, nb = a["count"][0], b["count"][0]
    n = na + nb
    mean = (a["mean"] * na + b["mean"] * nb) / n
    var = ((a["std"] ** 2 + (a["mean"] - mean) ** 2) * na
           + (b["std"] ** 2 + (b["mean"] - mean) ** 2) * nb) / n
    out = {"min": np.minimum(a["min"], b["min"]), "max": np.maximum(a["max"], b["max"]),
           "mean": mean, "std": np.sqrt(var), "count": np.array([n], dtype=np.int64)}
    for key in QUANTILE_KEYS:  # LeRobot's estimate: the count-weighted mean
        out[key] = (a[key] * na + b[key] * nb) / n
    return out


def stats_json(stats: dict[str, dict[str, np.ndarray]]) -> dict:
    """Statistics as JSON lists (``meta/stats.json``)."""
    return {k: {s: np.asarray(v).tolist() for s, v in st.items()} for k, st in stats.items()}


# ------------------------------------------------------------------ reading
def read_json(root: Path, relative: str) -> dict:
    path = root / relative
    if not path.is_file():
        raise LeRobotFormatError(f"{root}: not a LeRobot v3.0 dataset (no {relative})")
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise LeRobotFormatError(f"{path}: damaged ({exc})") from None
    if not isinstance(value, dict):
        raise LeRobotFormatError(f"{path}: damaged (a JSON {type(value).__name__}, not an "
                                 "object)")
    return value


def read_info(root: str | Path) -> dict:
    """``meta/info.json`` of a v3.0 dataset, checked: LeRobotFormatError if the directory
    is not one (another version, missing keys, a feature without dtype or shape)."""
    root = Path(root)
    if not root.is_dir():
        raise LeRobotFormatError(f"{root}: no such directory (a LeRobot dataset is a "
                                 "directory with meta/info.json)")
    info = read_json(root, INFO_PATH)
    version = info.get("codebase_version")
    if version != CODEBASE_VERSION:
        raise LeRobotFormatError(f"{root}: a LeRobot dataset of codebase_version "
                                 f"{version!r}; kinbi reads {CODEBASE_VERSION!r} (convert it "
                                 "with LeRobot's convert_dataset_v21_to_v30)")
    need = ("fps", "features", "total_episodes", "total_frames", "data_path")
    missing = [k for k in need if k not in info]
    if missing:
        raise LeRobotFormatError(f"{root / INFO_PATH}: no {', '.join(missing)}")
    features = info["features"]
    bad = [k for k, f in features.items() if not isinstance(f, dict)
           or "dtype" not in f or "shape" not in f] if isinstance(features, dict) else ["?"]
    if bad:
        raise LeRobotFormatError(f"{root / INFO_PATH}: features {', '.join(bad)} need a "
                                 "dtype and a shape")
    return info
