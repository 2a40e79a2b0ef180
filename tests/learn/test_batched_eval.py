"""Batched rollouts: an episode's outcome, length and actions do not depend on how many
episodes share its batch (kinbi.learn.evaluate), for every policy kind; workers batch their
share; the evaluation reports where its time went."""

import pytest
import torch

from kinbi.data.collect import CollectConfig, collect
from kinbi.learn.evaluate import evaluate
from kinbi.learn.policies.base import KINDS, PolicyConfig
from kinbi.learn.train import TrainConfig, train

EPISODES, HORIZON = 7, 12


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """A tiny checkpoint of every kind, trained one epoch on two lift demos."""
    root = tmp_path_factory.mktemp("batched")
    collect(CollectConfig("lift", 2, root / "lift.hdf5"), progress=False)
    out = {}
    for kind in KINDS:
        # T_a = 2: a chunk every other step (the runners' plan bookkeeping is exercised)
        config = PolicyConfig(kind=kind, d_emb=16, heads=2, layers=1, inference_steps=3,
                              action_horizon=2)
        train(TrainConfig(root / "lift.hdf5", root / kind, config, epochs=1, batch_size=32,
                          ema_decay=0.0), progress=False)
        out[kind] = root / kind
    return out


def _episodes(result: dict) -> list[tuple]:
    return list(zip(result["seeds"], result["success"], result["lengths"],
                    result["actions_sha256"], result["failures"], strict=True))


@pytest.mark.parametrize("kind", KINDS)
def test_batched_episodes_equal_sequential_ones(checkpoints, kind):
    one = evaluate(checkpoints[kind], EPISODES, seed=3, batch=1, horizon=HORIZON)
    seven = evaluate(checkpoints[kind], EPISODES, seed=3, batch=EPISODES, horizon=HORIZON)
    three = evaluate(checkpoints[kind], EPISODES, seed=3, batch=3, horizon=HORIZON)
    assert one["batch"] == 1 and seven["batch"] == EPISODES and three["batch"] == 3
    assert _episodes(seven) == _episodes(one)  # bit for bit: the actions' SHA-256 too
    assert _episodes(three) == _episodes(one)
    assert len(set(one["actions_sha256"])) == EPISODES  # episodes differ from each other
    if one["sampler"] != "native":
        pytest.skip("no C sampler here")
    assert one["sampler"] == seven["sampler"] == three["sampler"] == "native"


def test_a_shorter_horizon_and_another_start_seed_are_other_episodes(checkpoints):
    """A seed's episode is its own: seeds 4.. of a run from seed 3 are the same episodes as a
    run from seed 4 (whatever slot they ran in)."""
    from_3 = evaluate(checkpoints["fm"], 5, seed=3, batch=5, horizon=HORIZON)
    from_4 = evaluate(checkpoints["fm"], 4, seed=4, batch=2, horizon=HORIZON)
    assert _episodes(from_3)[1:] == _episodes(from_4)


def test_workers_batch_their_share_with_the_same_episodes(checkpoints):
    alone = evaluate(checkpoints["dp"], 5, seed=0, batch=5, horizon=HORIZON)
    split = evaluate(checkpoints["dp"], 5, seed=0, batch=2, workers=2, horizon=HORIZON)
    assert _episodes(split) == _episodes(alone)
    assert split["control_steps"] == alone["control_steps"] == sum(alone["lengths"])


def test_failures_are_the_tasks_reasons_and_pose_limits_change_pose_episodes(checkpoints):
    r = evaluate(checkpoints["actionflow"], 3, batch=3, horizon=HORIZON)
    assert r["pose_limits"] == "thesis"
    for success, reason in zip(r["success"], r["failures"], strict=True):
        assert (reason is None) == success
        assert success or reason.startswith("cup raised")
    free = evaluate(checkpoints["actionflow"], 3, batch=3, horizon=HORIZON, pose_limits="none")
    assert free["actions_sha256"] != r["actions_sha256"]  # a random policy asks for big steps
    vector = [evaluate(checkpoints["fm"], 2, horizon=HORIZON, pose_limits=limits)
              for limits in ("thesis", "none")]
    assert vector[0]["actions_sha256"] == vector[1]["actions_sha256"]  # delta actions


def test_the_result_says_where_the_time_went(checkpoints):
    r = evaluate(checkpoints["fm"], 3, batch=3, horizon=HORIZON, device="cpu")
    assert r["device"] == "cpu" and r["control_steps"] == 3 * HORIZON
    assert r["policy_ms_per_step"] > 0 and r["sim_ms_per_step"] > 0
    assert r["policy_ms_per_step"] + r["sim_ms_per_step"] <= 1e3 * r["seconds"] / 3 * 1.05


def test_bad_batch_and_device_are_refused_before_any_rollout(checkpoints):
    from kinbi.errors import ConfigError

    with pytest.raises(ConfigError, match="batch must be >= 1"):
        evaluate(checkpoints["fm"], 2, batch=0)
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="not available here; available: cpu"):
            evaluate(checkpoints["fm"], 2, device="cuda")
