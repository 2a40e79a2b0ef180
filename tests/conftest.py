"""Shared fixtures: rigs, compiled scenes and trackers at the home pose."""

from __future__ import annotations

import ctypes.util
import os

# offscreen rendering on CPU: OSMesa when it is installed (set before mujoco is imported;
# without the library MuJoCo's osmesa backend would fail at import)
if "MUJOCO_GL" not in os.environ and ctypes.util.find_library("OSMesa"):
    os.environ["MUJOCO_GL"] = "osmesa"

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)  # small models: one thread is fastest and never oversubscribes



@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def lift2(tmp_path_factory):
    """Two expert `lift` demonstrations (read-only: tests that edit data edit a copy)."""
    from kinbi.data.collect import CollectConfig, collect

    path = tmp_path_factory.mktemp("lift2") / "lift.hdf5"
    collect(CollectConfig("lift", 2, path), progress=False)
    return path
