"""``kinbi train``: a policy on a dataset."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Train:
    """Train a policy (dp, fm, actionflow, noipa) on a dataset; resumable.

    Data-parallel on several processes with the same arguments:
    ``torchrun --nproc-per-node N -m kinbi.cli train ...`` (--batch-size is the global batch).
    """

    dataset: Path
    policy: str = "fm"
    out: Path | None = None
    """checkpoint directory (default: runs/<policy>-<dataset name>)"""
    epochs: int = 100
    batch_size: int = 128
    lr: float = 1e-4
    seed: int = 0
    demos: int | None = None
    obs_horizon: int = 4
    pred_horizon: int = 8
    action_horizon: int = 1
    eval_every: int = 0
    eval_episodes: int = 10
    ipa: str = "thesis"
    """actionflow's attention: thesis (section 8.4.4) or points (AlphaFold2's point IPA)"""
    noise: str = "tcp"
    """actionflow / noipa flow prior: tcp (around each TCP: equivariant) or thesis
    (RANDN(R³, SO(3)): N(0, I) m in the world, uniform rotations)"""
    device: str = "auto"
    """auto (CUDA when available, else CPU), cpu, cuda, cuda:N or mps"""
    precision: str = "fp32"
    """fp32, or bf16 (bfloat16 autocast, float32 master weights)"""
    allow_other_dataset: bool = False
    """resume a run although the dataset's content changed since it began"""
    quiet: bool = False
    RESUMABLE = (("out", True),)

    def run(self) -> int:
        from kinbi.learn.policies.base import PolicyConfig
        from kinbi.learn.train import TrainConfig, train

        pc = PolicyConfig(kind=self.policy, obs_horizon=self.obs_horizon,
                          pred_horizon=self.pred_horizon, action_horizon=self.action_horizon,
                          ipa=self.ipa, noise=self.noise)
        out = self.out or Path("runs") / f"{self.policy}-{self.dataset.stem}"
        r = train(TrainConfig(self.dataset, out, pc, self.epochs, self.batch_size, self.lr,
                              demos=self.demos, seed=self.seed, eval_every=self.eval_every,
                              eval_episodes=self.eval_episodes, device=self.device,
                              precision=self.precision), progress=not self.quiet,
                  allow_other_dataset=self.allow_other_dataset)
        if r["rank"] != 0:  # under torchrun: rank 0 reports
            return 0
        print(f"{out}: {r['steps']} steps, final loss {r['final_loss']:.4f}"
              + (f", best eval {r['best']['success_rate']:.2f} at epoch {r['best']['epoch']}"
                 if r["best"]["epoch"] else ""))
        return 0
