"""Training windows: shapes, edge padding, first-K selection, normalisation, pose form."""

import json

import h5py
import numpy as np
import pinocchio as pin
import pytest
import torch

from kinbi.data.collect import CollectConfig, collect
from kinbi.data.extract import extract, pose_view
from kinbi.data.replay import env_for
from kinbi.data.store import DatasetError
from kinbi.errors import ConfigError, UnknownNameError
from kinbi.learn.data import Normalizer, WindowConfig, WindowDataset
from kinbi.learn.forms import quat_to_rot6d


@pytest.fixture(scope="module")
def lift3(tmp_path_factory):
    path = tmp_path_factory.mktemp("windows") / "lift.hdf5"
    collect(CollectConfig("lift", 3, path), progress=False)
    return path


def _rot6d_by_pinocchio(quats: np.ndarray) -> np.ndarray:
    """(T, 4) wxyz -> (T, 6): the first two columns of Pinocchio's rotation matrix."""
    out = []
    for w, x, y, z in quats:
        R = pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()
        out.append(np.concatenate([R[:, 0], R[:, 1]]))
    return np.array(out)


def test_rot6d_is_sign_free_continuous_and_matches_pinocchio():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    code = quat_to_rot6d(q)
    assert np.allclose(code, _rot6d_by_pinocchio(q), atol=1e-12)
    assert np.array_equal(code, quat_to_rot6d(-q))
    # a TCP pointing down: a w >= 0 quaternion flips sign when w crosses 0, the code does not
    before = pin.Quaternion(pin.utils.rpyToMatrix(np.pi - 1e-3, 0.0, 0.4))
    after = pin.Quaternion(pin.utils.rpyToMatrix(np.pi + 1e-3, 0.0, 0.4))
    qa = np.array([before.w, before.x, before.y, before.z])
    qb = np.array([after.w, after.x, after.y, after.z])
    qa, qb = qa * np.sign(qa[0]), qb * np.sign(qb[0])  # kinbi's w >= 0 convention
    assert np.abs(qa - qb).max() > 1.0
    assert np.abs(quat_to_rot6d(qa) - quat_to_rot6d(qb)).max() < 3e-3


def test_vector_windows_have_edge_padding_at_both_ends(lift3):
    ds = WindowDataset(lift3, WindowConfig(obs_horizon=4, pred_horizon=8))
    with h5py.File(lift3) as f:
        demo = f["data/demo_0"]
        T = int(demo.attrs["num_samples"])
        keys = sorted(demo["obs"])
        obs = np.concatenate([_rot6d_by_pinocchio(demo["obs"][k][()]) if k.endswith("_quat")
                              else demo["obs"][k][()].reshape(T, -1) for k in keys], axis=1)
        actions = demo["actions"][()]
        lengths = [int(f[f"data/demo_{i}"].attrs["num_samples"]) for i in range(3)]
    assert len(ds) == sum(lengths)
    first = ds[0]
    assert first["obs"].shape == (4, obs.shape[1]) and first["action"].shape == (8, 14)
    assert first["obs"].dtype == torch.float32
    assert np.allclose(first["obs"].numpy(), np.repeat(obs[:1], 4, axis=0), atol=1e-6)
    assert np.allclose(first["action"].numpy(), actions[:8], atol=1e-6)
    middle = ds[5]
    assert np.allclose(middle["obs"].numpy(), obs[2:6], atol=1e-6)
    last = ds[T - 1]  # the demo's last step: actions padded with the last one
    assert np.allclose(last["action"].numpy(), np.repeat(actions[-1:], 8, axis=0), atol=1e-6)
    assert np.allclose(last["obs"].numpy(), obs[T - 4:T], atol=1e-6)
    assert np.allclose(ds[T]["obs"].numpy()[0], ds[T]["obs"].numpy()[3])  # next demo starts


def test_first_k_demos_and_a_batch_from_a_dataloader(lift3):
    ds = WindowDataset(lift3, WindowConfig(demos=2))
    assert ds.demo_names == ["demo_0", "demo_1"]
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=16, shuffle=True)))
    assert batch["obs"].shape[:2] == (16, 4) and batch["action"].shape == (16, 8, 14)
    with pytest.raises(DatasetError, match="fewer than the 5"):
        WindowDataset(lift3, WindowConfig(demos=5))
    with pytest.raises(ConfigError):
        WindowConfig(pred_horizon=0)
    with pytest.raises(UnknownNameError):
        WindowConfig(form="image")
    with pytest.raises(DatasetError, match="no observation 'cup_colour'"):
        WindowDataset(lift3, WindowConfig(obs_keys=("cup_colour",)))


def test_normalizer_maps_the_data_range_to_unit_and_is_stored_once(lift3):
    ds = WindowDataset(lift3, WindowConfig(demos=3))
    sidecar = lift3.with_name(lift3.name + ".norm-3-vector.json")
    assert sidecar.is_file()
    stamp = json.loads(sidecar.read_text())["stamp"]
    assert stamp["demos"] == ["demo_0", "demo_1", "demo_2"]
    obs = np.concatenate([e["obs"] for e in ds.episodes])
    z = ds.normalizer.normalize("obs", obs)
    varying = obs.max(0) - obs.min(0) > 1e-6
    assert np.allclose(z[:, varying].min(0), -1, atol=1e-5)
    assert np.allclose(z[:, varying].max(0), 1, atol=1e-5)
    assert np.allclose(ds.normalizer.unnormalize("obs", z), obs, atol=1e-5)
    t = torch.as_tensor(obs[:5])
    assert torch.allclose(ds.normalizer.unnormalize("obs", ds.normalizer.normalize("obs", t)), t)
    again = WindowDataset(lift3, WindowConfig(demos=3))  # read back, not recomputed
    assert np.array_equal(again.normalizer.lo["obs"], ds.normalizer.lo["obs"])
    restored = Normalizer.from_json(ds.normalizer.to_json())
    assert np.array_equal(restored.hi["action"], ds.normalizer.hi["action"])


def test_pose_windows_match_the_env_poses_at_the_stored_states(lift3, tmp_path):
    ds = WindowDataset(lift3, WindowConfig(form="pose", demos=1))
    sample = ds[10]
    n = len(ds.pose_names)
    assert sample["obs_poses"].shape == (4, n, 7) and sample["action_poses"].shape == (8, 2, 8)
    with h5py.File(lift3) as f:
        demo = f["data/demo_0"]
        env = env_for(json.loads(f["data"].attrs["env_args"]))
        env.set_state(demo["states"][10])
        view = pose_view(env)
        assert np.allclose(sample["action_poses"][0].numpy(), demo["action_poses"][10],
                           atol=1e-6)
    for j, name in enumerate(ds.pose_names):
        assert np.allclose(sample["obs_poses"][-1, j].numpy(), view[f"{name}_pose"], atol=1e-6)
    # the same poses through the extraction command's file
    out = tmp_path / "poses.hdf5"
    assert extract(lift3, out, "poses", demos=["demo_0"]) == 1
    with h5py.File(out) as f:
        for name in ds.pose_names:
            stored = f[f"data/demo_0/obs/{name}_pose"][10]
            assert np.allclose(stored, view[f"{name}_pose"], atol=1e-12)
        assert f["data"].attrs["observation_view"] == "poses"
