"""Fixtures of the viewer tests: a one-demo lift dataset."""

from pathlib import Path

import pytest

from kinbi.data.collect import CollectConfig, collect


@pytest.fixture(scope="session")
def lift1(tmp_path_factory) -> Path:
    """A lift dataset with one expert demonstration (seed 0)."""
    path = tmp_path_factory.mktemp("viewer") / "lift.hdf5"
    collect(CollectConfig("lift", 1, path), progress=False)
    return path
