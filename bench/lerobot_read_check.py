"""LeRobot's own reader on a `kinbi dataset export --format lerobot` directory, compared with
the HDF5 it came from: episodes, frames, features and every value; and LeRobot's own writer
on the same frames, compared with the export.

    # once, in a separate environment (LeRobot's torch cannot live beside kinbi's). What
    # worked on this machine (x86_64, 2026-12): lerobot-dataset 0.4.4 on Python 3.11 with
    # the torch / torchvision pair on its disk (the CUDA build: 6.3 GB in the venv):
    python3.11 -m venv /tmp/lrvenv
    /tmp/lrvenv/bin/pip install torch==2.14.1 torchvision==0.29.1 lerobot-dataset==0.4.4 \
        h5py torchcodec==0.17.0
    # videos are decoded with torchcodec, which needs FFmpeg's shared libraries (Debian 12:
    # apt-get install libavcodec59 libavformat59 libavutil57 libswscale6 libswresample4
    # libavdevice59 libavfilter8). lerobot-dataset 0.5.0 needs Python >= 3.12, numpy < 2.3
    # and torchvision < 0.26 (torch <= 2.10); it also ran with torch 2.14.1 (PyPI's cp312
    # wheel) and torchvision 0.29.1, beyond that pin.
    # then, with kinbi's own environment for the export:
    .venv/bin/kinbi dataset export data/lift.hdf5 --format lerobot --out /tmp/lift-lr
    /tmp/lrvenv/bin/python bench/lerobot_read_check.py data/lift.hdf5 /tmp/lift-lr
    # with videos rendered from the states, compare them with `extract --view images`:
    .venv/bin/kinbi dataset extract data/lift.hdf5 --out /tmp/lift-img.hdf5 --view images
    .venv/bin/kinbi dataset export data/lift.hdf5 --out /tmp/lift-lr-v --images
    /tmp/lrvenv/bin/python bench/lerobot_read_check.py data/lift.hdf5 /tmp/lift-lr-v \
        --images /tmp/lift-img.hdf5

The script imports no kinbi (it runs in LeRobot's environment) and reads the HDF5 with
h5py. It loads ``LeRobotDataset(repo_id, root=DIR)`` (from the standalone
``lerobot-dataset`` package, module ``ledataset``, or from ``lerobot``) and checks: the
episode count, frame count, fps and per-episode lengths and index ranges; the features and
their shapes; for every frame ``observation.state``, ``action``, ``action.pose``,
``next.reward``, ``next.done`` as LeRobot hands them out (float32 tensors: equal to the
HDF5's float64 values rounded to float32) and as stored (the Arrow columns: equal to the
HDF5's float64 values bit for bit); the task string; a ``delta_timestamps`` query of an
action chunk with its padding at the episode's end; a DataLoader batch; and for video
features the decoded frames (C, H, W) against the HDF5's ``obs/<camera>_image`` (or those
of ``--images FILE``, for an export that rendered them from the states); the statistics
against LeRobot's ``compute_episode_stats`` / ``aggregate_stats`` (images but their std,
which lerobot-dataset <= 0.5.0 computes as 0: uint8 squares overflow); and, for an export
without videos, LeRobot's writer's directory for the same frames: info.json, column names
and types, tasks, statistics. Prints one line per check and exits 1 if any fails;
``--json FILE`` writes them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import h5py
import numpy as np


def _reader():
    """(LeRobotDataset, its compute_stats module, the package's name)."""
    try:
        from ledataset.datasets import compute_stats
        from ledataset.datasets.lerobot_dataset import LeRobotDataset

        return LeRobotDataset, compute_stats, "lerobot-dataset"
    except ImportError:
        from lerobot.datasets import compute_stats
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        return LeRobotDataset, compute_stats, "lerobot"


def _lerobot_stats(root: Path, features: dict, fps: int, demos: list[dict], compute_stats
                   ) -> dict[tuple[str, str], tuple[float, float]]:
    """The statistics LeRobot's own writer computes for these episodes (its
    ``compute_episode_stats`` on the stored columns, images from PNG files as its writer
    keeps them, then ``aggregate_stats`` episode by episode as its writer does) against the
    export's ``stats/<feature>/<stat>`` episode columns and ``meta/stats.json``:
    (feature, stat) -> (largest absolute difference over the episodes, in stats.json)."""
    import tempfile
    from functools import reduce

    import pyarrow as pa
    import pyarrow.parquet as pq
    from PIL import Image

    rows = [r for p in sorted((root / "meta/episodes").glob("chunk-*/file-*.parquet"))
            for r in pq.read_table(p).to_pylist()]
    table = pa.concat_tables([pq.read_table(p) for p in
                              sorted((root / "data").glob("chunk-*/file-*.parquet"))])
    feats = {k: {**f, "shape": tuple(f["shape"])} for k, f in features.items()}
    diff: dict[tuple[str, str], list[float]] = {}

    def compare(key, name, stored, value, at):
        stored = np.asarray(stored, dtype=float)
        d = float(np.max(np.abs(stored - np.asarray(value, dtype=float).reshape(stored.shape))))
        slot = diff.setdefault((key, name), [0.0, 0.0])
        slot[at] = max(slot[at], d)

    per_episode = []
    with tempfile.TemporaryDirectory() as tmp:
        for row, d in zip(rows, demos, strict=True):
            lo, hi = row["dataset_from_index"], row["dataset_to_index"]
            data = {}
            for key, f in feats.items():
                if f["dtype"] == "video":
                    paths = []
                    for t, frame in enumerate(d[key]):
                        path = Path(tmp) / f"{key}-{row['episode_index']}-{t}.png"
                        Image.fromarray(frame).save(path)
                        paths.append(str(path))
                    data[key] = paths
                    continue
                col = table.column(key).slice(lo, hi - lo).combine_chunks()
                if pa.types.is_fixed_size_list(col.type):
                    data[key] = col.flatten().to_numpy().reshape(hi - lo, -1)
                else:
                    data[key] = col.to_numpy(zero_copy_only=False)
            # LeRobot's writer: statistics of the float64 frame_index / fps, stored float32
            data["timestamp"] = data["frame_index"] / fps
            stats = compute_stats.compute_episode_stats(data, feats)
            per_episode.append(stats)
            for key, st in stats.items():
                for name, value in st.items():
                    compare(key, name, row[f"stats/{key}/{name}"], value, 0)
    total = reduce(lambda a, b: compute_stats.aggregate_stats([a, b]), per_episode)
    stored = json.loads((root / "meta/stats.json").read_text())
    for key, st in total.items():
        for name, value in st.items():
            compare(key, name, stored[key][name], value, 1)
    return {k: (v[0], v[1]) for k, v in diff.items()}


def _demos(path: Path) -> list[dict[str, np.ndarray]]:
    out = []
    with h5py.File(path, "r") as f:
        names = sorted(f["data"], key=lambda n: int(n.split("_")[1]))
        for name in names:
            g = f["data"][name]
            T = len(g["actions"])
            low = sorted(k for k in g["obs"] if g["obs"][k].dtype.kind == "f")
            d = {"action": g["actions"][()], "action.pose": g["action_poses"][()].reshape(T, 16),
                 "next.reward": g["rewards"][()], "next.done": g["dones"][()] > 0}
            if low:
                d["observation.state"] = np.concatenate([g["obs"][k][()].reshape(T, -1)
                                                         for k in low], axis=1)
            for k in g["obs"]:
                if g["obs"][k].dtype == np.uint8:
                    d[f"observation.images.{k[:-len('_image')]}"] = g["obs"][k][()]
            out.append(d)
    return out


def _lerobot_writes(root: Path, LeRobotDataset, demos: list[dict], out: Path) -> dict:
    """Write the same frames with LeRobot's own writer (``LeRobotDataset.create``,
    ``add_frame``, ``save_episode``, ``finalize``; vector features only, no videos) into
    ``out`` and compare it with the export ``root``: info.json, the data and episodes
    files' column names and Arrow types, tasks.parquet, stats.json and the per-episode
    statistics. Returns {what: (equal, detail)}."""
    import pyarrow.parquet as pq

    info = json.loads((root / "meta/info.json").read_text())
    vectors = {k: f for k, f in info["features"].items() if f["dtype"] != "video"
               and k not in ("timestamp", "frame_index", "episode_index", "index",
                             "task_index")}
    task = pq.read_table(root / "meta/tasks.parquet").column("task")[0].as_py()
    ds = LeRobotDataset.create("kinbi/writer", fps=info["fps"], root=out,
                               robot_type=info["robot_type"], use_videos=False,
                               features={k: {**f, "shape": tuple(f["shape"])}
                                         for k, f in vectors.items()})
    for d in demos:
        for t in range(len(d["action"])):
            frame = {k: np.asarray(d[k][t], dtype=vectors[k]["dtype"]).reshape(
                vectors[k]["shape"]) for k in vectors}
            ds.add_frame({**frame, "task": task})
        ds.save_episode()
    ds.finalize()
    mine = json.loads((out / "meta/info.json").read_text())
    ours = {k: v for k, v in info.items() if k != "video_path"}
    theirs = {k: v for k, v in mine.items() if k != "video_path"}
    ours["features"] = {k: v for k, v in ours["features"].items() if v["dtype"] != "video"}
    result = {"info.json": (ours == theirs, ", ".join(
        sorted(k for k in set(ours) | set(theirs) if ours.get(k) != theirs.get(k))) or "equal")}

    def schema(path: Path, drop_video: bool) -> dict:
        fields = {f.name: str(f.type) for f in pq.read_schema(path)}
        return {k: v for k, v in fields.items()
                if not (drop_video and (k.startswith("videos/") or "images" in k))}

    for name, rel in (("data", "data/chunk-000/file-000.parquet"),
                      ("episodes", "meta/episodes/chunk-000/file-000.parquet")):
        a, b = schema(root / rel, True), schema(out / rel, True)
        diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        result[f"{name} columns and types"] = (not diff, ", ".join(
            f"{k}: {a.get(k)} vs {b.get(k)}" for k in diff[:4]) or f"{len(a)} columns")
    ta = pq.read_table(root / "meta/tasks.parquet").to_pandas()
    tb = pq.read_table(out / "meta/tasks.parquet").to_pandas()
    result["tasks.parquet"] = (  # the index is named "task" from lerobot-dataset 0.5.0 on
        list(ta.index) == list(tb.index) and list(ta["task_index"]) == list(tb["task_index"]),
        f"index {list(tb.index)}, named {ta.index.name!r} here, {tb.index.name!r} there")
    sa = json.loads((root / "meta/stats.json").read_text())
    sb = json.loads((out / "meta/stats.json").read_text())
    worst, where = 0.0, ""
    for key in sb:
        for stat in sb[key]:
            d = float(np.max(np.abs(np.asarray(sa[key][stat], float)
                                    - np.asarray(sb[key][stat], float))))
            if d > worst:
                worst, where = d, f"{key}/{stat}"
    result["stats.json"] = (set(sa) >= set(sb) and worst < 1e-9,
                            f"largest difference {worst:.2g} ({where or '-'})")
    ea = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    eb = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    worst, where, same = 0.0, "", True
    for ra, rb in zip(ea, eb, strict=True):
        for k, v in rb.items():
            if k.startswith("stats/"):
                d = float(np.max(np.abs(np.asarray(ra[k], float) - np.asarray(v, float))))
                if d > worst:
                    worst, where = d, k
            elif ra[k] != v:
                same = False
                where = k
    result["episodes rows"] = (same and worst < 1e-9, f"statistics: largest difference "
                               f"{worst:.2g} ({where or '-'})")
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("hdf5", type=Path)
    parser.add_argument("export", type=Path)
    parser.add_argument("--images", type=Path, help="an HDF5 with the obs/<camera>_image "
                        "frames (kinbi dataset extract --view images) to compare videos with")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    import torch

    LeRobotDataset, compute_stats, package = _reader()
    from importlib.metadata import version

    checks: list[tuple[str, bool, str]] = []

    def check(name: str, ok: bool, detail: str = "") -> None:
        checks.append((name, bool(ok), detail))
        print(f"{'ok  ' if ok else 'FAIL'} {name}" + (f": {detail}" if detail else ""))

    start = time.perf_counter()
    ds = LeRobotDataset("kinbi/export", root=args.export)
    check("LeRobotDataset loads", True, f"{package} {version(package)}, torch "
          f"{torch.__version__}, {time.perf_counter() - start:.1f} s")
    demos = _demos(args.hdf5)
    if args.images is not None:  # the frames the export rendered from the states
        for d, extra in zip(demos, _demos(args.images), strict=True):
            d.update({k: v for k, v in extra.items()
                      if k.startswith("observation.images.") and k in ds.features})
    lengths = [len(d["action"]) for d in demos]
    check("episodes", ds.num_episodes == len(demos), f"{ds.num_episodes} vs {len(demos)}")
    check("frames", len(ds) == sum(lengths), f"{len(ds)} vs {sum(lengths)}")
    check("fps", ds.fps == 20, str(ds.fps))
    ep = ds.meta.episodes
    ends = np.cumsum(lengths)
    check("episode lengths and index ranges",
          list(ep["length"]) == lengths and list(ep["dataset_to_index"]) == ends.tolist()
          and list(ep["dataset_from_index"]) == (ends - lengths).tolist())
    keys = [k for k in demos[0] if k in ds.features]
    def fits(key: str) -> bool:  # the feature's shape is a step's shape (scalars: [1])
        shape, per_step = list(ds.features[key]["shape"]), demos[0][key].shape[1:]
        if ds.features[key]["dtype"] == "video":
            return shape == list(per_step)
        return int(np.prod(shape)) == int(np.prod(per_step))

    check("features", set(keys) == set(demos[0]) and all(fits(k) for k in keys),
          ", ".join(f"{k} {list(ds.features[k]['shape'])}" for k in ds.features))
    vectors = [k for k in keys if ds.features[k]["dtype"] != "video"]
    videos = [k for k in keys if ds.features[k]["dtype"] == "video"]
    table = ds.hf_dataset.data  # the stored Arrow columns
    for key in vectors:
        stored = np.concatenate([d[key].reshape(len(d[key]), -1) for d in demos])
        col = table.column(key).combine_chunks()
        raw = col.flatten().to_numpy() if hasattr(col, "flatten") else \
            col.to_numpy(zero_copy_only=False)
        check(f"{key} stored bit for bit", np.array_equal(raw.reshape(stored.shape), stored))
    worst = {k: 0.0 for k in vectors}
    video_err = {k: 0.0 for k in videos}
    frame = 0
    for e, d in enumerate(demos):
        for t in range(lengths[e]):
            item = ds[frame]
            if item["episode_index"].item() != e or item["frame_index"].item() != t \
                    or item["index"].item() != frame:
                check(f"frame {frame} indices", False)
            for key in vectors:
                want = np.asarray(d[key][t], dtype=np.float32 if d[key].dtype != bool
                                  else bool).reshape(-1)
                got = item[key].numpy().reshape(-1)
                worst[key] = max(worst[key], float(np.max(np.abs(got.astype(float)
                                                                  - want.astype(float)))))
            for key in videos:
                img = item[key]  # (C, H, W) float in [0, 1]
                video_err[key] = max(video_err[key], float(np.mean(np.abs(
                    img.permute(1, 2, 0).numpy() * 255 - d[key][t].astype(np.float32)))))
            frame += 1
    for key in vectors:
        check(f"{key} per frame (float32)", worst[key] == 0.0, f"largest difference "
              f"{worst[key]:.3g}")
    for key in videos:
        check(f"{key} decoded frames", video_err[key] < 8.0,
              f"largest mean |difference| {video_err[key]:.2f} / 255 (H.264)")
    check("task string", isinstance(ds[0]["task"], str) and len(ds[0]["task"]) > 10,
          repr(ds[0]["task"]))
    horizon = 16
    chunked = LeRobotDataset("kinbi/export", root=args.export,
                             delta_timestamps={"action": [i / 20 for i in range(horizon)]})
    last = lengths[0] - 3
    item = chunked[last]
    pad = item["action_is_pad"].numpy()
    check("delta_timestamps action chunk", tuple(item["action"].shape) ==
          (horizon, demos[0]["action"].shape[1]) and pad.tolist() == [False] * 3 + [True] *
          (horizon - 3) and np.array_equal(item["action"][:3].numpy(),
                                           demos[0]["action"][last:].astype(np.float32)))
    loader = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=True)
    batch = next(iter(loader))
    check("DataLoader batch", tuple(batch["action"].shape) == (8, demos[0]["action"].shape[1]))
    check("stats", all(k in ds.meta.stats for k in keys), ", ".join(
        sorted(ds.meta.stats["action"])))
    diff = _lerobot_stats(args.export, ds.meta.features, ds.fps, demos, compute_stats)
    for key in ds.features:
        if key not in ds.meta.stats:
            continue
        worst = {name: max(d) for (k, name), d in diff.items() if k == key}
        if ds.features[key]["dtype"] == "video":  # std: LeRobot's uint8 overflow (module doc)
            check(f"{key} statistics but std equal LeRobot's",
                  max(v for n, v in worst.items() if n != "std") < 1e-9,
                  f"largest difference {max(v for n, v in worst.items() if n != 'std'):.2g}; "
                  f"std differs by up to {worst['std']:.3g}")
        else:
            check(f"{key} statistics equal LeRobot's", max(worst.values()) < 1e-9,
                  f"largest difference {max(worst.values()):.2g}")
    if not videos:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            for what, (ok, detail) in _lerobot_writes(args.export, LeRobotDataset, demos,
                                                      Path(tmp) / "lerobot").items():
                check(f"LeRobot's own writer, same frames: {what}", ok, detail)
    if args.json is not None:
        args.json.write_text(json.dumps([{"check": n, "ok": ok, "detail": d}
                                         for n, ok, d in checks], indent=2) + "\n")
    failed = [n for n, ok, _ in checks if not ok]
    print(f"{len(checks) - len(failed)} passed, {len(failed)} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
