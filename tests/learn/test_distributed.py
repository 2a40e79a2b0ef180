"""Data-parallel training under torchrun: sharded batches, rank-0 writes, agreeing ranks."""

import csv
import json
import os
import subprocess
import sys

import pytest
import torch

from kinbi.cli import main
from kinbi.errors import ConfigError
from kinbi.learn.checkpoint import load_policy
from kinbi.learn.distributed import weights_digest
from kinbi.learn.train import RankBatches

pytestmark = pytest.mark.skipif(
    not (torch.distributed.is_available() and torch.distributed.is_gloo_available()),
    reason="this torch build has no torch.distributed gloo backend")


def test_rank_batches_split_the_single_process_batches():
    """World 1 gives the DataLoader's shuffled batches exactly; with 3 ranks each global
    batch is cut into disjoint equal slices whose concatenation is that batch."""
    data = list(range(103))

    def order():
        return torch.Generator().manual_seed(42)
    plain = [b.tolist() for b in torch.utils.data.DataLoader(
        data, batch_size=12, shuffle=True, drop_last=True, generator=order())]

    def batches(rank, world):
        g = order()  # one generator for the loader's base seed and the shuffle, as train()
        return [b.tolist() for b in torch.utils.data.DataLoader(
            data, batch_sampler=RankBatches(data, 12, rank, world, g), generator=g)]
    assert batches(0, 1) == plain and len(plain) == 103 // 12
    shards = [batches(r, 3) for r in range(3)]
    for s, batch in enumerate(plain):
        assert [len(shards[r][s]) for r in range(3)] == [4, 4, 4]
        assert shards[0][s] + shards[1][s] + shards[2][s] == batch
    assert plain != sorted(plain)  # shuffled
    with pytest.raises(ConfigError, match="batch_size 12 is not divisible by the world size 5"):
        RankBatches(data, 12, 0, 5, order())


def _torchrun(args, env):
    return subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node",
         "2", "-m", "kinbi.cli", "train", *args], env=env, capture_output=True, text=True,
        timeout=120)


def test_torchrun_two_processes_resume_train_and_agree(lift2, tmp_path):
    """Epoch 1 in this process, epoch 2 resumed by two torchrun ranks (one launch keeps the
    test short): rank 0 alone reports and writes, both ranks end with the same weights."""
    out, digest = tmp_path / "run", tmp_path / "digest"
    args = ["--dataset", str(lift2), "--policy", "fm", "--batch-size", "16", "--out", str(out),
            "--quiet"]
    assert main(["train", *args, "--epochs", "1"]) == 0
    assert json.loads((out / "train_state.json").read_text())["epoch"] == 1
    env = {**os.environ, "OMP_NUM_THREADS": "1",  # one torch thread per rank
           "KINBI_RANK_DIGEST": str(digest)}  # each rank writes its final weights' digest
    run = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node",
         "2", "-m", "kinbi.cli", "train", *args, "--epochs", "2"], env=env,
        capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.count("final loss") == 1  # rank 0 reports, rank 1 is silent
    rows = list(csv.DictReader((out / "log.csv").open()))
    assert [r["epoch"] for r in rows] == ["1", "2"]  # resumed, not restarted
    assert int(rows[1]["step"]) == 2 * int(rows[0]["step"]) >= 2 * (100 // 16)
    losses = [float(r["loss"]) for r in rows]
    assert all(0 < x < 10 for x in losses) and losses[1] < losses[0]  # it learns
    ranks = [digest.with_name(f"digest.{r}").read_text() for r in (0, 1)]
    assert ranks[0] == ranks[1]  # all-reduced gradients: identical weights on every rank
    saved = load_policy(out, use_ema=False, kind="fm")  # rank 0's epoch-2 checkpoint
    assert json.loads((out / "train_state.json").read_text())["epoch"] == 2
    assert weights_digest(saved.policy) == ranks[0]
    assert not list(out.glob("*.tmp"))
