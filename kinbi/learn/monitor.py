"""The monitor losses: a trainer's raw and evaluated (EMA) weights measured after every
epoch on the same few windows with the same noise, whatever the run's seed, epoch or
length, so the two curves compare across epochs and runs (which the epoch-mean loss, other
batches and other noise every step, does only roughly)."""

from __future__ import annotations

import copy
from typing import Protocol

import torch
from torch import Tensor

from kinbi.learn.batches import normalised, to_device
from kinbi.learn.data import WindowDataset
from kinbi.learn.devices import autocast
from kinbi.learn.policies.base import Policy

MONITOR_BATCHES = 4
"""Batches of :class:`MonitorBatches` (at most; a smaller dataset gives fewer)."""

MONITOR_SEED = 20_011
"""Seed of the monitored windows and their noise: the same for every run of a dataset."""


class AveragedWeights(Protocol):
    """What :meth:`MonitorBatches.losses` reads of an average of the weights (a
    :class:`~kinbi.learn.ema.WeightEMA`, or the several-seeds trainer's one seed's)."""

    state: dict[str, Tensor]
    """The averaged ``state_dict``."""


class MonitorBatches:
    """A few fixed batches of training windows with fixed noise
    (:meth:`~kinbi.learn.policies.base.Policy.training_inputs`, drawn once), on which a
    trainer measures the loss of its raw and of its evaluated (EMA) weights after every
    epoch (module doc)."""

    def __init__(self, data: WindowDataset, batch_size: int, policy: Policy,
                 device: torch.device):
        g = torch.Generator().manual_seed(MONITOR_SEED)
        count = max(1, min(MONITOR_BATCHES, len(data) // batch_size))
        order = torch.randperm(len(data), generator=g)[:count * batch_size].tolist()
        self.inputs = []
        for i in range(count):
            rows = [data[j] for j in order[i * batch_size:(i + 1) * batch_size]]
            batch = to_device(normalised(torch.utils.data.default_collate(rows), data), device)
            self.inputs.append(policy.training_inputs(batch, g))
        self._shadow: Policy | None = None

    @torch.no_grad()
    def losses(self, policy: Policy, ema: AveragedWeights | None, precision: str = "fp32"
               ) -> dict[str, float]:
        """``monitor_loss`` (the raw weights) and ``ema_monitor_loss`` (the evaluated ones:
        the EMA, or the raw weights without one), means over the batches, dropout off.
        ``ema``: anything with the averaged ``state`` dict."""
        if ema is not None and self._shadow is None:  # a copy that holds the EMA weights
            self._shadow = copy.deepcopy(policy)
        was_training = policy.training
        policy.eval()
        device = next(policy.parameters()).device
        try:
            with autocast(device, precision):
                raw = [float(policy.training_loss(i)) for i in self.inputs]
                avg = raw
                if ema is not None:
                    assert self._shadow is not None  # made above when ema is given
                    self._shadow.load_state_dict(ema.state)
                    self._shadow.eval()
                    avg = [float(self._shadow.training_loss(i)) for i in self.inputs]
        finally:
            policy.train(was_training)
        return {"monitor_loss": sum(raw) / len(raw), "ema_monitor_loss": sum(avg) / len(avg)}
