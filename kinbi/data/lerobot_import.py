"""Import of a LeRobotDataset v3.0 export of kinbi data back into kinbi's HDF5 layout.

What comes back, exactly (float64 as exported): per episode ``actions`` from ``action``,
``action_poses`` (T, 2, 8) from ``action.pose``, ``obs/<key>`` from ``observation.state``
(split by its names: ``cup_pos.x`` … is ``obs/cup_pos``), ``rewards`` from ``next.reward``
and ``dones`` from ``next.done``; from ``meta/kinbi.json`` when the export has it, the
``env_args``, seeds and masks (without it: ``--task``/``--backend``/``--arm``, seed
:data:`UNKNOWN_SEED`, every tenth demo in ``mask/valid``). What cannot come back:
simulator states (LeRobot has no such column), so an imported file trains vector-form
policies but is not replayed (``kinbi dataset verify`` says so), and videos (lossy; not
read). Exports written by LeRobot's own writer with these features import alike.

The import streams (one episode in memory; the data files read a row group at a time) and
checks what it reads against the metadata: episode indices 0…N-1, each episode's rows
contiguous from ``dataset_from_index`` with ``frame_index`` 0…T-1, ``index`` continuous, the
totals of ``info.json``. The file is written under a temporary name and renamed at the end.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from kinbi.data import lerobot_format as fmt
from kinbi.data.lerobot_format import LeRobotFormatError
from kinbi.data.store import FORMAT, VALID_EVERY
from kinbi.errors import InvalidTargetError
from kinbi.ik.actions import DeltaAction
from kinbi.outputs import os_reason

EPISODE_COLUMNS = ("episode_index", "length", "dataset_from_index", "dataset_to_index",
                   "data/chunk_index", "data/file_index")
UNKNOWN_SEED = -1
"""The ``seed`` of a demo imported without ``meta/kinbi.json`` (LeRobot records none)."""
FRAME_COLUMNS = ("observation.state", "action", "action.pose", "next.reward", "next.done",
                 "frame_index", "episode_index", "index")


@dataclass(frozen=True)
class ImportReport:
    out: Path
    episodes: int
    frames: int


def _parquet(root: Path, relative: str) -> pq.ParquetFile:
    path = root / relative
    if not path.is_file():
        raise LeRobotFormatError(f"{root}: {relative} is missing")
    try:
        return pq.ParquetFile(path)
    except (OSError, pa.ArrowException) as exc:
        raise LeRobotFormatError(f"{path}: not a readable parquet file ({exc})") from None


def _episodes(root: Path, info: dict) -> dict[str, np.ndarray]:
    """The episodes metadata columns :data:`EPISODE_COLUMNS` of every episode, in order."""
    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise LeRobotFormatError(f"{root}: not a LeRobot v3.0 dataset (no "
                                 "meta/episodes/chunk-*/file-*.parquet)")
    parts = []
    for path in files:
        pf = _parquet(root, str(path.relative_to(root)))
        missing = [c for c in EPISODE_COLUMNS if c not in pf.schema_arrow.names]
        if missing:
            raise LeRobotFormatError(f"{path}: no column {', '.join(missing)}")
        try:
            parts.append(pf.read(columns=list(EPISODE_COLUMNS)))
        except (OSError, pa.ArrowException) as exc:
            raise LeRobotFormatError(f"{path}: damaged ({exc})") from None
    table = pa.concat_tables(parts)
    cols = {c: table.column(c).to_numpy().astype(np.int64) for c in EPISODE_COLUMNS}
    order = np.argsort(cols["episode_index"], kind="stable")
    cols = {c: v[order] for c, v in cols.items()}
    n = len(order)
    if not np.array_equal(cols["episode_index"], np.arange(n)):
        raise LeRobotFormatError(f"{root}: episode indices are not 0…{n - 1}")
    if n != info["total_episodes"]:
        raise LeRobotFormatError(f"{root}: info.json says {info['total_episodes']} episodes, "
                                 f"meta/episodes holds {n}")
    ends = np.cumsum(cols["length"])
    if not (np.array_equal(cols["dataset_from_index"], ends - cols["length"])
            and np.array_equal(cols["dataset_to_index"], ends)):
        raise LeRobotFormatError(f"{root}: episodes' dataset_from_index / dataset_to_index "
                                 "do not follow each other")
    if n and int(ends[-1]) != info["total_frames"]:
        raise LeRobotFormatError(f"{root}: info.json says {info['total_frames']} frames, the "
                                 f"episodes hold {int(ends[-1])}")
    return cols


def _check_features(root: Path, info: dict) -> list[tuple[str, int | None]]:
    """The observation layout [(key, width or None)] after checking the features are an
    export of kinbi data."""
    feats = info["features"]
    for key, dims in (("action", None), ("action.pose", 16), ("observation.state", None)):
        if key not in feats:
            raise LeRobotFormatError(f"{root}: not an export of kinbi data (no {key!r} "
                                     f"feature; has {', '.join(sorted(feats))})")
        shape = list(feats[key]["shape"])
        if len(shape) != 1 or (dims is not None and shape[0] != dims):
            raise LeRobotFormatError(f"{root}: feature {key} has shape {shape}, kinbi's is "
                                     f"[{dims or 'D'}]")
    try:
        DeltaAction.of_width(feats["action"]["shape"][0])
    except InvalidTargetError as exc:
        raise LeRobotFormatError(f"{root}: feature action: {exc}") from None
    names = feats["observation.state"].get("names")
    if not isinstance(names, list) or len(names) != feats["observation.state"]["shape"][0]:
        raise LeRobotFormatError(f"{root}: observation.state needs one name per value (such "
                                 "as cup_pos.x) to be split into kinbi's observations")
    return fmt.split_names([str(n) for n in names])


def _env_args(root: Path, task: str, backend: str, arm: str, meta: dict | None,
              layout: list[tuple[str, int | None]]) -> dict:
    import kinbi
    from kinbi.tasks import list_tasks, make_task

    if task not in list_tasks():
        from kinbi.errors import UnknownNameError

        raise UnknownNameError("task", task, list_tasks())
    if meta is not None:
        args = dict(meta.get("env_args") or {})
        if args.get("task") != task:
            raise LeRobotFormatError(f"{root}: holds {args.get('task')!r} data (meta/"
                                     f"kinbi.json), not {task!r}")
        return args
    obs = make_task(task, backend=backend, arm=arm).observe()
    have = {k: (None if v.ndim == 0 else v.size) for k, v in obs.items()}
    want = dict(layout)
    if {k: have.get(k) for k in want} != want or set(have) != set(want):
        raise LeRobotFormatError(f"{root}: observations {sorted(want)} are not those of "
                                 f"task {task!r} ({sorted(have)})")
    import mujoco

    return {"env_name": task, "type": "kinbi", "task": task, "backend": backend, "arm": arm,
            "env_kwargs": {"backend": backend, "arm": arm},
            "kinbi_version": kinbi.__version__, "mujoco_version": mujoco.__version__}


def _frames(root: Path, info: dict, episodes: dict[str, np.ndarray]):
    """Yield (episode index, columns of its frames), reading each data file once, a row
    group at a time."""
    files: list[tuple[int, int]] = []
    for c, f in zip(episodes["data/chunk_index"], episodes["data/file_index"], strict=True):
        if not files or files[-1] != (c, f):
            files.append((int(c), int(f)))
    e, pending = 0, []
    lengths = episodes["length"]
    for chunk, file in files:
        relative = info["data_path"].format(chunk_index=chunk, file_index=file)
        pf = _parquet(root, relative)
        missing = [c for c in FRAME_COLUMNS if c not in pf.schema_arrow.names]
        if missing:
            raise LeRobotFormatError(f"{root / relative}: no column {', '.join(missing)}")
        for g in range(pf.num_row_groups):
            try:
                pending.append(pf.read_row_group(g, columns=list(FRAME_COLUMNS)))
            except (OSError, pa.ArrowException) as exc:
                raise LeRobotFormatError(f"{root / relative}: damaged ({exc})") from None
            rows = sum(t.num_rows for t in pending)
            while e < len(lengths) and rows >= lengths[e]:
                table = pa.concat_tables(pending)
                yield e, table.slice(0, lengths[e])
                pending = [table.slice(lengths[e])]
                rows -= int(lengths[e])
                e += 1
    if e != len(lengths) or sum(t.num_rows for t in pending):
        raise LeRobotFormatError(f"{root}: the data files hold other frames than the "
                                 f"{len(lengths)} episodes of meta/episodes")


def _array(table: pa.Table, name: str, shape: tuple[int, ...]) -> np.ndarray:
    col = table.column(name).combine_chunks()
    if pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type):
        col = col.flatten()
    return np.asarray(col.to_numpy(zero_copy_only=False)).reshape(table.num_rows, *shape)


def _write_demo(g: h5py.Group, table: pa.Table, e: int, start: int, T: int,
                layout: list[tuple[str, int | None]], dim: int, root: Path) -> None:
    frame = _array(table, "frame_index", ())
    if not (np.array_equal(_array(table, "episode_index", ()), np.full(T, e))
            and np.array_equal(frame, np.arange(T))
            and np.array_equal(_array(table, "index", ()), start + np.arange(T))):
        raise LeRobotFormatError(f"{root}: episode {e}'s rows are not frames 0…{T - 1} at "
                                 f"index {start}… (the data files and meta/episodes disagree)")
    g.attrs["num_samples"] = T
    columns = {"action": _array(table, "action", (dim,)).astype(np.float64),
               "action.pose": _array(table, "action.pose", (2, 8)).astype(np.float64),
               "next.reward": _array(table, "next.reward", ()).astype(np.float64),
               "observation.state": _array(table, "observation.state", (-1,))
               .astype(np.float64)}
    for name, values in columns.items():
        if not np.isfinite(values).all():
            raise LeRobotFormatError(f"{root}: episode {e}'s {name} holds NaN or inf; kinbi "
                                     "imports finite data only")
    g.create_dataset("actions", data=columns["action"])
    g.create_dataset("action_poses", data=columns["action.pose"])
    g.create_dataset("rewards", data=columns["next.reward"])
    g.create_dataset("dones", data=_array(table, "next.done", ()).astype(np.uint8))
    state = columns["observation.state"]
    obs, at = g.create_group("obs"), 0
    for key, width in layout:
        n = 1 if width is None else width
        part = state[:, at:at + n]
        obs.create_dataset(key, data=part[:, 0] if width is None else part)
        at += n


def import_lerobot(root: str | Path, task: str, out: str | Path, overwrite: bool = False,
                   backend: str = "osc", arm: str = "panda") -> ImportReport:
    """Write the LeRobot v3.0 export ``root`` of kinbi ``task`` data as the kinbi dataset
    ``out`` (module doc). ``backend`` and ``arm`` go into ``env_args`` when the export has
    no ``meta/kinbi.json`` (then its observations must be the task's)."""
    from kinbi.outputs import OutputLock, check_not_input, check_output

    root, out = Path(root), Path(out)
    info = fmt.read_info(root)  # first: is it a LeRobot dataset at all
    check_not_input(out, [root], "import output")
    check_output(out, overwrite, "import output")
    fps = info["fps"]
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or fps != fmt.FPS:
        raise LeRobotFormatError(f"{root / fmt.INFO_PATH}: fps {fps!r}; kinbi's control "
                                 f"runs at {fmt.FPS} Hz and imports {fmt.FPS} fps data only "
                                 "(resample the dataset to it first)")
    layout = _check_features(root, info)
    meta = fmt.read_json(root, fmt.KINBI_PATH) if (root / fmt.KINBI_PATH).is_file() else None
    args = _env_args(root, task, backend, arm, meta, layout)
    episodes = _episodes(root, info)
    n, dim = len(episodes["length"]), int(info["features"]["action"]["shape"][0])
    seeds = (meta or {}).get("seeds") or []
    with OutputLock(out, "import output"):  # one writer per output
        return _import_locked(root, out, info, layout, args, episodes, n, dim, seeds, meta)


def _import_locked(root: Path, out: Path, info: dict, layout, args: dict, episodes, n: int,
                   dim: int, seeds: list, meta: dict | None) -> ImportReport:
    from kinbi.outputs import atomic_path

    # built in memory (HDF5's core driver), then written as plain bytes by the atomic writer:
    # a disk that fills is then an OSError of that write, never the HDF5 library failing
    # (and crashing) half-way through a file
    with h5py.File(f"{out.name}-import", "w", driver="core", backing_store=False) as f:
        data = f.create_group("data")
        for e, table in _frames(root, info, episodes):
            g = data.create_group(f"demo_{e}")
            _write_demo(g, table, e, int(episodes["dataset_from_index"][e]),
                        int(episodes["length"][e]), layout, dim, root)
            g.attrs["seed"] = int(seeds[e]) if e < len(seeds) else UNKNOWN_SEED
        total = int(episodes["length"].sum())
        data.attrs.update({"kinbi": FORMAT, "env_args": json.dumps(args, sort_keys=True),
                           "total": total, "tried": n, "failures": 0, "failed": "{}",
                           "failure_reasons": "{}",
                           "imported_from": json.dumps({"format": "lerobot",
                                                        "codebase_version":
                                                            info["codebase_version"],
                                                        "directory": str(root)})})
        names = [f"demo_{i}" for i in range(n)]
        masks = (meta or {}).get("masks") or {
            "train": [m for i, m in enumerate(names) if i % VALID_EVERY],
            "valid": [m for i, m in enumerate(names) if not i % VALID_EVERY]}
        for key, chosen in masks.items():
            f.require_group("mask").create_dataset(key, data=np.array(chosen, dtype="S"))
        f.flush()
        image = f.id.get_file_image()
    try:
        with atomic_path(out) as tmp:  # a unique temporary, through a link to its target
            tmp.write_bytes(image)
    except OSError as exc:
        raise LeRobotFormatError(f"{out}: cannot write ({os_reason(exc)}); nothing was "
                                 "written there") from None
    return ImportReport(out, n, total)
