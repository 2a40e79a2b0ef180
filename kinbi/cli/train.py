"""``kinbi train``: a policy on a dataset."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

from kinbi.cli.flags import build, flags_of
from kinbi.errors import ConfigError
from kinbi.learn.policies.base import KINDS, PolicyConfig
from kinbi.learn.train import TrainConfig

RUN_FLAGS: Any = flags_of(  # Any to mypy: its fields are made at run time
    TrainConfig, exclude=("policy",),
    defaults={"out": None, "device": "auto"}, types={"out": Path | None},
    help={"out": "checkpoint directory (default: runs/<policy>-<dataset name>)",
          "device": "auto (CUDA when available, else CPU), cpu, cuda, cuda:N or mps"})
"""TrainConfig's flags; ``--out`` has a default here, ``--device`` is ``auto``."""
POLICY_FLAGS: Any = flags_of(  # Any to mypy: its fields are made at run time
    PolicyConfig, rename={"kind": "policy"},
    help={"policy": "a registered policy kind: " + ", ".join(KINDS) + " (and any a "
                    "package adds, docs/adding-a-policy.md)",
          "ipa": "actionflow's attention: thesis (section 8.4.4) or points (AlphaFold2's "
                 "point IPA)",
          "noise": "actionflow / noipa flow prior: tcp (around each TCP: equivariant) or "
                   "thesis (RANDN(R³, SO(3)): N(0, I) m in the world, uniform rotations)"})
"""PolicyConfig's flags (the network's sizes included, range-checked by the config); its
``kind`` is ``--policy``."""


@dataclass(frozen=True)
class Train(POLICY_FLAGS, RUN_FLAGS):  # the fields: RUN_FLAGS first
    """Train a policy (dp, fm, actionflow, noipa) on a dataset; resumable.

    Data-parallel on several processes with the same arguments:
    ``torchrun --nproc-per-node N -m kinbi.cli train ...`` (--batch-size is the global batch).
    """

    allow_other_dataset: bool = False
    """resume a run although the dataset's content changed since it began"""
    seeds: tuple[int, ...] = ()
    """train these seeds together in one process (stacked weights, one batched step), each
    into --out/seed-N, instead of the one --seed"""
    quiet: bool = False
    RESUMABLE = (("out", True),)

    def run(self) -> int:
        from kinbi.learn.train import train

        out = self.out or Path("runs") / f"{self.policy}-{self.dataset.stem}"
        config = build(self, TrainConfig, out=out, policy=build(self, PolicyConfig))
        if self.seeds:
            return self._run_seeds(config, out)
        r = train(config, progress=not self.quiet, allow_other_dataset=self.allow_other_dataset)
        if r["rank"] != 0:  # under torchrun: rank 0 reports
            return 0
        if r["final_loss"] is None:  # the run there was finished: nothing to train
            print(f"{out}: already trained ({r['steps']} steps); nothing to do")
            return 0
        ema = r["final_ema_loss"]
        print(f"{out}: {r['steps']} steps, final loss {r['final_loss']:.4f}"
              + (f" (fixed windows: evaluated weights {ema:.4f}, raw "
                 f"{r['final_monitor_loss']:.4f})" if ema is not None else "")
              + (f", best eval {r['best']['success_rate']:.2f} at epoch {r['best']['epoch']}"
                 if r["best"]["epoch"] else ""))
        return 0

    def _run_seeds(self, config: TrainConfig, out: Path) -> int:
        import dataclasses

        from kinbi.cli.checks import check_arguments
        from kinbi.learn.multiseed import train_seeds

        for seed in self.seeds:  # the range every --seed has (Any: mypy sees no --seed field)
            check_arguments(dataclasses.replace(cast(Any, self), seed=seed, seeds=()))
        if out.exists() and not out.is_dir():
            raise ConfigError(f"{out}: --out exists and is not a directory")
        configs = [dataclasses.replace(config, seed=s, out=out / f"seed-{s}")
                   for s in self.seeds]
        for r in train_seeds(configs, progress=not self.quiet):
            print(f"{r['out']}: {r['steps']} steps, final loss "
                  + ("(already trained)" if r["final_loss"] is None else
                     f"{r['final_loss']:.4f} (fixed windows: evaluated weights "
                     f"{r['final_ema_loss']:.4f})"))
        return 0
