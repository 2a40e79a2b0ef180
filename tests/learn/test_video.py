"""``kinbi eval --video``: the first episode as an mp4 through MuJoCo's offscreen renderer."""

import json

import numpy as np
import pytest
from support import offscreen_rendering_available

from kinbi.cli import main
from kinbi.data.collect import CollectConfig, collect
from kinbi.errors import ConfigError
from kinbi.learn.evaluate import evaluate
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.train import TrainConfig, train

TINY = dict(d_emb=32, heads=2, layers=1, inference_steps=4)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    root = tmp_path_factory.mktemp("video")
    collect(CollectConfig("lift", 2, root / "lift.hdf5"), progress=False)
    train(TrainConfig(root / "lift.hdf5", root / "fm", PolicyConfig(kind="fm", **TINY),
                      epochs=1, batch_size=32, ema_decay=0.0), progress=False)
    return root / "fm"


def _frames(path):
    import imageio.v2 as imageio

    with imageio.get_reader(path, format="FFMPEG") as reader:
        fps = reader.get_meta_data()["fps"]
        return np.stack(list(reader.iter_data())), fps


def test_eval_video_records_the_first_episode(checkpoint, tmp_path):
    reason = offscreen_rendering_available()
    if reason:
        pytest.skip(reason)
    video, report = tmp_path / "clips" / "ep.mp4", tmp_path / "r.json"
    assert main(["eval", "--checkpoint", str(checkpoint), "--episodes", "1", "--seed", "3",
                 "--video", str(video), "--video-size", "96", "64",
                 "--json", str(report)]) == 0
    r = json.loads(report.read_text())
    frames, fps = _frames(video)
    assert r["lengths"][0] >= 1 and frames.shape == (r["lengths"][0] + 1, 64, 96, 3)
    assert fps == pytest.approx(20.0)  # the 20 Hz control rate: real time
    assert frames[0].std() > 5  # a scene, not a blank frame
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).max() > 30  # arms moved
    assert r["video"] == str(video) and not list(video.parent.glob("*.part.mp4"))


def test_eval_video_with_workers_records_only_the_first_seed(checkpoint, tmp_path):
    reason = offscreen_rendering_available()
    if reason:
        pytest.skip(reason)
    video = tmp_path / "w.mp4"
    r = evaluate(checkpoint, 2, seed=5, workers=2, video=video, video_size=(64, 48))
    frames, _ = _frames(video)
    assert r["seeds"] == [5, 6] and frames.shape == (r["lengths"][0] + 1, 48, 64, 3)
    assert list(tmp_path.iterdir()) == [video]  # one file, from the worker with seed 5


def test_bad_video_requests_fail_before_any_rollout(checkpoint, tmp_path, monkeypatch):
    from kinbi.tasks.base import BimanualTask

    def no_steps(*args):
        raise AssertionError("an episode was rolled out")
    monkeypatch.setattr(BimanualTask, "step", no_steps)
    with pytest.raises(ConfigError, match="mp4"):
        evaluate(checkpoint, 1, video=tmp_path / "ep.avi")
    with pytest.raises(ConfigError, match="even"):
        evaluate(checkpoint, 1, video=tmp_path / "ep.mp4", video_size=(65, 48))
    assert not list(tmp_path.iterdir())
