"""kinbi.learn.load_policy: a LeRobot-style select_action / predict_action_chunk loop over
plain env observations gives the very actions of kinbi's evaluator."""

import hashlib
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from kinbi.errors import ConfigError
from kinbi.learn import load_policy
from kinbi.learn.checkpoint import CheckpointError
from kinbi.learn.evaluate import evaluate
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.train import TrainConfig, train
from kinbi.tasks import make_task

HORIZON = 9
DEMO = Path(__file__).parents[2] / "demos" / "own_loop.py"


@pytest.fixture(scope="module")
def checkpoints(lift2, tmp_path_factory):
    """Tiny fm (vector) and actionflow (pose) checkpoints, one epoch on two lift demos,
    T_a = 2 (a chunk every other step)."""
    root = tmp_path_factory.mktemp("policy_api")
    out = {}
    for kind in ("fm", "actionflow"):
        config = PolicyConfig(kind=kind, d_emb=16, heads=2, layers=1, inference_steps=3,
                              action_horizon=2)
        train(TrainConfig(lift2, root / kind, config, epochs=1, batch_size=32,
                          ema_decay=0.0), progress=False)
        out[kind] = root / kind
    return out


def _own_loop(policy, env, seed: int, to_torch: bool = False) -> tuple[str, int]:
    """(SHA-256 of the executed actions, steps) of one episode driven by select_action."""
    digest = hashlib.sha256()
    obs, _ = env.reset(seed=seed)
    policy.reset(seed=seed)
    steps = 0
    while True:
        if to_torch:  # as a LeRobot loop hands them: batched tensors and the task string
            obs = {k: torch.as_tensor(v, dtype=torch.float64)[None] for k, v in obs.items()}
            obs["task"] = ["Lift the cup by its two handles with both arms."]
        action = policy.select_action(obs)
        if to_torch:
            assert isinstance(action, torch.Tensor)
            action = action.numpy()
        digest.update(np.ascontiguousarray(action, dtype=np.float64).tobytes())
        obs, _, terminated, truncated, _ = env.step(action)
        steps += 1
        if terminated or truncated:
            return digest.hexdigest(), steps


@pytest.mark.parametrize("kind", ["fm", "actionflow"])
def test_select_action_gives_the_evaluators_actions(checkpoints, kind):
    ref = evaluate(checkpoints[kind], 2, seed=5, batch=1, horizon=HORIZON)
    policy = load_policy(checkpoints[kind])
    env = policy.make_env(horizon=HORIZON)  # pose policies read their poses from it
    assert policy.action_mode == env.config.action_mode
    runs = [_own_loop(policy, env, s) for s in (5, 6)]
    assert [d for d, _ in runs] == ref["actions_sha256"]
    assert [n for _, n in runs] == ref["lengths"]


def test_torch_observations_and_chunks(checkpoints):
    policy = load_policy(checkpoints["fm"])
    env = policy.make_env(horizon=HORIZON)
    assert _own_loop(policy, env, 5, to_torch=True) == _own_loop(policy, env, 5)
    obs, _ = env.reset(seed=3)
    policy.reset(seed=3)
    chunk = policy.predict_action_chunk(obs)
    assert chunk.shape == (policy.chunk_size, 14) and np.all(np.abs(chunk) <= 1.0)
    assert np.array_equal(policy.predict_action_chunk(obs), chunk)  # state untouched
    first = policy.select_action(obs)  # the queue starts from that very chunk
    assert np.array_equal(first, chunk[0])
    assert np.array_equal(policy.select_action(obs), chunk[1])  # T_a = 2 from one chunk
    assert (policy.n_obs_steps, policy.n_action_steps) == (policy.config.obs_horizon, 2)


def test_bad_inputs_are_typed_errors(checkpoints):
    pose = load_policy(checkpoints["actionflow"])
    with pytest.raises(ConfigError, match="give it its env"):
        pose.select_action({})
    peg = make_task("peg_in_hole", action_mode="pose")
    with pytest.raises(CheckpointError, match="observes poses this peg_in_hole env lacks"):
        pose.bind(peg)
    policy = load_policy(checkpoints["fm"])
    with pytest.raises(ConfigError, match="dict the env returns"):
        policy.select_action(np.zeros(29))
    obs, _ = policy.make_env().reset(seed=0)
    del obs["cup_pos"]
    with pytest.raises(CheckpointError, match="lacks: cup_pos"):
        policy.select_action(obs)
    with pytest.raises(CheckpointError, match="policy.json"):
        load_policy(checkpoints["fm"].parent / "nowhere")


def test_the_own_loop_demo_drives_a_checkpoint(checkpoints):
    """demos/own_loop.py, on a given checkpoint with torch observations: one full episode."""
    done = subprocess.run([sys.executable, str(DEMO), "--checkpoint", str(checkpoints["fm"]),
                           "--episodes", "1", "--seed", "4", "--torch"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "fm policy on lift: T_o 4, T_p 8, T_a 2, delta actions" in done.stdout
    episode = re.search(r"seed 4: (success|failure) after (\d+) steps .* first chunk "
                        r"\(8, 14\)", done.stdout)
    assert episode and 0 < int(episode.group(2)) <= 150, done.stdout


def test_observations_it_cannot_act_on_are_refused(checkpoints):
    """Every key checked against the training env: shape, finiteness, physical size; the
    seeds of reset and load_policy validated. Nothing is acted on."""
    from kinbi.learn.policy_api import InvalidObservationError

    policy = load_policy(checkpoints["fm"])
    env = make_task("lift")
    obs, _ = env.reset(seed=0)
    good = policy.select_action(obs)
    assert np.isfinite(good).all()
    for key, value, match in [
            ("cup_pos", np.array([0.1, 0.2]), r"'cup_pos' has shape \(2,\).*\(3,\)"),
            ("left_gripper", np.array([0.0, 0.0]), r"'left_gripper' has shape"),
            ("cup_pos", np.array([np.nan, 0.0, 0.0]), "NaN or inf"),
            ("right_pos", np.array([np.inf, 0.0, 0.0]), "NaN or inf"),
            ("cup_quat", np.array([1e30, 0.0, 0.0, 0.0]), "beyond any physical")]:
        bad = dict(obs, **{key: value})
        with pytest.raises(InvalidObservationError, match=match):
            policy.select_action(bad)
        with pytest.raises(InvalidObservationError, match=match):
            policy.predict_action_chunk(bad)
    # a batch dimension of 1 is fine
    assert policy.predict_action_chunk({k: v[None] for k, v in obs.items()}).shape[0] > 0
    for seed in (-1, "x", 2 ** 63, 1.5, True):
        with pytest.raises(ConfigError, match="seed must be an integer"):
            policy.reset(seed=seed)
        with pytest.raises(ConfigError, match="seed must be an integer"):
            load_policy(checkpoints["fm"], seed=seed)


def test_a_nan_normaliser_is_refused_at_load(checkpoints, tmp_path):
    import json
    import shutil

    copy = tmp_path / "nan"
    shutil.copytree(checkpoints["fm"], copy)
    meta = json.loads((copy / "policy.json").read_text())
    key = next(iter(meta["normalizer"]["lo"]))
    meta["normalizer"]["lo"][key][0] = float("nan")
    (copy / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="normaliser holds NaN"):
        load_policy(copy)
