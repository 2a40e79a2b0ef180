"""``kinbi eval``: the success rate of a checkpoint."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kinbi.cli.base import write_json
from kinbi.cli.flags import build, flags_of
from kinbi.learn.evaluate import EvalConfig, run_evaluation
from kinbi.learn.inference import SamplerOptions
from kinbi.learn.video import DEFAULT_SIZE, VideoWriteError

EVAL_FLAGS: Any = flags_of(  # Any to mypy: its fields are made at run time
    EvalConfig, exclude=("options", "journal"),
    defaults={"episodes": 50, "device": "auto", "video_size": DEFAULT_SIZE},
    types={"transform": str | None, "video_size": tuple[int, int]})
"""EvalConfig's flags; ``--episodes`` 50, ``--device auto`` and ``--video-size 640 480``
by default; ``--transform`` as text."""
SAMPLER_FLAGS: Any = flags_of(  # Any to mypy: its fields are made at run time
    SamplerOptions, exclude=("native_threads",),
    help={"native": "sample chunks with the policy's C sampler where it can be built (every "
                    "built-in kind; --no-native: the eager torch step, e.g. to compare with "
                    "runs made before the C samplers: DP / FM's TorchScript trace gave the "
                    "eager step's bits)",
          "compile": "torch.compile the torch sampler step where no C sampler runs (a GPU, "
                     "--no-native): faster chunks than the eager step after a compile of "
                     "seconds to a minute per batch size"})
"""SamplerOptions' flags (``--native``, ``--compile``)."""


@dataclass(frozen=True)
class Eval(SAMPLER_FLAGS, EVAL_FLAGS):  # the fields: EVAL_FLAGS first
    """Roll out a checkpoint: success rate with a Wilson 95 % interval."""

    json: Path | None = None
    overwrite: bool = False
    """replace existing output files (atomically) instead of refusing them"""

    def run(self) -> int:
        r = run_evaluation(build(self, EvalConfig, options=build(self, SamplerOptions)))
        lo, hi = r.ci95
        print(f"{self.checkpoint}: success {r.success_rate:.2%} of {r.episodes} "
              f"episodes (95 % CI {lo:.2f}-{hi:.2f}), {r.seconds:.0f} s "
              f"({r.sampler} sampler on {r.device}, batch {r.batch})"
              + (f"; video of seed {self.seed}: {self.video}" if r.video else ""))
        write_json(self.json, r.to_json())
        if r.video_error:  # the evaluation itself is complete and reported above
            raise VideoWriteError(f"{r.video_error}; the evaluation finished and is "
                                  "reported above" + (f" and in {self.json}" if self.json else ""))
        return 0
