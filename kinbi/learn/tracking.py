"""Experiment tracking: a training run's curves, one row per epoch in ``log.csv``
(:class:`EpochLog`) and, per step and per epoch, in TensorBoard (:class:`RunLog`).

``RunLog(out, "tensorboard", ...)`` writes TensorBoard event files to ``out/tb``
(``torch.utils.tensorboard.SummaryWriter``): per optimiser step ``train/loss`` (raw
weights, the step's batch), ``train/lr`` and ``train/grad_norm`` (global L2 norm of the
gradient before the update); per epoch ``train/samples_per_s``, ``monitor/raw_loss`` and
``monitor/ema_loss`` (raw and evaluated weights on the fixed windows of
:class:`~kinbi.learn.monitor.MonitorBatches`) and, where evaluated, ``eval/success_rate``;
once, the run's configuration and its dataset's SHA-256 as text. ``tensorboard --logdir
OUT`` shows them; a study links each model's run as ``OUT/tensorboard/<task>-<policy>-
K<k>-seed<s>`` so that one ``--logdir`` compares them all.

A resumed run continues the same curves: the writer starts with ``purge_step`` at the
resumed step, so events a killed attempt wrote past its last checkpoint are dropped by the
reader and the steps it trains again appear once. ``"none"`` writes nothing.

``"wandb"`` logs the same scalars, the configuration and the dataset's SHA-256 to Weights &
Biases (the ``wandb`` extra: ``pip install 'kinbi[wandb]'``), **offline** unless
``WANDB_MODE`` says otherwise (``wandb sync out/wandb/offline-run-*`` uploads a run later),
in project ``WANDB_PROJECT`` (default ``kinbi``). The run's id is kept in ``out/wandb_id``,
so a resumed training continues the same W&B run (``resume="allow"``); W&B keeps the first
value logged at a step, so the steps a killed attempt logged past its last checkpoint keep
that attempt's values (the same to float32 rounding: training is deterministic).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from kinbi.errors import UnknownNameError

TRACKERS = ("tensorboard", "wandb", "none")
TB_DIR = "tb"
WANDB_ID = "wandb_id"


def check_tracker(name: str) -> str:
    """``name`` if it is a tracker that can run here: UnknownNameError for another name,
    MissingExtraError for ``wandb`` without the ``wandb`` package (before any work)."""
    if name not in TRACKERS:
        raise UnknownNameError("tracker", name, TRACKERS)
    if name == "wandb" and not _wandb_installed():
        from kinbi.exec.base import MissingExtraError

        raise MissingExtraError(WANDB_MISSING)
    return name


WANDB_MISSING = ("--log wandb needs Weights & Biases: pip install 'kinbi[wandb]' (or --log "
                 "tensorboard)")


def _wandb_installed() -> bool:
    import importlib.util
    import sys

    if "wandb" in sys.modules:  # imported already (or blocked: None)
        return sys.modules["wandb"] is not None
    return importlib.util.find_spec("wandb") is not None


class _TensorBoard:
    """TensorBoard event files in ``out/tb`` (module doc)."""

    def __init__(self, out: Path, start_step: int, config: dict, dataset_sha256: str):
        from torch.utils.tensorboard import SummaryWriter

        _wait_past_existing_events(out / TB_DIR)
        # events are logged at the step count after each update (1, 2, ...): the first
        # this attempt logs is start_step + 1, from where an earlier attempt's are dropped
        self.writer = SummaryWriter(str(out / TB_DIR),
                                    purge_step=start_step + 1 if start_step else None)
        if not start_step:
            self.writer.add_text("config", "```\n" + json.dumps(config, indent=1) + "\n```", 0)
            self.writer.add_text("dataset_sha256", dataset_sha256, 0)

    def scalars(self, step: int, values: dict[str, float]) -> None:
        for tag, value in values.items():
            self.writer.add_scalar(tag, value, step)

    def flush(self) -> None:
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


class _WandB:
    """A Weights & Biases run under ``out/wandb`` (module doc)."""

    def __init__(self, out: Path, start_step: int, config: dict, dataset_sha256: str):
        import os

        from kinbi.exec.base import MissingExtraError
        from kinbi.outputs import write_text_atomic

        try:
            import wandb
        except ImportError:
            raise MissingExtraError(WANDB_MISSING) from None
        id_file = out / WANDB_ID
        run_id = id_file.read_text().strip() if id_file.exists() else wandb.util.generate_id()
        if not id_file.exists():
            write_text_atomic(id_file, run_id + "\n")
        self.run = wandb.init(project=os.environ.get("WANDB_PROJECT", "kinbi"),
                              dir=str(out), id=run_id, resume="allow",
                              mode=os.environ.get("WANDB_MODE", "offline"),
                              config=config | {"dataset_sha256": dataset_sha256})

    def scalars(self, step: int, values: dict[str, float]) -> None:
        self.run.log(values, step=step)

    def flush(self) -> None:
        pass  # the run's own process writes as it goes

    def close(self) -> None:
        self.run.finish()


class RunLog:
    """A run's scalars (module doc) in the ``tracker`` given; ``start_step``: the optimiser
    steps already done (a resume); ``config``: written once with ``dataset_sha256``."""

    def __init__(self, out: Path, tracker: str, start_step: int, config: dict,
                 dataset_sha256: str):
        check_tracker(tracker)
        writers: dict[str, type[_TensorBoard] | type[_WandB]] = {"tensorboard": _TensorBoard,
                                                                  "wandb": _WandB}
        self.writer: _TensorBoard | _WandB | None = None
        if tracker in writers:
            self.writer = writers[tracker](Path(out), start_step, config, dataset_sha256)

    @property
    def active(self) -> bool:
        return self.writer is not None

    def scalars(self, step: int, values: dict[str, float | None]) -> None:
        """``values`` (tag -> number, None: not measured) at optimiser step ``step``
        (1-based: after it)."""
        if self.writer is not None:
            self.writer.scalars(step, {k: float(v) for k, v in values.items() if v is not None})

    def flush(self) -> None:
        if self.writer is not None:
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def _wait_past_existing_events(directory: Path) -> None:
    """Sleep (at most a second) until the clock's whole second is past every event file's
    in ``directory``. Readers take a run's files in name order, and a name is
    ``events.out.tfevents.<second>.<host>.<pid>.<n>`` with the process's writer count ``n``
    unpadded: a file opened in the same second by the same process could sort before an
    earlier one (``...9`` after ``...10``) and its purge of the killed attempt's steps be
    read first."""
    import time

    seconds = [int(p.name.split(".")[3]) for p in directory.glob("events.out.tfevents.*")
               if p.name.split(".")[3].isdigit()]
    if seconds:
        delay = max(seconds) + 1 - time.time()
        if delay > 0:
            time.sleep(delay)


LOG_COLUMNS = ("epoch", "step", "loss", "lr", "samples_per_s", "eval_success",
               "monitor_loss", "ema_monitor_loss")
"""``log.csv``'s columns, one row per epoch: the epoch's mean training loss (raw weights,
each step's own batch), the learning rate at its end, samples/s, the periodic success rate
(if evaluated), and the loss of the raw and of the evaluated (EMA) weights on the same
fixed windows and noise (:class:`~kinbi.learn.monitor.MonitorBatches`), comparable from
epoch to epoch and run to run. Runs begun before the last two columns existed keep their
header when resumed."""


def log_header(path: Path) -> tuple[str, ...]:
    """The columns of the ``log.csv`` at ``path`` (its first row)."""
    with path.open(newline="") as f:
        return tuple(next(csv.reader(f), LOG_COLUMNS))


class EpochLog:
    """A run's ``out/log.csv`` (:data:`LOG_COLUMNS`), written anew by a run that begins
    (``start_epoch`` 0) and continued under its own header by one resumed at a later epoch;
    each row is flushed as it is written."""

    def __init__(self, out: Path, start_epoch: int):
        path = Path(out) / "log.csv"
        new = not path.exists() or start_epoch == 0
        columns = LOG_COLUMNS if new else log_header(path)  # an older run's: its own
        self._file = open(path, "w" if new else "a", newline="")
        self._writer = csv.DictWriter(self._file, columns, extrasaction="ignore")
        if new:
            self._writer.writeheader()

    def row(self, epoch: int, step: int, loss: float, lr: float, samples_per_s: float,
            eval_success: str, monitored: dict[str, float]) -> None:
        """The row of ``epoch`` (1-based) ending at optimiser step ``step``: ``loss`` the
        epoch's mean, ``lr`` the learning rate, ``eval_success`` the periodic success rate
        as written (empty: not evaluated), ``monitored`` the monitor losses."""
        self._writer.writerow({"epoch": epoch, "step": step, "loss": f"{loss:.6f}",
                               "lr": f"{lr:.3e}", "samples_per_s": f"{samples_per_s:.1f}",
                               "eval_success": eval_success,
                               **{k: f"{v:.6f}" for k, v in monitored.items()}})
        self._file.flush()

    def close(self) -> None:
        self._file.close()
