"""The battery's shared world, built once per session: a tiny lift dataset (seeds 0, 1),
an fm checkpoint trained on it, a text file and an existing JSON. Tests copy what they
damage; the cases that refuse assert that every file here is byte-identical after."""

import pytest

from kinbi.data.collect import CollectConfig, collect
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.train import TrainConfig, train


@pytest.fixture(scope="session")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("battery")
    collect(CollectConfig("lift", 2, root / "lift.hdf5"), progress=False)
    train(TrainConfig(root / "lift.hdf5", root / "fm", PolicyConfig(
        kind="fm", d_emb=16, heads=2, layers=1, inference_steps=2), epochs=1, batch_size=32,
        ema_decay=0.0), progress=False)
    (root / "notes.txt").write_text("my notes, not a dataset\n")
    (root / "result.json").write_text('{"precious": true}\n')
    return root

