"""Fixtures shared by the learning tests."""

import pytest

from kinbi.data.collect import CollectConfig, collect


@pytest.fixture(scope="session")
def lift2(tmp_path_factory):
    """Two expert `lift` demonstrations (read-only: tests that edit data edit a copy)."""
    path = tmp_path_factory.mktemp("lift2") / "lift.hdf5"
    collect(CollectConfig("lift", 2, path), progress=False)
    return path
