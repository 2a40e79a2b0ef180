"""Torch devices and training precision, named as on the command line.

``--device`` takes ``auto`` (the first CUDA GPU when one is usable, else the CPU), ``cpu``,
``cuda`` (= ``cuda:0``), ``cuda:N`` or ``mps``. :func:`resolve_device` turns the name into a
``torch.device`` and refuses one this machine does not have, naming those it has.

``--precision`` takes ``fp32`` or ``bf16`` (bfloat16 autocast of the forward pass, float32
master weights and optimiser state): :func:`autocast`.
"""

from __future__ import annotations

import contextlib
import re

import torch

from kinbi.errors import ConfigError

DEVICE_CHOICES = ("auto", "cpu", "cuda", "cuda:N", "mps")
PRECISIONS = ("fp32", "bf16")


class DeviceUnavailableError(ConfigError):
    """The asked-for torch device does not exist here; the message lists those that do."""


def available_devices() -> list[str]:
    """The devices torch can use on this machine: ``cpu``, ``cuda:0`` …, ``mps``."""
    out = ["cpu"]
    if torch.cuda.is_available():
        out += [f"cuda:{i}" for i in range(torch.cuda.device_count())]
    mps = getattr(torch.backends, "mps", None)
    if mps is not None and mps.is_available():
        out.append("mps")
    return out


def resolve_device(name: str | torch.device = "auto") -> torch.device:
    """``torch.device`` of a ``--device`` name (module doc); DeviceUnavailableError (a
    ConfigError) for a malformed name or a device this machine lacks."""
    if isinstance(name, torch.device):
        name = str(name)
    text = str(name).strip().lower()
    if text == "auto":
        return torch.device("cuda:0" if torch.cuda.is_available() else "cpu")
    if text == "cuda":
        text = "cuda:0"
    if not re.fullmatch(r"cpu|mps|cuda:\d+", text):
        raise DeviceUnavailableError(f"unknown device {name!r}; valid: "
                                     f"{', '.join(DEVICE_CHOICES)}")
    have = available_devices()
    if text not in have:
        raise DeviceUnavailableError(f"device {name!r} is not available here; available: "
                                     f"{', '.join(have)} (or auto)")
    return torch.device(text)


def check_precision(precision: str) -> str:
    """``precision`` if it is one of :data:`PRECISIONS`, else ConfigError."""
    if precision not in PRECISIONS:
        raise ConfigError(f"unknown precision {precision!r}; valid: {', '.join(PRECISIONS)}")
    return precision


def autocast(device: torch.device, precision: str) -> contextlib.AbstractContextManager:
    """bfloat16 autocast on ``device`` for ``precision == "bf16"``, else nothing."""
    if check_precision(precision) == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)
