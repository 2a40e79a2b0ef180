"""A kinbi policy driven from your own loop, with LeRobot's inference API.

``kinbi.learn.load_policy`` gives ``select_action(obs)`` (one action per call from a queue
that is refilled with T_a actions of a predicted chunk when it runs out),
``predict_action_chunk(obs)`` and ``reset()``, on the plain observation dicts the env
returns (numpy, or torch with ``--torch``). This loop is everything ``kinbi eval`` does
for one episode, so with the same seed it executes the same actions.

Without ``--checkpoint`` it first makes a tiny one (two ``lift`` demonstrations, one epoch
of Flow Matching, about 20 s on a CPU) so that the loop runs anywhere; that policy is far
too small to succeed, a real one (``kinbi train ... --epochs 100``) does.

    python demos/own_loop.py [--checkpoint runs/fm-lift] [--episodes 3] [--seed 0] [--torch]
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from kinbi.learn import load_policy
from kinbi.scripts import run_script


@dataclass(frozen=True)
class Args:
    checkpoint: Path | None = None
    """a kinbi checkpoint directory (default: train a tiny one first)"""
    episodes: int = 3
    seed: int = 0
    torch: bool = False
    """hand the policy torch tensors (as a LeRobot loop would) instead of numpy arrays"""
    device: str = "cpu"


def tiny_checkpoint(root: Path) -> Path:
    """Two lift demonstrations and one epoch of a small Flow Matching policy."""
    from kinbi.data.collect import CollectConfig, collect
    from kinbi.learn.policies.base import PolicyConfig
    from kinbi.learn.train import TrainConfig, train

    collect(CollectConfig("lift", 2, root / "lift.hdf5"), progress=False)
    config = PolicyConfig(kind="fm", d_emb=32, heads=2, layers=1, inference_steps=5)
    train(TrainConfig(root / "lift.hdf5", root / "fm", config, epochs=1, batch_size=32),
          progress=False)
    return root / "fm"


def main(args: Args) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        path = args.checkpoint or tiny_checkpoint(Path(tmp))
        policy = load_policy(path, device=args.device)
        env = policy.make_env()  # the task it was trained on, in its action mode
        print(f"{policy.kind} policy on {policy.env_args['task']}: T_o {policy.n_obs_steps}, "
              f"T_p {policy.chunk_size}, T_a {policy.n_action_steps}, "
              f"{policy.action_mode} actions")
        for seed in range(args.seed, args.seed + args.episodes):
            obs, _ = env.reset(seed=seed)
            policy.reset(seed=seed)  # as kinbi eval does: the same seed, the same actions
            chunk = policy.predict_action_chunk(obs)  # a look at the plan, nothing executed
            start, steps, done, info = time.perf_counter(), 0, False, {"success": False}
            while not done:
                if args.torch:
                    obs = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in obs.items()}
                action = policy.select_action(obs)
                obs, reward, terminated, truncated, info = env.step(action)
                steps += 1
                done = terminated or truncated
            print(f"seed {seed}: {'success' if info['success'] else 'failure'} after {steps} "
                  f"steps in {time.perf_counter() - start:.1f} s; first chunk {chunk.shape}, "
                  f"|action| <= {float(np.abs(np.asarray(chunk)).max()):.2f}")
    return 0


if __name__ == "__main__":
    run_script(main, Args)
