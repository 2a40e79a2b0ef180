"""Fixtures of the viewer tests: a two-demo lift dataset."""

from pathlib import Path

import pytest

from kinbi.data.collect import CollectConfig, collect


@pytest.fixture(scope="session")
def lift2(tmp_path_factory) -> Path:
    """A lift dataset with two expert demonstrations (seeds 0, 1)."""
    path = tmp_path_factory.mktemp("viewer") / "lift.hdf5"
    collect(CollectConfig("lift", 2, path), progress=False)
    return path
