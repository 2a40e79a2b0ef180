"""LeRobotDataset v3.0 export and import (kinbi.data.lerobot, kinbi.data.lerobot_import),
checked against LeRobot's documented schema: info.json, parquet columns and types, values
equal to the HDF5's, LeRobot's statistics, index continuity, file rollover, videos, the
exact round trip, and the typed errors. (LeRobot's own reader: bench/lerobot_read_check.py.)
"""

import json
import shutil

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from support import offscreen_rendering_available

from kinbi.cli import main
from kinbi.data.collect import CollectConfig, collect
from kinbi.data.lerobot import export
from kinbi.data.lerobot_format import LeRobotFormatError, prompt
from kinbi.data.lerobot_import import import_lerobot
from kinbi.data.store import DatasetError
from kinbi.errors import UnknownNameError
from kinbi.outputs import OutputError

INFO_KEYS = {"codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks",
             "chunks_size", "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits",
             "data_path", "video_path", "features"}
EPISODE_KEYS = {"episode_index", "tasks", "length", "data/chunk_index", "data/file_index",
                "dataset_from_index", "dataset_to_index", "meta/episodes/chunk_index",
                "meta/episodes/file_index"}
STATS = {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Two lift demos and their export (without images)."""
    root = tmp_path_factory.mktemp("lerobot")
    collect(CollectConfig("lift", 2, root / "lift.hdf5"), progress=False)
    export(root / "lift.hdf5", root / "lr")
    return root


def _demos(path):
    """Per demo: the arrays an export writes, as the HDF5 holds them."""
    out = []
    with h5py.File(path) as f:
        for i in range(len(f["data"])):
            g = f["data"][f"demo_{i}"]
            keys = sorted(g["obs"])
            T = len(g["actions"])
            out.append({"observation.state": np.concatenate(
                            [g["obs"][k][()].reshape(T, -1) for k in keys], axis=1),
                        "action": g["actions"][()],
                        "action.pose": g["action_poses"][()].reshape(T, 16),
                        "next.reward": g["rewards"][()], "next.done": g["dones"][()] > 0,
                        "seed": int(g.attrs["seed"]), "keys": keys})
    return out


def _column(table, name):
    col = table.column(name).combine_chunks()
    if pa.types.is_fixed_size_list(col.type):
        return col.flatten().to_numpy().reshape(len(col), col.type.list_size)
    return col.to_numpy(zero_copy_only=False)


def test_info_json_follows_the_v30_schema(world):
    info = json.loads((world / "lr/meta/info.json").read_text())
    demos = _demos(world / "lift.hdf5")
    assert set(info) == INFO_KEYS and info["codebase_version"] == "v3.0" and info["fps"] == 20
    assert info["total_episodes"] == 2 and info["total_tasks"] == 1
    assert info["total_frames"] == sum(len(d["action"]) for d in demos)
    assert info["splits"] == {"train": "0:2"} and info["video_path"] is None
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert (info["chunks_size"], info["data_files_size_in_mb"]) == (1000, 100)
    f = info["features"]
    assert list(f) == ["observation.state", "action", "action.pose", "next.reward",
                       "next.done", "timestamp", "frame_index", "episode_index", "index",
                       "task_index"]
    state = f["observation.state"]
    assert state["shape"] == [29] and len(state["names"]) == 29 and state["dtype"] == "float64"
    assert state["names"][:4] == ["cup_pos.x", "cup_pos.y", "cup_pos.z", "cup_quat.w"]
    assert f["action"]["shape"] == [14] and f["action"]["names"][6] == "left.gripper"
    assert f["action.pose"]["shape"] == [16] and f["action.pose"]["names"][3] == "left.qw"
    assert f["timestamp"] == {"dtype": "float32", "shape": [1], "names": None}
    assert f["next.done"]["dtype"] == "bool" and f["index"]["dtype"] == "int64"


def test_frames_equal_the_hdf5_and_indices_are_continuous(world):
    pf = pq.ParquetFile(world / "lr/data/chunk-000/file-000.parquet")
    assert pf.num_row_groups == 1  # episodes gather into row groups of DATA_ROWS frames
    schema = pf.schema_arrow
    for key, size in (("observation.state", 29), ("action", 14), ("action.pose", 16)):
        typ = schema.field(key).type  # LeRobot's Sequence(length=N): a fixed-size list
        assert pa.types.is_fixed_size_list(typ) and typ.list_size == size
        assert typ.value_type == pa.float64()
    assert schema.field("timestamp").type == pa.float32()
    assert schema.field("next.done").type == pa.bool_()
    assert schema.field("index").type == pa.int64()
    table = pf.read()
    demos = _demos(world / "lift.hdf5")
    T = [len(d["action"]) for d in demos]
    for key in ("observation.state", "action", "action.pose", "next.reward", "next.done"):
        assert np.array_equal(_column(table, key), np.concatenate([d[key] for d in demos]))
    assert np.array_equal(_column(table, "index"), np.arange(sum(T)))
    assert np.array_equal(_column(table, "frame_index"), np.concatenate([np.arange(n) for n in T]))
    assert np.array_equal(_column(table, "episode_index"), np.repeat([0, 1], T))
    assert np.array_equal(_column(table, "timestamp"),
                          (_column(table, "frame_index") / 20).astype(np.float32))
    assert not _column(table, "task_index").any()


def test_episodes_tasks_and_stats_are_lerobots(world):
    demos = _demos(world / "lift.hdf5")
    T = [len(d["action"]) for d in demos]
    ep = pq.read_table(world / "lr/meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [r["episode_index"] for r in ep] == [0, 1]
    assert EPISODE_KEYS <= set(ep[0])
    assert [(r["dataset_from_index"], r["dataset_to_index"]) for r in ep] == [(0, T[0]),
                                                                             (T[0], sum(T))]
    assert ep[0]["tasks"] == [prompt("lift")] and ep[1]["length"] == T[1]
    for r, d in zip(ep, demos, strict=True):  # per-episode stats over the episode's frames
        x = d["action"]
        assert np.allclose(r["stats/action/mean"], x.mean(0))
        assert np.allclose(r["stats/action/std"], x.std(0))
        q = [r[f"stats/action/{k}"] for k in ("min", "q01", "q10", "q50", "q90", "q99", "max")]
        assert np.all(np.diff(np.array(q), axis=0) >= -1e-9)  # ordered within [min, max]
        assert r["stats/action/count"] == [len(x)]
        assert r["stats/frame_index/max"] == [len(x) - 1]
    stats = json.loads((world / "lr/meta/stats.json").read_text())
    info = json.loads((world / "lr/meta/info.json").read_text())
    assert set(stats) == set(info["features"])
    for key in ("observation.state", "action", "action.pose", "next.reward"):
        x = np.concatenate([d[key] for d in demos]).reshape(sum(T), -1)
        s = stats[key]
        assert set(s) == STATS and s["count"] == [sum(T)]
        assert np.array_equal(s["min"], x.min(0)) and np.array_equal(s["max"], x.max(0))
        assert np.allclose(s["mean"], x.mean(0), atol=1e-12)
        assert np.allclose(s["std"], x.std(0), atol=1e-9)
    assert stats["next.done"]["mean"] == pytest.approx([2 / sum(T)])
    # the timestamps' statistics are those of frame_index / fps in float64, as LeRobot's
    # writer takes them (the column stores float32: float32(2.8) != 2.8)
    assert stats["timestamp"]["max"] == [(max(T) - 1) / 20]
    assert stats["timestamp"]["mean"][0] == pytest.approx(
        np.concatenate([np.arange(n) / 20 for n in T]).mean(), abs=1e-15)
    tasks = pq.read_table(world / "lr/meta/tasks.parquet")
    assert tasks.column("task").to_pylist() == [prompt("lift")]
    assert tasks.column("task_index").to_pylist() == [0]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]


def test_statistics_are_those_lerobot_computes():
    """The values lerobot-dataset 0.5.0's get_feature_stats and aggregate_stats return for
    the same arrays (its 5000-bin histogram quantiles, its count-weighted aggregation)."""
    from kinbi.data.lerobot_format import aggregate, vector_stats

    x = np.array([[0., 1.], [2., 5.], [3., 2.], [7., 7.], [1.5, 0.]])
    s = vector_stats(x)
    assert np.allclose(s["std"], [2.357965224510319, 2.6076809620810595], rtol=1e-14)
    assert np.allclose(s["q50"], [1.99989999995714] * 2, rtol=1e-12)
    assert np.allclose(s["q90"], [6.99930000009998] * 2, rtol=1e-12)
    assert np.allclose(s["q01"], [-1e-10] * 2) and s["count"].tolist() == [5]
    done = vector_stats(np.array([False, False, False, False, True]))
    assert done["min"].tolist() == [False] and done["max"].tolist() == [True]
    assert np.allclose([done["mean"][0], done["std"][0], done["q99"][0]],
                       [0.2, 0.4, 0.999990000099998], rtol=1e-12)
    y = np.array([[10., -1.], [11., -2.], [12., -3.]])
    a = aggregate(s, vector_stats(y))
    assert a["count"].tolist() == [8] and np.allclose(a["mean"], [5.8125, 1.125])
    assert np.allclose(a["std"], [4.457700500257952, 3.2185982973959333], rtol=1e-14)
    assert np.allclose(a["q50"], [5.37501249997322, 0.50001249997322], rtol=1e-12)
    assert np.allclose(a["q99"], [8.8749517501, 3.9999517500999984], rtol=1e-12)


def test_import_gives_back_the_very_arrays(world, tmp_path, capsys):
    out = tmp_path / "back.hdf5"
    assert main(["dataset", "import", str(world / "lr"), "--task", "lift",
                 "--out", str(out)]) == 0
    with h5py.File(world / "lift.hdf5") as a, h5py.File(out) as b:
        assert json.loads(a["data"].attrs["env_args"]) == json.loads(b["data"].attrs["env_args"])
        assert [list(a["mask"][k]) for k in ("train", "valid")] == \
            [list(b["mask"][k]) for k in ("train", "valid")]
        for name in a["data"]:
            ga, gb = a["data"][name], b["data"][name]
            assert ga.attrs["seed"] == gb.attrs["seed"]
            for key in ("actions", "action_poses", "rewards", "dones"):
                assert gb[key].dtype == ga[key].dtype
                assert np.array_equal(ga[key][()], gb[key][()]), key
            assert sorted(ga["obs"]) == sorted(gb["obs"])
            for key in ga["obs"]:
                assert np.array_equal(ga["obs"][key][()], gb["obs"][key][()]), key
            assert "states" not in gb
    capsys.readouterr()
    assert main(["dataset", "verify", str(out)]) == 2  # no states: it says it cannot replay
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "cannot be replayed" in err
    assert main(["dataset", "info", str(out)]) == 0
    from kinbi.learn.data import WindowConfig, WindowDataset

    assert len(WindowDataset(out, WindowConfig(form="vector"))) == sum(  # trains as vector
        int(g.attrs["num_samples"]) for g in h5py.File(out)["data"].values())


def test_files_roll_over_at_the_size_limit_and_import_across_them(world, tmp_path):
    """A tiny size limit: a file per episode, a chunk per file (chunks_size 1); every
    episode row names its file, and the import reads them all back."""
    from kinbi.data.lerobot import export_lerobot

    export_lerobot(world / "lift.hdf5", tmp_path / "lr", data_file_size_mb=1e-6,
                   chunks_size=1)
    files = sorted(p.relative_to(tmp_path / "lr").as_posix()
                   for p in (tmp_path / "lr" / "data").rglob("*.parquet"))
    assert files == ["data/chunk-000/file-000.parquet", "data/chunk-001/file-000.parquet"]
    metas = sorted((tmp_path / "lr/meta/episodes").rglob("*.parquet"))
    assert len(metas) == 2  # the episodes metadata rolls over too
    rows = [r for p in metas for r in pq.read_table(p).to_pylist()]
    assert [(r["data/chunk_index"], r["data/file_index"]) for r in rows] == [(0, 0), (1, 0)]
    assert [r["meta/episodes/chunk_index"] for r in rows] == [0, 1]
    second = pq.read_table(tmp_path / "lr/data/chunk-001/file-000.parquet")
    assert second.column("index").to_pylist()[0] == rows[1]["dataset_from_index"]
    import_lerobot(tmp_path / "lr", "lift", tmp_path / "back.hdf5")
    with h5py.File(world / "lift.hdf5") as a, h5py.File(tmp_path / "back.hdf5") as b:
        for name in a["data"]:
            assert np.array_equal(a["data"][name]["actions"][()], b["data"][name]["actions"][()])


def test_images_become_videos_with_the_right_frames(world, tmp_path):
    reason = offscreen_rendering_available()
    if reason:
        pytest.skip(reason)
    import imageio.v3 as iio

    from kinbi.data.extract import extract

    images = tmp_path / "images.hdf5"
    extract(world / "lift.hdf5", images, "images", size=32)
    export(images, tmp_path / "lr", images=True)  # the frames of `extract --view images`
    info = json.loads((tmp_path / "lr/meta/info.json").read_text())
    key = "observation.images.overview"
    assert info["features"][key]["shape"] == [32, 32, 3]
    assert info["features"][key]["info"]["video.codec"] == "h264"
    assert "observation.state" not in info["features"]  # that file has images only
    video = tmp_path / "lr/videos" / key / "chunk-000/file-000.mp4"
    frames = np.stack(list(iio.imiter(video)))  # ffmpeg decodes every frame
    assert len(frames) == info["total_frames"]
    with h5py.File(images) as f:
        stored = np.concatenate([f["data"][f"demo_{i}"]["obs/overview_image"][()]
                                 for i in range(2)])
    assert np.abs(frames.astype(float) - stored).mean() < 6  # H.264 of the same frames
    ep = pq.read_table(tmp_path / "lr/meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert ep[1][f"videos/{key}/from_timestamp"] == pytest.approx(ep[0]["length"] / 20)
    assert ep[1][f"videos/{key}/to_timestamp"] == pytest.approx(info["total_frames"] / 20)
    stats = json.loads((tmp_path / "lr/meta/stats.json").read_text())[key]
    assert np.array(stats["mean"]).shape == (3, 1, 1)
    assert 0.0 <= np.min(stats["min"]) and np.max(stats["max"]) <= 1.0
    # rendered from the states when the file has no images: the same frames; a tiny size
    # limit gives a video file per episode, each episode from 0 s in its own file
    export(world / "lift.hdf5", tmp_path / "lr2", images=True, size=32,
           video_file_size_mb=1e-6)
    files = [tmp_path / "lr2/videos" / key / f"chunk-000/file-00{i}.mp4" for i in (0, 1)]
    again = np.concatenate([np.stack(list(iio.imiter(f))) for f in files])
    assert np.array_equal(again, frames)
    ep = pq.read_table(tmp_path / "lr2/meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [(r[f"videos/{key}/file_index"], r[f"videos/{key}/from_timestamp"]) for r in ep] \
        == [(0, 0.0), (1, 0.0)]
    assert not (tmp_path / "lr2/.segments").exists()


def test_every_camera_gets_its_own_video(world, tmp_path):
    """Two cameras: each its own video of every frame (closing one camera's writer must
    not remove the other's pending segments)."""
    reason = offscreen_rendering_available()
    if reason:
        pytest.skip(reason)
    import imageio.v3 as iio

    from kinbi.data.extract import extract

    images = tmp_path / "two.hdf5"
    extract(world / "lift.hdf5", images, "images", size=32)
    with h5py.File(images, "a") as f:
        for g in f["data"].values():  # a second camera: the negative of the first
            g["obs"].create_dataset("wrist_image", data=255 - g["obs/overview_image"][()])
    report = export(images, tmp_path / "lr", images=True)
    assert report.video_files == 2
    info = json.loads((tmp_path / "lr/meta/info.json").read_text())
    decoded = {}
    for cam in ("overview", "wrist"):
        key = f"observation.images.{cam}"
        assert info["features"][key]["shape"] == [32, 32, 3]
        video = tmp_path / "lr/videos" / key / "chunk-000/file-000.mp4"
        decoded[cam] = np.stack(list(iio.imiter(video))).astype(float)
        assert len(decoded[cam]) == info["total_frames"]
    assert np.abs(decoded["wrist"] - (255 - decoded["overview"])).mean() < 12
    assert not (tmp_path / "lr/.segments").exists()


def test_a_video_cut_short_by_a_full_disk_fails_the_export(world, tmp_path, monkeypatch):
    """ffmpeg finishes a file cut short on a full disk without an error (imageio-ffmpeg
    does not check its exit status): the export is refused, and nothing is left of it."""
    reason = offscreen_rendering_available()
    if reason:
        pytest.skip(reason)
    from kinbi.data import lerobot_files

    monkeypatch.setattr(lerobot_files, "disk_nearly_full", lambda directory: True)
    with pytest.raises(DatasetError, match=r"cannot write the export \(No space left on "
                                           r"device\); nothing was written"):
        export(world / "lift.hdf5", tmp_path / "lr", images=True, size=32)
    assert not (tmp_path / "lr").exists()


def test_bad_requests_are_typed_one_line_errors(world, tmp_path, capsys):
    with pytest.raises(UnknownNameError, match="export format 'rlds'; valid: lerobot"):
        export(world / "lift.hdf5", tmp_path / "x", format="rlds")
    with pytest.raises(OutputError, match="exists; pass --overwrite"):
        export(world / "lift.hdf5", world / "lr")
    with pytest.raises(LeRobotFormatError, match="no meta/info.json"):
        import_lerobot(tmp_path, "lift", tmp_path / "x.hdf5")
    bad = tmp_path / "bad"
    shutil.copytree(world / "lr", bad)
    info = json.loads((bad / "meta/info.json").read_text())
    (bad / "meta/info.json").write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    with pytest.raises(LeRobotFormatError, match="codebase_version 'v2.1'"):
        import_lerobot(bad, "lift", tmp_path / "x.hdf5")
    (bad / "meta/info.json").write_text(json.dumps(info))
    data = bad / "data/chunk-000/file-000.parquet"
    data.write_bytes(data.read_bytes()[:1000])  # a truncated parquet file
    capsys.readouterr()
    assert main(["dataset", "import", str(bad), "--task", "lift", "--out",
                 str(tmp_path / "x.hdf5")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "file-000.parquet: not a readable parquet file" in err
    data.unlink()
    with pytest.raises(LeRobotFormatError, match="data/chunk-000/file-000.parquet is missing"):
        import_lerobot(bad, "lift", tmp_path / "x.hdf5")
    assert not (tmp_path / "x.hdf5").exists() and not list(tmp_path.glob("x.hdf5*"))
    with pytest.raises(LeRobotFormatError, match="holds 'lift' data"):
        import_lerobot(world / "lr", "transport", tmp_path / "x.hdf5")


def test_overwrite_replaces_a_whole_export(world, tmp_path, capsys):
    out = tmp_path / "lr"
    assert main(["dataset", "export", str(world / "lift.hdf5"), "--format", "lerobot",
                 "--out", str(out)]) == 0
    (out / "stray.txt").write_text("from before")
    assert main(["dataset", "export", str(world / "lift.hdf5"), "--out", str(out)]) == 2
    assert (out / "stray.txt").exists()  # refused: untouched
    assert main(["dataset", "export", str(world / "lift.hdf5"), "--out", str(out),
                 "--overwrite"]) == 0
    assert not (out / "stray.txt").exists() and (out / "meta/info.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lr"]  # no temporary left


def test_a_full_disk_names_the_output_and_leaves_nothing(world, tmp_path, monkeypatch):
    from kinbi.data import lerobot_files
    from kinbi.data.store import DatasetError

    def full(self, table):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(lerobot_files.RollingParquet, "write", full)
    with pytest.raises(DatasetError, match=r"lr: cannot write the export \(No space left"):
        export(world / "lift.hdf5", tmp_path / "lr")
    assert list(tmp_path.iterdir()) == []


def test_one_writer_per_export_and_import_target(world, tmp_path):
    from kinbi.outputs import OutputBusyError, OutputLock

    out = tmp_path / "lr"
    with OutputLock(out, "export"), pytest.raises(OutputBusyError, match="another kinbi"):
        export(world / "lift.hdf5", out)
    assert not out.exists()
    target = tmp_path / "back.hdf5"
    with OutputLock(target, "import output"), pytest.raises(OutputBusyError):
        import_lerobot(world / "lr", "lift", target)
    assert not target.exists() and not list(tmp_path.glob(".back.hdf5.*.tmp"))
    assert import_lerobot(world / "lr", "lift", target).episodes == 2  # once it is free


def test_import_refuses_another_fps_and_nan(world, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(world / "lr", bad)
    info = json.loads((bad / "meta/info.json").read_text())
    for fps in (30, 0, "fast", True):
        (bad / "meta/info.json").write_text(json.dumps({**info, "fps": fps}))
        with pytest.raises(LeRobotFormatError, match=f"fps {fps!r}"):
            import_lerobot(bad, "lift", tmp_path / "x.hdf5")
    (bad / "meta/info.json").write_text(json.dumps(info))
    data = bad / "data/chunk-000/file-000.parquet"
    table = pq.read_table(data)
    actions = np.array(table["action"].to_pylist())
    actions[3, 2] = np.nan
    table = table.set_column(table.schema.get_field_index("action"), table.schema.field(
        "action"), pa.array(actions.tolist(), type=table.schema.field("action").type))
    pq.write_table(table, data)
    with pytest.raises(LeRobotFormatError, match="action holds NaN or inf"):
        import_lerobot(bad, "lift", tmp_path / "x.hdf5")
    assert not (tmp_path / "x.hdf5").exists()


def test_export_refuses_nan(world, tmp_path):
    copy = tmp_path / "nan.hdf5"
    shutil.copy(world / "lift.hdf5", copy)
    with h5py.File(copy, "r+") as f:
        f["data"]["demo_1"]["actions"][2, 0] = np.nan
    with pytest.raises(DatasetError, match="demo_1's action holds NaN or inf"):
        export(copy, tmp_path / "lr")
    assert not (tmp_path / "lr").exists()
