"""A pose policy that ships with kinbi, on ``lift`` and on the same scenes moved as a whole.

``pretrained:actionflow-lift`` is ActionFlow trained for 10 core-minutes on 100 expert
demonstrations (``kinbi pretrained list`` shows its provenance). Its network sees relative
poses only and its flow starts around each arm's TCP, so moving the whole scene (rig, table
and objects) by a global transform moves its predicted chunk with it: the rate under the
transform is the rate without, episode for episode. A Diffusion Policy trained on the same
data (``--policy dp``, or ``fm``) sees world coordinates and fails once the scene has moved.

    python demos/policy_lift.py [--episodes 10] [--policy actionflow|noipa|dp|fm] \
        [--transform "0 -0.35 0 -90"]
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from kinbi.learn.evaluate import evaluate, parse_transform
from kinbi.scripts import run_script


@dataclass(frozen=True)
class Args:
    policy: str = "actionflow"
    """actionflow, noipa, dp or fm (pretrained:<policy>-lift)"""
    episodes: int = 10
    seed: int = 100_000
    """first rollout seed (100 000 and up: never a training demonstration)"""
    transform: str = "0 -0.35 0 -90"
    """the global transform 'x y z yaw_deg' [m, m, m, deg]: the rig on the table's edge"""


def main(args: Args) -> int:
    checkpoint = f"pretrained:{args.policy}-lift"
    for label, transform in (("lift", None), (f"lift moved by T({args.transform})",
                                              parse_transform(args.transform))):
        start = time.perf_counter()
        r = evaluate(checkpoint, args.episodes, seed=args.seed, transform=transform)
        lo, hi = r["ci95"]
        print(f"{checkpoint} on {label}: {sum(r['success'])}/{r['episodes']} "
              f"(95 % CI {lo:.2f}-{hi:.2f}) in {time.perf_counter() - start:.0f} s",
              flush=True)
    return 0


if __name__ == "__main__":
    run_script(main, Args)
