"""Observations in each TCP's frame (``obs_frames="tcp"``): the derived keys are the poses
Pinocchio gives, unchanged by a rigid motion of the whole scene, and a DP trained on them
records them and acts on plain observation dicts as the evaluator does."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

from kinbi.errors import ConfigError, UnknownNameError
from kinbi.learn import load_policy
from kinbi.learn.checkpoint import CheckpointError
from kinbi.learn.data import WindowConfig, WindowDataset
from kinbi.learn.evaluate import evaluate
from kinbi.learn.forms import observation_vector, quat_to_rot6d
from kinbi.learn.obs_frames import base_keys, derived_value, tcp_frame_keys, with_frames
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.policies.config import SHARED_FIELDS, config_from_name
from kinbi.learn.train import TrainConfig, train
from kinbi.tasks import make_task

HORIZON = 9
LIFT_KEYS = ("cup_pos", "cup_quat", "handle_left_pos", "handle_right_pos", "left_gripper",
             "left_pos", "left_quat", "right_gripper", "right_pos", "right_quat")


def _se3(pos, quat=None) -> pin.SE3:
    """The pose of a wxyz quaternion and a position (identity rotation without one)."""
    if quat is None:
        return pin.SE3(np.eye(3), np.asarray(pos, dtype=float))
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(), np.asarray(pos, dtype=float))


def _wxyz(rotation: np.ndarray) -> np.ndarray:
    x, y, z, w = pin.Quaternion(rotation).coeffs()
    return np.array([w, x, y, z])


def _lift_observation(steps: int = 12) -> dict[str, np.ndarray]:
    """A lift observation after a few random delta actions (TCPs turned off the home pose)."""
    env = make_task("lift")
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(steps):
        obs, *_ = env.step(rng.uniform(-1, 1, env.action_dim))
    env.close()
    return obs


def test_the_derived_keys_of_a_lift_observation():
    keys = tcp_frame_keys(LIFT_KEYS)
    objects = ("cup_pos", "cup_quat", "handle_left_pos", "handle_right_pos")
    assert keys == (*(f"{k}@left" for k in objects), "right_pos@left", "right_quat@left",
                    *(f"{k}@right" for k in objects), "left_pos@right", "left_quat@right")
    assert with_frames(LIFT_KEYS, "world") == LIFT_KEYS
    assert with_frames(LIFT_KEYS, "tcp") == LIFT_KEYS + keys
    assert base_keys(with_frames(LIFT_KEYS, "tcp")) == LIFT_KEYS
    assert base_keys(["cup_quat@right"]) == ("cup_quat", "right_quat")
    assert tcp_frame_keys(("cup_pos", "left_pos", "left_quat")) == ()  # no right TCP
    with pytest.raises(KeyError, match="X_pos@side"):
        derived_value(_lift_observation(0), "cup_pos@middle", 1)


def test_derived_values_are_pinocchios_poses_in_each_tcp_frame():
    """p_rel, R_rel of (R_tcp, p_tcp)⁻¹ ∘ (R, p), by pin.SE3, on a real env observation."""
    obs = _lift_observation()
    for side in ("left", "right"):
        tcp = _se3(obs[f"{side}_pos"], obs[f"{side}_quat"])
        assert not np.allclose(tcp.rotation, np.eye(3), atol=1e-2)  # a real rotation
        other = "right" if side == "left" else "left"
        for name, quat in (("cup", "cup_quat"), ("handle_left", None), ("handle_right", None),
                           (other, f"{other}_quat")):
            rel = tcp.inverse() * _se3(obs[f"{name}_pos"], None if quat is None else obs[quat])
            pos = observation_vector(obs, [f"{name}_pos@{side}"], 1)[0]
            np.testing.assert_allclose(pos, rel.translation, atol=1e-12)
            if quat is not None:
                code = observation_vector(obs, [f"{quat}@{side}"], 1)[0]
                np.testing.assert_allclose(code, quat_to_rot6d(_wxyz(rel.rotation)),
                                           atol=1e-12)
                np.testing.assert_allclose(code, rel.rotation[:, :2].T.reshape(6), atol=1e-12)


def test_a_rigid_motion_of_the_scene_leaves_the_tcp_frame_features_unchanged():
    obs = _lift_observation()
    motion = pin.SE3(pin.exp3(np.array([0.3, -1.1, 2.0])), np.array([0.4, -0.7, 0.25]))
    moved = dict(obs)
    for key in obs:
        if key.endswith("_pos"):
            quat = obs.get(key[:-4] + "_quat")
            pose = motion * _se3(obs[key], quat)
            moved[key] = pose.translation
            if quat is not None:
                moved[key[:-4] + "_quat"] = _wxyz(pose.rotation)
    derived = tcp_frame_keys(LIFT_KEYS)
    np.testing.assert_allclose(observation_vector(moved, derived, 1),
                               observation_vector(obs, derived, 1), atol=1e-12)
    world = observation_vector(moved, LIFT_KEYS, 1) - observation_vector(obs, LIFT_KEYS, 1)
    assert np.abs(world).max() > 0.1  # the world-frame keys do move


def test_the_option_is_dp_and_fms_and_keys_nothing_at_its_default():
    before = ("kind", "obs_horizon", "pred_horizon", "action_horizon", "d_emb", "heads",
              "layers", "dropout", "train_steps", "inference_steps", "ipa", "noise")
    for kind in ("dp", "fm", "actionflow", "noipa"):
        config = PolicyConfig(kind=kind)
        assert tuple(config.to_dict()) == before  # policy.json, train_state.json as before
        assert "obs_frames" not in config.model_fields()
    assert set(PolicyConfig(kind="dp").model_fields()) == set(SHARED_FIELDS)
    tcp = PolicyConfig(kind="dp", obs_frames="tcp")
    assert tcp.model_fields()["obs_frames"] == "tcp"
    assert PolicyConfig.from_dict(tcp.to_dict()) == tcp
    assert PolicyConfig.from_dict(PolicyConfig().to_dict()).obs_frames == "world"
    assert config_from_name("fm[obs_frames=tcp]") == PolicyConfig(kind="fm", obs_frames="tcp")
    assert "obs_frames" not in TrainConfig("d.hdf5", "o", PolicyConfig()).to_json()["policy"]
    with pytest.raises(UnknownNameError, match="observation frames 'body'; valid: tcp, world"):
        PolicyConfig(kind="dp", obs_frames="body")
    for kind in ("actionflow", "noipa"):
        with pytest.raises(ConfigError, match=f"option of dp, fm; the {kind} policy"):
            PolicyConfig(kind=kind, obs_frames="tcp")
    with pytest.raises(UnknownNameError, match="observation frames"):
        WindowConfig(obs_frames="tcps")


def test_an_unknown_value_on_the_command_line_is_one_line(lift2, tmp_path):
    done = subprocess.run([sys.executable, "-m", "kinbi.cli", "train", "--dataset", str(lift2),
                           "--out", str(tmp_path / "x"), "--policy", "dp", "--obs-frames",
                           "body"], capture_output=True, text=True, timeout=300)
    assert done.returncode != 0
    assert done.stderr.strip().splitlines() == [
        "kinbi: error: unknown observation frames 'body'; valid: tcp, world"]
    assert not (tmp_path / "x").exists()


def test_the_tcp_frame_statistics_are_kept_beside_the_world_frames(lift2, tmp_path):
    path = tmp_path / "lift.hdf5"
    shutil.copy(lift2, path)
    world = WindowDataset(path, WindowConfig(form="vector"))
    sidecar = tmp_path / "lift.hdf5.norm-2-vector.json"
    written = sidecar.read_text()
    tcp = WindowDataset(path, WindowConfig(form="vector", obs_frames="tcp"))
    assert sidecar.read_text() == written  # not replaced by the other layout's
    stats = json.loads((tmp_path / "lift.hdf5.norm-2-vector-tcp.json").read_text())["stats"]
    assert len(stats["lo"]["obs"]) == tcp.episodes[0]["obs"].shape[1] == 35 + 48
    assert tcp.obs_keys == with_frames(LIFT_KEYS, "tcp") and world.obs_keys == LIFT_KEYS
    for w, t in zip(world.episodes, tcp.episodes, strict=True):  # world columns first
        np.testing.assert_array_equal(t["obs"][:, :35], w["obs"])
        np.testing.assert_array_equal(t["action"], w["action"])


@pytest.fixture(scope="module")
def tcp_checkpoint(lift2, tmp_path_factory):
    """A tiny DP on two lift demos with obs_frames='tcp', T_a = 2."""
    out = tmp_path_factory.mktemp("obs_frames") / "dp-tcp"
    config = PolicyConfig(kind="dp", d_emb=16, heads=2, layers=1, inference_steps=3,
                          action_horizon=2, obs_frames="tcp")
    train(TrainConfig(lift2, out, config, epochs=1, batch_size=32, ema_decay=0.0),
          progress=False)
    return out


def test_a_tcp_frame_policy_records_its_keys_and_acts_on_plain_observations(tcp_checkpoint):
    meta = json.loads((tcp_checkpoint / "policy.json").read_text())
    assert meta["config"]["obs_frames"] == "tcp"
    assert tuple(meta["obs_keys"]) == with_frames(LIFT_KEYS, "tcp")
    assert meta["sizes"]["obs_dim"] == 35 + 48
    ref = evaluate(tcp_checkpoint, 2, seed=5, batch=1, horizon=HORIZON)
    policy = load_policy(tcp_checkpoint)
    env = make_task("lift", action_mode="delta", horizon=HORIZON)
    for seed, want, length in zip((5, 6), ref["actions_sha256"], ref["lengths"], strict=True):
        digest, steps = hashlib.sha256(), 0
        obs, _ = env.reset(seed=seed)
        policy.reset(seed=seed)
        done = False
        while not done:
            action = policy.select_action(obs)  # the env's keys only
            digest.update(np.ascontiguousarray(action, dtype=np.float64).tobytes())
            obs, _, terminated, truncated, _ = env.step(action)
            steps, done = steps + 1, terminated or truncated
        assert (digest.hexdigest(), steps) == (want, length)


def test_a_tcp_frame_policy_checks_the_base_keys(tcp_checkpoint):
    from kinbi.learn.policy_api import InvalidObservationError

    policy = load_policy(tcp_checkpoint)
    obs, _ = make_task("lift").reset(seed=0)
    with pytest.raises(CheckpointError, match="lacks: left_quat$"):
        policy.select_action({k: v for k, v in obs.items() if k != "left_quat"})
    with pytest.raises(InvalidObservationError, match="'right_quat' holds NaN"):
        policy.select_action(dict(obs, right_quat=np.array([np.nan, 0.0, 0.0, 1.0])))
    with pytest.raises(InvalidObservationError, match=r"'left_quat' has shape \(3,\)"):
        policy.select_action(dict(obs, left_quat=np.zeros(3)))
    assert np.isfinite(policy.select_action(obs)).all()
