"""What a trainer feeds its policy each epoch: the seeded data order and noise, one rank's
share of the shuffled batches, and the windows kept on an accelerator.

Determinism: epoch e of seed s draws its data order from the generator seeded with
``100 003 s + e`` and its noise from ``100 003 s + e + 7919 + 1 000 003 r`` on rank r
(:func:`epoch_generators`), so a run resumed at an epoch boundary draws what the
uninterrupted run drew, and every rank draws the same order.
"""

from __future__ import annotations

from typing import Literal, overload

import torch

from kinbi.errors import ConfigError
from kinbi.learn.data import WindowDataset

RESIDENT_FRACTION = 0.25
"""The whole training set moves to an accelerator when it takes at most this fraction of
the device's free memory."""


def epoch_generators(seed: int, epoch: int, rank: int = 0
                     ) -> tuple[torch.Generator, torch.Generator]:
    """(data order, noise) generators of ``epoch`` (0-based) of a run of ``seed`` on
    ``rank`` (module doc; rank 0's noise is the single-process run's)."""
    order = torch.Generator().manual_seed(seed * 100_003 + epoch)
    noise = torch.Generator().manual_seed(seed * 100_003 + epoch + 7919 + rank * 1_000_003)
    return order, noise


def to_device(batch: dict[str, torch.Tensor], device: torch.device
              ) -> dict[str, torch.Tensor]:
    """``batch`` on ``device`` (the same dict on the CPU; asynchronous copies otherwise)."""
    if device.type == "cpu":
        return batch
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def normalised(batch: dict, dataset: WindowDataset) -> dict:
    """``batch`` normalised by ``dataset``'s statistics, in its data form."""
    return dataset.form.normalise(batch, dataset.normalizer)


class RankBatches(torch.utils.data.Sampler):
    """One rank's share of the batches of a seeded shuffle (data-parallel training).

    The global batches are those of ``DataLoader(shuffle=True, drop_last=True,
    generator=generator)``; rank ``rank`` of ``world`` gets rows ``[rank b, (rank + 1) b)``
    of each, ``b = batch_size // world``. With ``world = 1`` the batches are the
    DataLoader's own, provided the DataLoader is given the same ``generator`` (it draws its
    base seed from it before the shuffle).
    """

    def __init__(self, data, batch_size: int, rank: int, world: int,
                 generator: torch.Generator):
        if batch_size % world:
            raise ConfigError(f"batch_size {batch_size} is not divisible by the world size "
                              f"{world} (the global batch is split evenly across ranks)")
        self.batches = torch.utils.data.BatchSampler(
            torch.utils.data.RandomSampler(data, generator=generator), batch_size, True)
        self.rank, self.per_rank = rank, batch_size // world

    def __len__(self) -> int:
        return len(self.batches)

    def __iter__(self):
        lo = self.rank * self.per_rank
        for batch in self.batches:
            yield batch[lo:lo + self.per_rank]


class ResidentWindows:
    """Every window of a dataset, normalised, stacked as tensors on one device; batches are
    index lookups there (no per-sample collation, no host-to-device copy per step)."""

    def __init__(self, tensors: dict[str, torch.Tensor]):
        self.tensors = tensors

    def batches(self, sampler: RankBatches, order: torch.Generator):
        """The batches of ``sampler``, drawing from ``order`` exactly what a DataLoader with
        ``generator=order`` draws (its base seed first), so the data order is the same."""
        torch.empty((), dtype=torch.int64).random_(generator=order)
        device = next(iter(self.tensors.values())).device
        for rows in sampler:
            index = torch.as_tensor(rows, device=device)
            yield {k: v.index_select(0, index) for k, v in self.tensors.items()}


@overload
def resident_windows(data: WindowDataset, device: torch.device,
                     force: Literal[True]) -> ResidentWindows: ...


@overload
def resident_windows(data: WindowDataset, device: torch.device,
                     force: bool = False) -> ResidentWindows | None: ...


def resident_windows(data: WindowDataset, device: torch.device,
                     force: bool = False) -> ResidentWindows | None:
    """:class:`ResidentWindows` of ``data`` on ``device`` when they fit (see
    :data:`RESIDENT_FRACTION`; ``force``: always), else None (batches then move to the device
    one by one, from pinned memory on CUDA)."""
    first = data[0]
    nbytes = len(data) * sum(v.numel() * v.element_size() for v in first.values())
    if not force:
        if device.type != "cuda":
            return None
        free, _ = torch.cuda.mem_get_info(device)
        if nbytes > RESIDENT_FRACTION * free:
            return None
    loader = torch.utils.data.DataLoader(data, batch_size=4096, shuffle=False)
    parts = [normalised(b, data) for b in loader]
    return ResidentWindows({k: torch.cat([p[k] for p in parts]).to(device) for k in first})


def epoch_batches(data: WindowDataset, sampler: RankBatches, order: torch.Generator,
                  device: torch.device, resident: ResidentWindows | None):
    """The normalised batches of ``sampler`` on ``device``: looked up in ``resident``, or
    collated by a DataLoader (``generator=order``; pinned memory on CUDA) and moved."""
    if resident is not None:
        return resident.batches(sampler, order)
    return (to_device(normalised(b, data), device) for b in torch.utils.data.DataLoader(
        data, batch_sampler=sampler, generator=order, pin_memory=device.type == "cuda"))
