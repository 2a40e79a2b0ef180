"""Flow Matching on R³ × SO(3) for pose actions (thesis 8.4.2–8.4.3, eq. 8.8–8.15).

A pose is the pair (p, R): position (..., 3) [m] and rotation (..., 3, 3), world frame.
Translation and rotation flow independently from a noise pose (p0, R0) to a target
(p1, R1) (eq. 8.8):

    p_t = t p1 + (1 − t) p0,        R_t = R0 Exp(t Log(R0ᵀ R1)),       t ∈ [0, 1].

Both velocities are expressed in the **local frame of the current pose** (eq. 8.13):

    u_r = Log(R0ᵀ R1)               (eq. 8.10; time independent — eq. 8.11 gives the same
                                     value Log(R_tᵀ R1) / (1 − t) by the identity
                                     R_tᵀ R1 = Exp((1 − t) Log(R0ᵀ R1)), eq. 8.12)
    u_p = R_tᵀ (p1 − p0)            (the constant world velocity of eq. 8.9 seen from R_t)

and the Euler update (eq. 8.15) maps u_p back to the world with the *current* rotation:

    p_{k+1} = p_k + R_k u_p Δt,     R_{k+1} = R_k Exp(u_r Δt),         Δt = t_{k+1} − t_k.

So the translation path stays the straight world-frame line of eq. 8.8: R_k R_kᵀ = I turns
the local u_p back into p1 − p0 whatever R_k is, as long as u_p is computed from the R_k
the step uses (as a trained model does, since it sees the current pose). The rotation path
is the geodesic: Exp(a u_r) Exp(b u_r) = Exp((a + b) u_r) for one fixed axis.

Times: :func:`integrate` evaluates the velocity at the start t_k of each interval, the time
of the pose it is given — the pairing (A_t, t) the model is trained on. (The listing of the
thesis iterates over 𝒯_inference without 0; for an exact field both read the same.)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

from kinbi.errors import ConfigError, InvalidTargetError
from kinbi.learn.lie_torch import random_rotation, so3_exp, so3_log

VelocityFn = Callable[[Tensor, Tensor, Tensor], tuple[Tensor, Tensor]]
"""(p (..., 3), R (..., 3, 3), t 0-dim tensor) -> local-frame (u_p (..., 3), u_r (..., 3))."""


def _check_pose(p: Tensor, R: Tensor, what: str) -> None:
    if p.shape[-1:] != (3,) or R.shape[-2:] != (3, 3) or p.shape[:-1] != R.shape[:-2]:
        raise InvalidTargetError(
            f"{what}: expected p (..., 3) and R (..., 3, 3) with equal batch dims, "
            f"got {tuple(p.shape)} and {tuple(R.shape)}")


def _time(t: Tensor | float, like: Tensor) -> Tensor:
    """t as a tensor of ``like``'s dtype/device, shape () or the batch dims (...)."""
    return torch.as_tensor(t, dtype=like.dtype, device=like.device)


def sample_noise_pose(shape: tuple[int, ...], generator: torch.Generator | None = None,
                      dtype: torch.dtype = torch.float32,
                      device: torch.device | str | None = None,
                      position_scale: float = 1.0) -> tuple[Tensor, Tensor]:
    """Noise pose (p0 (*shape, 3), R0 (*shape, 3, 3)): p0 ~ N(0, σ² I), R0 uniform on SO(3)."""
    p0 = position_scale * torch.randn(*shape, 3, generator=generator, dtype=dtype, device=device)
    R0 = random_rotation(shape, generator, dtype=dtype, device=device)
    return p0, R0


def interpolate(p0: Tensor, R0: Tensor, p1: Tensor, R1: Tensor,
                t: Tensor | float) -> tuple[Tensor, Tensor]:
    """Flow at time t, eq. 8.8: (p_t (..., 3), R_t (..., 3, 3)).

    p_t = t p1 + (1 − t) p0 (straight line in the world frame), R_t = R0 Exp(t Log(R0ᵀ R1))
    (geodesic). ``t`` is a float or a tensor of shape () or (...) (the batch dims).
    """
    p_t, R_t, _, _ = interpolate_with_target(p0, R0, p1, R1, t)
    return p_t, R_t


def target_velocity(p0: Tensor, R0: Tensor, p1: Tensor, R1: Tensor,
                    t: Tensor | float) -> tuple[Tensor, Tensor]:
    """Training targets, eq. 8.13, in the local frame of R_t: (u_p (..., 3), u_r (..., 3)).

    u_p = R_tᵀ (p1 − p0),  u_r = Log(R0ᵀ R1)  with R_t from :func:`interpolate`.
    """
    _, _, u_p, u_r = interpolate_with_target(p0, R0, p1, R1, t)
    return u_p, u_r


def interpolate_with_target(p0: Tensor, R0: Tensor, p1: Tensor, R1: Tensor,
                            t: Tensor | float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """(p_t, R_t) of :func:`interpolate` and (u_p, u_r) of :func:`target_velocity` at once
    (one Log and one Exp for both)."""
    _check_pose(p0, R0, "noise pose")
    _check_pose(p1, R1, "target pose")
    t = _time(t, p0)
    p_t = t[..., None] * p1 + (1.0 - t[..., None]) * p0
    u_r = so3_log(R0.transpose(-1, -2) @ R1)
    R_t = R0 @ so3_exp(t[..., None] * u_r)
    u_p = (R_t.transpose(-1, -2) @ (p1 - p0)[..., None]).squeeze(-1)
    return p_t, R_t, u_p, u_r


def velocity_to_target(p_t: Tensor, R_t: Tensor, p1: Tensor, R1: Tensor,
                       t: Tensor | float) -> tuple[Tensor, Tensor]:
    """The same field from the current pose alone (eq. 8.11 form), valid for t < 1.

    u_p = R_tᵀ (p1 − p_t) / (1 − t),  u_r = Log(R_tᵀ R1) / (1 − t). On the flow of eq. 8.8
    this equals :func:`target_velocity` (eq. 8.12); it is what a perfect model would output
    for the pose it is shown.
    """
    _check_pose(p_t, R_t, "current pose")
    _check_pose(p1, R1, "target pose")
    t = _time(t, p_t)
    if bool((t >= 1.0).any()):
        raise InvalidTargetError(f"velocity_to_target needs t < 1, got max t = {float(t.max())}")
    scale = 1.0 / (1.0 - t[..., None])
    Rt_T = R_t.transpose(-1, -2)
    u_p = scale * (Rt_T @ (p1 - p_t)[..., None]).squeeze(-1)
    u_r = scale * so3_log(Rt_T @ R1)
    return u_p, u_r


def euler_step(p: Tensor, R: Tensor, u_p: Tensor, u_r: Tensor,
               dt: Tensor | float) -> tuple[Tensor, Tensor]:
    """One Euler step, eq. 8.15, with local-frame velocities.

    p ← p + R u_p Δt,  R ← R Exp(u_r Δt); p, u_p, u_r (..., 3), R (..., 3, 3), Δt a float
    or a tensor of shape () or (...).
    """
    _check_pose(p, R, "pose")
    dt = _time(dt, p)[..., None]
    p_next = p + (R @ u_p[..., None]).squeeze(-1) * dt
    R_next = R @ so3_exp(u_r * dt)
    return p_next, R_next


class FlowPath(NamedTuple):
    """Result of :func:`integrate`."""

    p: Tensor
    """Final positions (..., 3) at t_K = 1."""
    R: Tensor
    """Final rotations (..., 3, 3) at t_K = 1."""
    p_path: Tensor
    """Positions at every schedule time (K + 1, ..., 3), p_path[0] = p0."""
    R_path: Tensor
    """Rotations at every schedule time (K + 1, ..., 3, 3), R_path[0] = R0."""


def integrate(p0: Tensor, R0: Tensor, velocity_fn: VelocityFn, schedule: Tensor) -> FlowPath:
    """Follow a velocity field from (p0, R0) over ``schedule`` (K + 1,) with eq. 8.15.

    For k = 0..K−1: (u_p, u_r) = velocity_fn(p_k, R_k, t_k), then one :func:`euler_step`
    with Δt = t_{k+1} − t_k. ``schedule`` must be increasing; e.g.
    :func:`kinbi.learn.schedules.exponential_flow_times`.
    """
    _check_pose(p0, R0, "initial pose")
    if schedule.ndim != 1 or schedule.numel() < 2:
        raise ConfigError(
            f"schedule must be 1-D with >= 2 times, got shape {tuple(schedule.shape)}")
    schedule = schedule.to(dtype=p0.dtype, device=p0.device)
    if bool((schedule[1:] <= schedule[:-1]).any()):
        raise ConfigError("schedule times must be strictly increasing")
    p, R = p0, R0
    ps, Rs = [p], [R]
    for k in range(schedule.numel() - 1):
        t_k = schedule[k]
        u_p, u_r = velocity_fn(p, R, t_k)
        p, R = euler_step(p, R, u_p, u_r, schedule[k + 1] - t_k)
        ps.append(p)
        Rs.append(R)
    return FlowPath(p, R, torch.stack(ps), torch.stack(Rs))


@dataclass(frozen=True)
class FlowLossWeights:
    """Weights of eq. 8.14 (thesis defaults w_p = 2, w_r = 1, w_grip = 2)."""

    position: float = 2.0
    rotation: float = 1.0
    gripper: float = 2.0

    def __post_init__(self) -> None:
        for name in ("position", "rotation", "gripper"):
            value = getattr(self, name)
            if not value >= 0.0:
                raise ConfigError(f"loss weight {name} must be >= 0, got {value}")


class FlowLoss(NamedTuple):
    """Result of :func:`pose_flow_loss`; the terms are unweighted means."""

    total: Tensor
    """w_p · position + w_r · rotation + w_grip · gripper (scalar)."""
    position: Tensor
    """Mean over poses of |u_p − û_p|² (scalar)."""
    rotation: Tensor
    """Mean over poses of |u_r − û_r|² (scalar)."""
    gripper: Tensor
    """Mean over poses of |q_grip − q̂_grip|² (scalar)."""


def pose_flow_loss(pred_u_p: Tensor, pred_u_r: Tensor, pred_grip: Tensor,
                   target_u_p: Tensor, target_u_r: Tensor, target_grip: Tensor,
                   weights: FlowLossWeights = FlowLossWeights(),
                   mask: Tensor | None = None) -> FlowLoss:
    """Loss of eq. 8.14: w_p |u_p − û_p|² + w_r |u_r − û_r|² + w_grip |q̃_grip − q̂_grip|².

    u_p, u_r: (..., 3); gripper: (...) or (..., G) — the gripper is predicted absolutely,
    not as a velocity. Squared norms are summed over the vector components and averaged over
    the poses (...); ``mask`` (...) bool, if given, averages only where True.
    """
    for name, a, b in (("u_p", pred_u_p, target_u_p), ("u_r", pred_u_r, target_u_r),
                       ("gripper", pred_grip, target_grip)):
        if a.shape != b.shape:
            raise InvalidTargetError(
                f"{name}: prediction {tuple(a.shape)} and target {tuple(b.shape)} differ")
    if pred_u_p.shape[-1:] != (3,) or pred_u_r.shape != pred_u_p.shape:
        raise InvalidTargetError(
            f"u_p and u_r must both be (..., 3), got {tuple(pred_u_p.shape)} and "
            f"{tuple(pred_u_r.shape)}")
    batch = pred_u_p.shape[:-1]
    if pred_grip.shape[:len(batch)] != batch:
        raise InvalidTargetError(
            f"gripper {tuple(pred_grip.shape)} must start with the pose dims {tuple(batch)}")
    e_p = ((pred_u_p - target_u_p) ** 2).sum(-1)  # (...)
    e_r = ((pred_u_r - target_u_r) ** 2).sum(-1)
    e_g = ((pred_grip - target_grip) ** 2).reshape(*batch, -1).sum(-1)
    if mask is None:
        terms = [e.mean() for e in (e_p, e_r, e_g)]
    else:
        if mask.shape != batch:
            raise InvalidTargetError(f"mask {tuple(mask.shape)} must be the pose dims {batch}")
        m = mask.to(e_p.dtype)
        n = m.sum().clamp(min=1.0)
        terms = [(e * m).sum() / n for e in (e_p, e_r, e_g)]
    position, rotation, gripper = terms
    total = weights.position * position + weights.rotation * rotation + weights.gripper * gripper
    return FlowLoss(total, position, rotation, gripper)
