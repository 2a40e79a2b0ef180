"""What a study step's result depends on beyond its inputs: the machine and the libraries,
and a content hash of what the step produced, so that two runs of one cache key can be
compared step by step (datasets, then weights, then rollouts) from their records alone.

* :func:`machine`: CPU model and the instruction sets that change floating-point results
  (MKL, ATen and the C sampler pick kernels by them), thread count and library versions.
* :func:`dataset_sha256`: every array of a dataset file (and its ``env_args``), in name
  order: equal for bit-identical demonstrations whatever HDF5's layout or timestamps.
* :func:`rollouts_sha256`: an evaluation's per-episode seeds, outcomes, lengths and action
  hashes.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
from functools import cache
from pathlib import Path

import numpy as np

ISA_FLAGS = ("avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "amx_tile")
"""CPU flags reported: those that select other kernels in MKL, ATen, oneDNN or kinbi's C
sampler."""


@cache
def machine() -> dict:
    """CPU model, the :data:`ISA_FLAGS` it has, cores, and the versions of the libraries
    whose arithmetic the results depend on."""
    import mujoco
    import pinocchio
    import torch

    import kinbi

    model, flags = platform.processor() or platform.machine(), set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
                break
    except OSError:
        pass
    from kinbi.portable_math import PORTABLE_MATH_ENV, in_effect

    env = {k: os.environ[k] for k in (*PORTABLE_MATH_ENV, "ONEDNN_MAX_CPU_ISA",
                                      "OMP_NUM_THREADS", "KINBI_PORTABLE_MATH")
           if k in os.environ}
    return {"cpu": model, "isa": [f for f in ISA_FLAGS if f in flags], "cpus": os.cpu_count(),
            "torch_threads": torch.get_num_threads(), "env": env,
            "aten_capability": torch.backends.cpu.get_cpu_capability(),
            "portable_math": in_effect(),
            "versions": {"python": platform.python_version(), "numpy": np.__version__,
                         "torch": torch.__version__, "mujoco": mujoco.__version__,
                         "pinocchio": pinocchio.__version__, "kinbi": kinbi.__version__}}


def dataset_sha256(path: str | Path) -> str:
    """SHA-256 of every array in the dataset file (name, dtype, shape, bytes, in name order)
    and of its ``env_args``."""
    import h5py

    digest = hashlib.sha256()
    with h5py.File(path, "r") as f:
        digest.update(str(f["data"].attrs.get("env_args", "")).encode())
        names: list[str] = []
        f.visititems(lambda name, obj: names.append(name)
                     if isinstance(obj, h5py.Dataset) else None)
        for name in sorted(names):
            array = np.ascontiguousarray(f[name][()])
            digest.update(f"{name}{array.dtype}{array.shape}".encode())
            digest.update(array.tobytes())
    return digest.hexdigest()


def rollouts_sha256(record: dict) -> str:
    """SHA-256 of an evaluation's episodes (seeds, success, lengths, actions' hashes)."""
    episodes = {k: record.get(k) for k in ("seeds", "success", "lengths", "actions_sha256")}
    return hashlib.sha256(json.dumps(episodes, sort_keys=True).encode()).hexdigest()
