import h5py
import numpy as np
import pytest
from support import offscreen_rendering_available

from kinbi.cli import main
from kinbi.data.collect import CollectConfig, collect
from kinbi.data.extract import extract
from kinbi.data.store import DatasetError
from kinbi.errors import UnknownNameError


@pytest.fixture(scope="module")
def peg1(tmp_path_factory):
    path = tmp_path_factory.mktemp("extract") / "peg.hdf5"
    collect(CollectConfig("peg_in_hole", 1, path), progress=False)
    return path


def test_images_are_rendered_from_stored_states(peg1, tmp_path):
    reason = offscreen_rendering_available()
    if reason:
        pytest.skip(reason)
    out = tmp_path / "images.hdf5"
    assert main(["dataset", "extract", str(peg1), "--out", str(out), "--view", "images",
                 "--size", "32"]) == 0
    with h5py.File(out) as f, h5py.File(peg1) as src:
        demo = f["data/demo_0"]
        frames = demo["obs/overview_image"][()]
        T = int(demo.attrs["num_samples"])
        assert frames.shape == (T, 32, 32, 3) and frames.dtype == np.uint8
        assert frames[0].std() > 5  # not a blank frame
        assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).max() > 0  # arms moved
        assert np.array_equal(demo["actions"][()], src["data/demo_0/actions"][()])
        assert demo.attrs["seed"] == src["data/demo_0"].attrs["seed"]
    assert main(["dataset", "verify", str(peg1)]) == 0  # the source is unchanged


def test_bad_extraction_requests(peg1, tmp_path):
    with pytest.raises(UnknownNameError):
        extract(peg1, tmp_path / "x.hdf5", "depth")
    with pytest.raises(DatasetError, match="new file"):
        extract(peg1, peg1, "poses")
    if offscreen_rendering_available() is None:
        with pytest.raises(UnknownNameError, match="camera"):
            extract(peg1, tmp_path / "y.hdf5", "images", camera="ceiling")
    assert not (tmp_path / "x.hdf5").exists() and not (tmp_path / "y.hdf5").exists()
