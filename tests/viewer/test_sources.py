"""What drives the viewed episode: dataset playback, the expert, a policy; overlays follow."""

import numpy as np
import pytest

from kinbi.data.store import demo_names, reading
from kinbi.errors import ConfigError
from kinbi.viewer.app import Viewer, ViewerConfig
from kinbi.viewer.server import free_port


def _offscreen_reason() -> str | None:
    """None if MuJoCo renders offscreen here (tests/conftest.py picks OSMesa), else why not."""
    import mujoco

    try:
        with mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8):
            return None
    except Exception as exc:  # no GL backend
        return f"no offscreen OpenGL ({exc}); install libosmesa6 and set MUJOCO_GL=osmesa"


def _viewer(tmp_path, **options) -> Viewer:
    return Viewer(ViewerConfig(port=free_port(), video_dir=tmp_path / "videos",
                               teleop_out=tmp_path / "teleop.hdf5", **options))


def test_dataset_playback_scrubs_to_the_stored_states(lift2, tmp_path):
    v = _viewer(tmp_path, source="dataset", dataset=lift2, episode=1)
    try:
        with reading(lift2) as f:
            g = f["data"][demo_names(f)[1]]
            states, final = g["states"][()], g["final_state"][()]
        assert v.task == "lift" and v.seed == 1 and v.dataset.length == len(states)
        v.seek(10)
        v.publish()
        assert np.array_equal(v.env.get_state(), states[10]) and v.panel.frame.value == 10
        while v.step() is not None:
            pass
        v.publish()
        assert np.array_equal(v.env.get_state(), final)
        assert v.done and v.outcome.success and v.status == "success"
        assert v.panel.frame.value == len(states)
        assert f"lift · demo 1 of 2 (seed 1) · frame {len(states)}/{len(states)}" in \
            v.panel.banner.content
        for change, message in ((lambda: v.set_task("quad_insert"), "task is fixed"),
                                (lambda: v.set_backend("ik"), "backend it was recorded")):
            with pytest.raises(ConfigError, match=message):
                change()
        assert v.panel.task.disabled and v.panel.dataset_folder.visible
        v.advance()  # after the last demo: the first
        assert v.dataset.episode == 0 and v.seed == 0 and v.dataset.frame == 0 and not v.done
    finally:
        v.close()


def test_expert_source_shows_its_waypoints_and_ends_with_success(tmp_path):
    v = _viewer(tmp_path, task="lift")
    try:
        while v.step() is not None:
            v.publish()
        assert v.done and v.outcome.success, v.outcome
        plan = v.source.plan
        trail = v.overlays.waypoints["left"]
        assert trail.count == len(plan) > 2 and trail.axes.visible
        assert v.overlays.current["left"].visible
        assert v.status == "success" and ">success<" in v.panel.banner.content
        assert v.env.last_targets is not None and v.overlays.targets["right"].visible
        # the scene nodes were only moved, never re-created
        assert v.mirror.messages > 0 and v.updates.total == v.env.steps
        v.reset(5)
        assert v.seed == 5 and not v.done and v.env.steps == 0
    finally:
        v.close()


def test_policy_chunk_is_redrawn_at_every_prediction(lift2, tmp_path):
    from kinbi.learn.policies.base import PolicyConfig
    from kinbi.learn.train import TrainConfig, train

    out = tmp_path / "fm"
    train(TrainConfig(lift2, out, PolicyConfig(kind="fm", d_emb=32, heads=2, layers=1,
                                               inference_steps=2, pred_horizon=8,
                                               action_horizon=2),
                      epochs=1, batch_size=32, warmup_epochs=1), progress=False)
    v = _viewer(tmp_path, source="policy", checkpoint=out)
    try:
        assert v.task == "lift" and v.source.action_mode == "delta"
        for _ in range(6):
            v.step()
            v.publish()
        assert v.source.predictions == 3  # T_a = 2: a new chunk every second step
        assert v.overlays.chunks == 3
        assert v.overlays.chunk["left"].count == 8 and v.overlays.chunk["right"].axes.visible
        assert len(v.source.chunk) == 8
    finally:
        v.close()


def test_backend_and_task_switches_rebuild_the_scene(tmp_path):
    v = _viewer(tmp_path, task="lift")
    try:
        cup = "/scene/cup"
        assert cup in v.mirror.node_names
        v.set_backend("ik")
        assert v.env.tracker.backend.name == "ik" and v.env.steps == 0
        v.set_task("quad_insert")
        assert "/scene/bracket" in v.mirror.node_names and cup not in v.mirror.node_names
        assert v.server.scene.get_handle_by_name(cup) is None
        v.step()
        v.publish()
        assert v.overlays.waypoints["left"].count > 0  # the expert draws its plan
        v.set_source("teleop")
        v.publish()
        assert v.gizmos.handles["left"].visible and not v.auto_advance
        # a teleoperated source draws its targets (the gizmos) and no expert layer
        assert v.overlays.waypoints["left"].count == 0
        assert not v.overlays.waypoints["left"].axes.visible
        assert not v.overlays.current["left"].visible and v.overlays.targets["left"].visible
        assert "quad_insert · teleop · seed 0" in v.panel.banner.content
    finally:
        v.close()


def test_record_to_mp4(tmp_path):
    reason = _offscreen_reason()
    if reason:
        pytest.skip(reason)
    import imageio.v2 as imageio

    v = _viewer(tmp_path, task="lift")
    try:
        v.toggle_video()
        video = v.video
        for _ in range(5):
            v.step()
        v.toggle_video()
        path = video.close(timeout=60)
        reader = imageio.get_reader(path)
        n = sum(1 for _ in reader)
        reader.close()
        assert n == 6 and video.frames == 6 and path.suffix == ".mp4"
    finally:
        v.close()


def test_a_recording_cut_short_is_an_error_not_a_file(tmp_path, monkeypatch):
    """ffmpeg leaves a file cut short on a full disk without an error; the recorder reads
    it back, so that the viewer reports the failure and keeps no broken file."""
    reason = _offscreen_reason()
    if reason:
        pytest.skip(reason)
    import errno

    from kinbi import outputs
    from kinbi.tasks import make_task
    from kinbi.viewer.video import VideoError, VideoRecorder

    env = make_task("lift")
    env.reset(seed=0)
    good = VideoRecorder(tmp_path / "good.mp4", 64, 64)
    for _ in range(3):
        good.add(env.model, env.data)
    assert good.close(timeout=60).is_file()  # read back: 3 frames

    def full(path, frames):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(outputs, "check_mp4", full)
    cut = VideoRecorder(tmp_path / "cut.mp4", 64, 64)
    for _ in range(3):
        cut.add(env.model, env.data)
    with pytest.raises(VideoError, match=r"recording failed \(No space left on device\)"):
        cut.close(timeout=60)
    assert not (tmp_path / "cut.mp4").exists()
