"""LeRobot's own reader on a `kinbi dataset export --format lerobot` directory, compared with
the HDF5 it came from: episodes, frames, features and every value.

    # once, in a separate environment (LeRobot needs Python >= 3.12 and its own torch,
    # which cannot live beside kinbi's; about 8 GB with the CUDA libraries pip brings):
    python3.12 -m venv /tmp/lerobot-venv
    /tmp/lerobot-venv/bin/pip install lerobot-dataset h5py      # or: lerobot h5py
    # then, with kinbi's own environment for the export:
    .venv/bin/kinbi dataset export data/lift.hdf5 --format lerobot --out /tmp/lift-lr
    /tmp/lerobot-venv/bin/python bench/lerobot_read_check.py data/lift.hdf5 /tmp/lift-lr
    # videos (--images) are decoded with torchcodec, which needs FFmpeg's libraries
    # (Debian: apt-get install ffmpeg); compare them with `extract --view images` frames:
    .venv/bin/kinbi dataset extract data/lift.hdf5 --out /tmp/lift-img.hdf5 --view images
    .venv/bin/kinbi dataset export data/lift.hdf5 --out /tmp/lift-lr-v --images
    /tmp/lerobot-venv/bin/python bench/lerobot_read_check.py data/lift.hdf5 /tmp/lift-lr-v \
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
of ``--images FILE``, for an export that rendered them from the states). Prints one line
per check and exits 1 if any fails; ``--json FILE`` writes them.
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
    try:
        from ledataset.datasets.lerobot_dataset import LeRobotDataset

        return LeRobotDataset, "lerobot-dataset"
    except ImportError:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        return LeRobotDataset, "lerobot"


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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("hdf5", type=Path)
    parser.add_argument("export", type=Path)
    parser.add_argument("--images", type=Path, help="an HDF5 with the obs/<camera>_image "
                        "frames (kinbi dataset extract --view images) to compare videos with")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    import torch

    LeRobotDataset, package = _reader()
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
    if args.json is not None:
        args.json.write_text(json.dumps([{"check": n, "ok": ok, "detail": d}
                                         for n, ok, d in checks], indent=2) + "\n")
    failed = [n for n, ok, _ in checks if not ok]
    print(f"{len(checks) - len(failed)} passed, {len(failed)} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
