"""The one place that chooses a sampler: :func:`make_sampler`."""

from __future__ import annotations

import warnings
from collections.abc import Callable

import torch

from kinbi.errors import ConfigError
from kinbi.learn.devices import resolve_device
from kinbi.learn.inference.base import (
    DEFAULT_OPTIONS,
    EagerSampler,
    Sampler,
    SamplerOptions,
)
from kinbi.learn.inference.compiled import CompiledSampler
from kinbi.learn.policies.base import Policy
from kinbi.learn.policies.registry import data_form, policy_kind


def make_sampler(policy: Policy, device: str | torch.device = "cpu",
                 options: SamplerOptions = DEFAULT_OPTIONS) -> Sampler:
    """The sampler for ``policy`` on ``device`` (moved there; ``auto``: CUDA if usable):

    1. A kind a C sampler runs (its registry entry's ``native_sampler``: every built-in
       kind), float32 on the CPU, ``options.native``: the C sampler of its data form
       (:func:`native_sampler`); where it cannot be built or does not fit the model, one
       :class:`NativeFallbackWarning` and on to 2.
    2. ``options.compile``: :class:`~kinbi.learn.inference.compiled.CompiledSampler`.
    3. Otherwise (a GPU, float64, ``native=False``, a fallback):
       :class:`~kinbi.learn.inference.base.EagerSampler`, the policy's own step.
    """
    from kinbi.learn.inference.native import NativeFallbackWarning
    from kinbi.learn.native.build import NativeUnavailableError

    device = resolve_device(device)
    policy.to(device)
    dtype = next(policy.parameters()).dtype
    if (options.native and policy_kind(policy.config.kind).native_sampler
            and device.type == "cpu" and dtype == torch.float32):
        try:
            return native_sampler(policy, options.native_threads)
        except NativeUnavailableError as exc:  # remembered by build.load: no rebuild
            warnings.warn(f"C sampler unavailable, using the torch sampler: {exc}",
                          NativeFallbackWarning, stacklevel=2)
        except ConfigError as exc:  # sizes the C sampler does not implement
            warnings.warn(f"C sampler not used for this model, using the torch sampler: "
                          f"{exc}", NativeFallbackWarning, stacklevel=2)
    if options.compile:
        return CompiledSampler(policy, device)
    return EagerSampler(policy, device)


NATIVE_KERNELS = {"pose": "actionflow_sampler", "vector": "vector_sampler"}
"""The C kernel (``kinbi/learn/native/<name>.c``) of each data form's C sampler."""


def expected_sampler(kind: str, device: str) -> str:
    """The sampler :func:`make_sampler` picks by default for a float32 policy of ``kind`` on
    ``device`` whose sizes its C sampler takes: ``native`` where the kind has a C sampler,
    the device is the CPU and the kernel builds here, else ``eager``."""
    from kinbi.learn.native.build import NativeUnavailableError, load

    entry = policy_kind(kind)
    kernel = NATIVE_KERNELS.get(entry.form.name)
    where = str(device).strip().lower().split(":")[0]  # a GPU named need not be here
    on_cpu = where == "cpu" or (where == "auto" and resolve_device(device).type == "cpu")
    if not entry.native_sampler or kernel is None or not on_cpu:
        return "eager"
    try:
        load(kernel)
    except NativeUnavailableError:
        return "eager"
    return "native"


def native_sampler(policy: Policy, threads: int = 1) -> Sampler:
    """The C sampler of ``policy``'s data form (its kernel: :data:`NATIVE_KERNELS`);
    ConfigError for a form none implements, NativeUnavailableError where the kernel cannot
    be built."""
    from kinbi.learn.inference.native import CFlowSampler
    from kinbi.learn.native.vector import CVectorSampler

    samplers: dict[str, Callable[[Policy, int], Sampler]] = {"pose": CFlowSampler,
                                                           "vector": CVectorSampler}
    form = data_form(policy).name
    if form not in samplers:
        raise ConfigError(f"no C sampler runs the {form!r} data form")
    return samplers[form](policy, threads)
