"""Seeded noise for training and sampling, drawn on the CPU whatever the device.

Every random draw of a policy goes through :func:`normal` or :func:`integers`. The
generator argument is either one ``torch.Generator`` (or None: torch's global one) for the
whole batch, as in training, or a sequence of generators, one per row of the batch, as in
batched rollouts: row b is then drawn from ``generators[b]`` alone, so an episode's noise
does not depend on which other episodes share its batch. For one row both forms draw the
same numbers. Draws are made on the CPU with CPU generators and then moved to ``device``:
the same seed gives the same noise on every device.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import torch
from torch import Tensor

from kinbi.errors import ConfigError

Generators = torch.Generator | Sequence[torch.Generator] | None
"""One generator for the batch, None (torch's global generator), or one per row."""


def rows(generators: Generators, batch: int) -> list[torch.Generator] | None:
    """The per-row generators of ``generators`` for a batch of ``batch`` rows, or None when
    one generator (or the global one) draws the whole batch."""
    if generators is None or isinstance(generators, torch.Generator):
        return None
    gens = list(generators)
    if len(gens) != batch:
        raise ConfigError(f"{len(gens)} generators for a batch of {batch} rows (one per row)")
    return gens


def batch_generator(generators: Generators) -> torch.Generator | None:
    """``generators`` where :func:`rows` found no per-row ones: the batch's one generator,
    or None (torch's global one)."""
    return cast("torch.Generator | None", generators)


def normal(batch: int, shape: tuple[int, ...], generators: Generators,
           dtype: torch.dtype = torch.float32, device: torch.device | str | None = None
           ) -> Tensor:
    """Standard normal noise (batch, *shape) (see the module doc)."""
    per_row = rows(generators, batch)
    if per_row is None:
        x = torch.randn((batch, *shape), generator=batch_generator(generators), dtype=dtype)
    else:
        x = torch.stack([torch.randn(shape, generator=g, dtype=dtype) for g in per_row])
    return x if device is None else x.to(device)


def integers(low: int, high: int, batch: int, generators: Generators,
             device: torch.device | str | None = None) -> Tensor:
    """Integers uniform in [low, high) (batch,) (see the module doc)."""
    per_row = rows(generators, batch)
    if per_row is None:
        k = torch.randint(low, high, (batch,), generator=batch_generator(generators))
    else:
        k = torch.cat([torch.randint(low, high, (1,), generator=g) for g in per_row])
    return k if device is None else k.to(device)
