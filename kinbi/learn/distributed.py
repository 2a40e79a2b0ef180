"""Data-parallel training's process group (``torchrun``) and the check that its ranks agree.

Started by ``torchrun`` (the environment variables ``RANK``, ``WORLD_SIZE`` and
``LOCAL_RANK`` set), a trainer joins a process group (:func:`join_process_group`: NCCL on
CUDA, gloo on the CPU); every rank then holds the same weights, which
:func:`weights_digest` lets a test compare (``KINBI_RANK_DIGEST``, :mod:`kinbi.learn.train`).
"""

from __future__ import annotations

import hashlib
import os

import torch

from kinbi.errors import ConfigError


def join_process_group(backend: str = "gloo") -> tuple[int, int, bool]:
    """(rank, world size, whether this call started the process group): joins a
    ``backend`` group when torchrun's environment variables are set (world size 1
    otherwise, no group)."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size(), False
    if not all(k in os.environ for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK")) \
            or int(os.environ["WORLD_SIZE"]) < 2:
        return 0, 1, False
    if not dist.is_available():
        raise ConfigError("WORLD_SIZE > 1 but this torch build has no torch.distributed")
    dist.init_process_group(backend)
    return dist.get_rank(), dist.get_world_size(), True


def leave_process_group() -> None:
    """Destroy the process group :func:`join_process_group` started."""
    import torch.distributed as dist

    dist.destroy_process_group()


def weights_digest(module: torch.nn.Module) -> str:
    """SHA-256 (hex) of ``module``'s state: every name and its tensor's bytes, in name
    order."""
    h = hashlib.sha256()
    for k, v in sorted(module.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().contiguous().cpu().numpy().tobytes())
    return h.hexdigest()
