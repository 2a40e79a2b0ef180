"""Experiment tracking: a training run's curves in TensorBoard, beside its ``log.csv``.

``RunLog(out, "tensorboard", ...)`` writes TensorBoard event files to ``out/tb``
(``torch.utils.tensorboard.SummaryWriter``): per optimiser step ``train/loss`` (raw
weights, the step's batch), ``train/lr`` and ``train/grad_norm`` (global L2 norm of the
gradient before the update); per epoch ``train/samples_per_s``, ``monitor/raw_loss`` and
``monitor/ema_loss`` (raw and evaluated weights on the fixed windows of
:class:`~kinbi.learn.train.MonitorBatches`) and, where evaluated, ``eval/success_rate``;
once, the run's configuration and its dataset's SHA-256 as text. ``tensorboard --logdir
OUT`` shows them; a study links each model's run as ``OUT/tensorboard/<task>-<policy>-
K<k>-seed<s>`` so that one ``--logdir`` compares them all.

A resumed run continues the same curves: the writer starts with ``purge_step`` at the
resumed step, so events a killed attempt wrote past its last checkpoint are dropped by the
reader and the steps it trains again appear once. ``"none"`` writes nothing.
"""

from __future__ import annotations

import json
from pathlib import Path

from kinbi.errors import UnknownNameError

TRACKERS = ("tensorboard", "none")
TB_DIR = "tb"


def check_tracker(name: str) -> str:
    if name not in TRACKERS:
        raise UnknownNameError("tracker", name, TRACKERS)
    return name


class RunLog:
    """A run's scalars (module doc); ``start_step``: the optimiser steps already done (a
    resume); ``config``: written once as text with ``dataset_sha256``."""

    def __init__(self, out: Path, tracker: str, start_step: int, config: dict,
                 dataset_sha256: str):
        check_tracker(tracker)
        self.writer = None
        if tracker == "none":
            return
        from torch.utils.tensorboard import SummaryWriter

        # events are logged at the step count after each update (1, 2, ...): the first
        # this attempt logs is start_step + 1, from where an earlier attempt's are dropped
        self.writer = SummaryWriter(str(Path(out) / TB_DIR),
                                    purge_step=start_step + 1 if start_step else None)
        if not start_step:
            self.writer.add_text("config", "```\n" + json.dumps(config, indent=1) + "\n```", 0)
            self.writer.add_text("dataset_sha256", dataset_sha256, 0)

    @property
    def active(self) -> bool:
        return self.writer is not None

    def scalars(self, step: int, values: dict[str, float]) -> None:
        """``values`` (tag -> number) at optimiser step ``step`` (1-based: after it)."""
        if self.writer is None:
            return
        for tag, value in values.items():
            if value is not None:
                self.writer.add_scalar(tag, float(value), step)

    def flush(self) -> None:
        if self.writer is not None:
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None
