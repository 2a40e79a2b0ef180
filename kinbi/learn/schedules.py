"""Time schedules of the generative policies and the DDIM update (thesis 8.2–8.3).

Flow Matching (Flow, ActionFlow, noIPA):

- training times are the linear grid 𝒯_train = {0, 1/N, 2/N, …, 1} with N = 100 steps;
- inference uses an exponential subset 𝒯_inference ⊂ 𝒯_train of K steps with t_0 = 0,
  t_K = 1 and steps that shrink as t → 1 (:func:`exponential_flow_times`).

Diffusion Policy: the cosine noise schedule ᾱ_t of Nichol & Dhariwal (2021) over T = 100
steps, the closed-form forward process (eq. 8.1, :func:`diffuse`) and the deterministic DDIM
update from step t to any earlier step τ (eq. 8.3, :func:`ddim_step`).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from kinbi.errors import ConfigError

FLOW_TRAIN_STEPS = 100
"""Number of steps N of the linear flow training grid."""

FLOW_EXP_RATE = 3.0
"""Default rate λ of the exponential inference schedule (first/last ideal step = e^{λ(K−1)/K})."""

DIFFUSION_STEPS = 100
"""Number of diffusion steps T of the cosine schedule."""


def linear_flow_times(steps: int = FLOW_TRAIN_STEPS, dtype: torch.dtype = torch.float32,
                      device: torch.device | str | None = None) -> Tensor:
    """𝒯_train = {k / N : k = 0..N} (N + 1,): t ∈ {0, 0.01, …, 1} for N = 100."""
    if steps < 1:
        raise ConfigError(f"flow training steps must be >= 1, got {steps}")
    return torch.arange(steps + 1, dtype=torch.float64, device=device).div(steps).to(dtype)


def sample_flow_times(shape: tuple[int, ...], generator: torch.Generator | None = None,
                      steps: int = FLOW_TRAIN_STEPS, dtype: torch.dtype = torch.float32,
                      device: torch.device | str | None = None) -> Tensor:
    """t ~ Uniform(𝒯_train) of the given shape: k / N with k uniform in {0, …, N}."""
    if steps < 1:
        raise ConfigError(f"flow training steps must be >= 1, got {steps}")
    # drawn on the CPU (the generator's device), then moved: the same draws on any device
    k = torch.randint(0, steps + 1, shape, generator=generator)
    return (k.to(torch.float64) / steps).to(dtype=dtype, device=device)


def exponential_flow_indices(k_steps: int, train_steps: int = FLOW_TRAIN_STEPS,
                             rate: float = FLOW_EXP_RATE) -> list[int]:
    """Grid indices n_0 = 0 < n_1 < … < n_K = N of the exponential inference schedule.

    The ideal (continuous) schedule has geometrically shrinking steps,

        t_k = (1 − r^k) / (1 − r^K),  r = exp(−λ / K),  k = 0..K,

    so Δt_k ∝ r^k: the first step is e^{λ(K−1)/K} times the last. To stay a subset of the
    training grid, the steps are whole numbers of training steps d_k = n_k − n_{k−1},
    chosen one after another: with R grid steps and m schedule steps left, d_k is the
    geometric share round(R (1 − r) / (1 − r^m)) of what remains, clamped to
    [⌈R / m⌉, min(d_{k−1}, R − m + 1)]. The clamp keeps every step ≥ 1 and the steps
    non-increasing (larger steps first) and always leaves a feasible remainder.
    """
    if train_steps < 1:
        raise ConfigError(f"flow training steps must be >= 1, got {train_steps}")
    if not 1 <= k_steps <= train_steps:
        raise ConfigError(
            f"inference steps must be in [1, {train_steps}] (the training steps), got {k_steps}")
    if not (math.isfinite(rate) and rate > 0):
        raise ConfigError(f"exponential schedule rate must be finite and > 0, got {rate}")
    r = math.exp(-rate / k_steps)
    indices = [0]
    remaining, prev = train_steps, train_steps
    for m in range(k_steps, 0, -1):
        share = round(remaining * (1.0 - r) / (1.0 - r ** m))
        lo, hi = -(-remaining // m), min(prev, remaining - m + 1)
        d = min(max(share, lo), hi)
        indices.append(indices[-1] + d)
        remaining -= d
        prev = d
    return indices


def exponential_flow_times(k_steps: int, train_steps: int = FLOW_TRAIN_STEPS,
                           rate: float = FLOW_EXP_RATE, dtype: torch.dtype = torch.float32,
                           device: torch.device | str | None = None) -> Tensor:
    """𝒯_inference (K + 1,): t_0 = 0 < … < t_K = 1, a subset of 𝒯_train with shrinking steps.

    See :func:`exponential_flow_indices` for the formula; t_k = n_k / N.
    """
    n = torch.tensor(exponential_flow_indices(k_steps, train_steps, rate),
                     dtype=torch.float64, device=device)
    return (n / train_steps).to(dtype)


def cosine_alpha_bar(steps: int = DIFFUSION_STEPS, s: float = 0.008, max_beta: float = 0.999,
                     dtype: torch.dtype = torch.float64,
                     device: torch.device | str | None = None) -> Tensor:
    """Cosine schedule ᾱ_t for t = 0..T (T + 1,), ᾱ_0 = 1 (Nichol & Dhariwal 2021).

    f(t) = cos²(π/2 · (t/T + s) / (1 + s)); β_t = min(1 − f(t) / f(t−1), β_max) for
    t = 1..T; ᾱ_t = ∏_{i≤t} (1 − β_i) = ∏ α_i (thesis eq. 8.1). Clipping β at 0.999 keeps
    ᾱ_T > 0 (without it f(T) = 0 would make the last step singular).
    """
    if steps < 1:
        raise ConfigError(f"diffusion steps must be >= 1, got {steps}")
    if not 0.0 < max_beta < 1.0:
        raise ConfigError(f"max_beta must be in (0, 1), got {max_beta}")
    t = torch.arange(steps + 1, dtype=torch.float64, device=device) / steps
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    betas = torch.clamp(1.0 - f[1:] / f[:-1], max=max_beta)
    alpha_bar = torch.cat([torch.ones(1, dtype=torch.float64, device=device),
                           torch.cumprod(1.0 - betas, dim=0)])
    return alpha_bar.to(dtype)


def ddim_timesteps(k_steps: int, train_steps: int = DIFFUSION_STEPS) -> list[int]:
    """Descending DDIM inference steps t_K > … > t_1 ⊂ {1..T}, evenly spaced, t_K = T.

    t_j = round(j T / K); the sampler steps t_j → t_{j−1} and finally t_1 → 0 (ᾱ_0 = 1,
    the clean sample).
    """
    if not 1 <= k_steps <= train_steps:
        raise ConfigError(
            f"DDIM steps must be in [1, {train_steps}] (the diffusion steps), got {k_steps}")
    return [round(j * train_steps / k_steps) for j in range(k_steps, 0, -1)]


def diffuse(a0: Tensor, eps: Tensor, alpha_bar_t: Tensor | float) -> Tensor:
    """Forward process, eq. 8.1: a_t = √ᾱ_t a_0 + √(1 − ᾱ_t) ε.

    ``alpha_bar_t`` is a float or a tensor broadcastable to ``a0`` (e.g. (B, 1, 1)).
    """
    ab = torch.as_tensor(alpha_bar_t, dtype=a0.dtype, device=a0.device)
    return ab.sqrt() * a0 + (1.0 - ab).sqrt() * eps


def ddim_step(a_t: Tensor, eps_hat: Tensor, alpha_bar_t: Tensor | float,
              alpha_bar_tau: Tensor | float, clip: float | None = None) -> Tensor:
    """Deterministic DDIM update, eq. 8.3: a_t -> a_τ for any τ < t.

    â_0 = (a_t − √(1 − ᾱ_t) ε̂) / √ᾱ_t;  a_τ = √ᾱ_τ â_0 + √(1 − ᾱ_τ) ε̂.
    With the true noise ε̂ = ε this lands exactly on the forward process at τ.

    ``clip``: clamp â_0 to [−clip, clip] (the data's normalised range) and use the ε̂ that
    is consistent with the clamped â_0, ε̂ = (a_t − √ᾱ_t â_0) / √(1 − ᾱ_t), as Diffusion
    Policy's sampler does. Needed at the first step: the cosine schedule ends at
    ᾱ_T ≈ 2.4e-7, so â_0 amplifies an error of ε̂ by 1 / √ᾱ_T ≈ 2000.
    """
    ab_t = torch.as_tensor(alpha_bar_t, dtype=a_t.dtype, device=a_t.device)
    ab_tau = torch.as_tensor(alpha_bar_tau, dtype=a_t.dtype, device=a_t.device)
    a0_hat = (a_t - (1.0 - ab_t).sqrt() * eps_hat) / ab_t.sqrt()
    if clip is not None:
        a0_hat = a0_hat.clamp(-clip, clip)
        eps_hat = (a_t - ab_t.sqrt() * a0_hat) / (1.0 - ab_t).clamp_min(1e-12).sqrt()
    return ab_tau.sqrt() * a0_hat + (1.0 - ab_tau).sqrt() * eps_hat
