"""TensorBoard logging: the event files read back hold the scalars the trainer logged, and
a resumed run continues the same curves without a gap or a repeated step; log.csv keeps a
resumed run's own header."""

from __future__ import annotations

import dataclasses

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from kinbi.errors import UnknownNameError
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.train import TrainConfig, train

TINY = PolicyConfig(kind="fm", d_emb=16, heads=2, layers=1)


def _events(out):
    acc = EventAccumulator(str(out / "tb"))
    acc.Reload()
    return acc


def test_the_event_files_hold_the_logged_scalars(lift2, tmp_path):
    out = tmp_path / "run"
    r = train(TrainConfig(lift2, out, TINY, epochs=2, batch_size=16), progress=False)
    acc = _events(out)
    tags = set(acc.Tags()["scalars"])
    assert {"train/loss", "train/lr", "train/grad_norm", "train/samples_per_s",
            "monitor/raw_loss", "monitor/ema_loss"} <= tags
    loss = acc.Scalars("train/loss")
    assert [e.step for e in loss] == list(range(1, r["steps"] + 1))
    assert [e.value for e in loss] == pytest.approx(r["losses"], rel=1e-6)
    assert all(e.value > 0 for e in acc.Scalars("train/grad_norm"))
    ema = acc.Scalars("monitor/ema_loss")
    assert len(ema) == 2 and ema[-1].value == pytest.approx(r["final_ema_loss"], rel=1e-6)
    assert {"config/text_summary", "dataset_sha256/text_summary"} <= set(acc.Tags()["tensors"])
    digest = acc.Tensors("dataset_sha256/text_summary")[0].tensor_proto.string_val[0].decode()
    from kinbi.learn.data import WindowConfig, WindowDataset

    assert digest == WindowDataset(lift2, WindowConfig(4, 8, "vector")).content_sha256


@pytest.mark.parametrize("writers_before", [0, 8])
def test_a_resumed_run_continues_the_same_curves(lift2, tmp_path, monkeypatch, writers_before):
    """Also when the process's writer count crosses a digit between the killed attempt's
    event file and the resumed one's (``...9`` and ``...10``: unpadded in the file names)."""
    from tensorboard.summary.writer import event_file_writer

    monkeypatch.setattr(event_file_writer, "_global_uid",
                        event_file_writer.AtomicCounter(writers_before))
    full = tmp_path / "full"
    ref = train(TrainConfig(lift2, full, TINY, epochs=3, batch_size=16), progress=False)
    out = tmp_path / "resumed"
    config = TrainConfig(lift2, out, TINY, epochs=3, batch_size=16)
    import kinbi.learn.checkpoint as checkpoint

    calls = {"n": 0}

    def killed_in_epoch_3(point):  # a kill during the third epoch's commit, before its journal
        if point == "write model.safetensors":
            calls["n"] += 1
        if calls["n"] == 3 and point == "commit":
            raise KeyboardInterrupt
    checkpoint.COMMIT_HOOK = killed_in_epoch_3
    try:
        with pytest.raises(KeyboardInterrupt):
            train(config, progress=False)
    finally:
        checkpoint.COMMIT_HOOK = None
    r = train(config, progress=False)  # resumes at epoch 2: the third epoch's steps again
    steps = [e.step for e in _events(out).Scalars("train/loss")]
    assert steps == list(range(1, ref["steps"] + 1))  # no gap, no step twice
    values = [e.value for e in _events(out).Scalars("train/loss")]
    assert values == pytest.approx([e.value for e in _events(full).Scalars("train/loss")],
                                   rel=1e-6)
    assert r["steps"] == ref["steps"]


def test_tracking_off_and_unknown_trackers(lift2, tmp_path):
    out = tmp_path / "quiet"
    train(TrainConfig(lift2, out, TINY, epochs=1, batch_size=16, log="none"), progress=False)
    assert not (out / "tb").exists()
    with pytest.raises(UnknownNameError, match="unknown tracker 'mlflow'"):
        dataclasses.replace(TrainConfig(lift2, out, TINY), log="mlflow")


def test_log_csv_continues_under_its_own_header_and_begins_anew(tmp_path):
    """A run resumed at a later epoch appends under the header its log has (an older run's
    without the monitor columns keeps it); a run begun at epoch 0 writes the columns anew."""
    import csv

    from kinbi.learn.tracking import LOG_COLUMNS, EpochLog

    old = ("epoch", "step", "loss", "lr", "samples_per_s", "eval_success")
    (tmp_path / "log.csv").write_text(",".join(old) + "\r\n1,7,1.000000,1.000e-04,9.0,\r\n")
    log = EpochLog(tmp_path, start_epoch=1)
    log.row(2, 14, 0.5, 5e-5, 10.04, "0.250", {"monitor_loss": 0.4, "ema_monitor_loss": 0.3})
    log.close()
    rows = list(csv.reader((tmp_path / "log.csv").open()))
    assert rows == [list(old), ["1", "7", "1.000000", "1.000e-04", "9.0", ""],
                    ["2", "14", "0.500000", "5.000e-05", "10.0", "0.250"]]
    log = EpochLog(tmp_path, start_epoch=0)
    log.row(1, 7, 2.0, 1e-4, 8.0, "", {"monitor_loss": 0.4, "ema_monitor_loss": 0.3})
    log.close()
    assert list(csv.reader((tmp_path / "log.csv").open())) == [
        list(LOG_COLUMNS), ["1", "7", "2.000000", "1.000e-04", "8.0", "", "0.400000",
                            "0.300000"]]


class _FakeWandb:
    """The part of the ``wandb`` module the tracker uses, recording every call."""

    def __init__(self):
        self.inits: list[dict] = []
        self.logged: list[tuple[int, dict]] = []
        self.finished = 0
        fake = self

        class Run:
            def log(self, values, step):
                fake.logged.append((step, dict(values)))

            def finish(self):
                fake.finished += 1

        class Util:
            @staticmethod
            def generate_id():
                return "run0abc"

        self.Run, self.util = Run, Util

    def init(self, **kwargs):
        from pathlib import Path

        self.inits.append(kwargs)
        (Path(kwargs["dir"]) / "wandb").mkdir(exist_ok=True)  # as wandb.init(dir=...) does
        return self.Run()


def test_wandb_logs_the_same_scalars_offline_and_a_resume_continues_its_run(
        lift2, tmp_path, monkeypatch):
    import sys

    fake = _FakeWandb()
    monkeypatch.setitem(sys.modules, "wandb", fake)
    monkeypatch.delenv("WANDB_MODE", raising=False)
    out = tmp_path / "wb"
    r = train(TrainConfig(lift2, out, TINY, epochs=2, batch_size=16, log="wandb"),
              progress=False)
    (init,) = fake.inits
    assert init["mode"] == "offline" and init["dir"] == str(out) and init["resume"] == "allow"
    assert init["id"] == (out / "wandb_id").read_text().strip() == "run0abc"
    assert init["config"]["dataset_sha256"] and init["config"]["epochs"] == 2
    losses = [(s, v["train/loss"]) for s, v in fake.logged if "train/loss" in v]
    assert [s for s, _ in losses] == list(range(1, r["steps"] + 1))
    assert [v for _, v in losses] == pytest.approx(r["losses"], rel=1e-6)
    assert any("monitor/ema_loss" in v for _, v in fake.logged) and fake.finished == 1
    assert not (out / "tb").exists()
    train(TrainConfig(lift2, out, TINY, epochs=3, batch_size=16, log="wandb"),
          progress=False)  # resumed for a third epoch: the same W&B run, steps after it
    assert [i["id"] for i in fake.inits] == ["run0abc", "run0abc"]
    assert [s for s, v in fake.logged if "train/loss" in v][r["steps"]] == r["steps"] + 1


def test_wandb_without_the_extra_is_one_typed_error(lift2, tmp_path, monkeypatch):
    import sys

    from kinbi.exec.base import MissingExtraError

    monkeypatch.setitem(sys.modules, "wandb", None)  # import wandb raises ImportError
    with pytest.raises(MissingExtraError, match=r"pip install 'kinbi\[wandb\]'"):
        train(TrainConfig(lift2, tmp_path / "no", TINY, epochs=1, batch_size=16, log="wandb"),
              progress=False)


def test_a_wandb_run_killed_before_its_first_checkpoint_starts_again(lift2, tmp_path,
                                                                     monkeypatch):
    """W&B's files (out/wandb, out/wandb_id) are a run's own: a retry in the same --out is
    not refused as a folder of foreign files, and continues the same W&B run."""
    import sys

    from kinbi.learn.train import Trainer

    fake = _FakeWandb()
    monkeypatch.setitem(sys.modules, "wandb", fake)
    out = tmp_path / "wb"

    def killed(self, epoch, bar):
        raise KeyboardInterrupt
    with monkeypatch.context() as m:
        m.setattr(Trainer, "train_epoch", killed)
        config = TrainConfig(lift2, out, TINY, epochs=1, batch_size=16, log="wandb")
        with pytest.raises(KeyboardInterrupt):
            train(config, progress=False)
    assert not (out / "train_state.json").exists() and (out / "wandb_id").exists()
    assert fake.finished == 1  # the tracker closed on the way out
    train(config, progress=False)
    assert [i["id"] for i in fake.inits] == ["run0abc", "run0abc"] and fake.finished == 2
