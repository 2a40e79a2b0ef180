"""Where the pose policies' flow starts: the initial poses (thesis algorithms 8.5, 8.6).

Noise attached to the scene (``noise="tcp"``, the default). The initial poses are drawn
around each arm's current TCP pose (p_tcp, R_tcp) at the last observation step,

    p0 = p_tcp + σ_p R_tcp ε,   ε ~ N(0, I₃),   σ_p = :data:`POSITION_NOISE` = 0.1 m,
    R0 = R_tcp Exp(σ_r ω),      ω ~ N(0, I₃),   σ_r = :data:`ROTATION_NOISE` = 0.5 rad,

the same for training and sampling: the "RANDN(R³, SO(3))" of algorithms 8.5/8.6 as a
Gaussian in the TCP's frame and tangent space. (``ROTATION_NOISE = None`` draws
R0 = R_tcp U with U uniform on SO(3) instead: that flow must turn by up to π, its target
Log(R0ᵀ R1) jumps near π, and it trains markedly slower.)

A global transform T_δ of the scene maps (p0, R0) to T_δ (p0, R0) for the same ε, ω; with
the invariant network and local-frame velocities every Euler step commutes with T_δ, so the
whole sampler is equivariant: sample(T_δ · scene) = T_δ · sample(scene) for a fixed
generator (ActionFlow only).

``noise="thesis"`` draws the prior as algorithms 8.5/8.6 write it, RANDN(R³, SO(3)):
p0 ~ N(0, I₃) [m] in the world frame (:data:`THESIS_POSITION_NOISE`) and R0 uniform on
SO(3), for training and sampling. That prior does not move with the scene, so the sampler
is no longer equivariant (the network still is invariant).
"""

from __future__ import annotations

import torch
from torch import Tensor

from kinbi.learn.lie_torch import random_rotation, so3_exp
from kinbi.learn.noise import Generators, batch_generator, rows
from kinbi.learn.policies.pose_tokens import ARMS

POSITION_NOISE = 0.1
"""σ_p [m]: standard deviation of the initial positions around the TCP (in its frame)."""

ROTATION_NOISE: float | None = 0.5
"""σ_r [rad] of the initial rotations R0 = R_tcp Exp(σ_r ω), ω ~ N(0, I₃); None: uniform."""

THESIS_POSITION_NOISE = 1.0
"""σ [m] of the initial positions of ``noise="thesis"``: p0 ~ N(0, σ² I₃) in the world frame
(the thesis's RANDN(R³), standard normal in metres), with R0 uniform on SO(3)."""


def initial_poses(tcp_p: Tensor, tcp_R: Tensor, pred_horizon: int, noise: str,
                  generators: Generators) -> tuple[Tensor, Tensor]:
    """The initial poses (p0 (B, T_p, 2, 3), R0 (B, T_p, 2, 3, 3)) of the prior ``noise``
    (module doc) for the (left, right) TCPs tcp_p (B, 2, 3) [m], tcp_R (B, 2, 3, 3) at the
    last observation step; ``generators``: one for the batch or one per row
    (:mod:`kinbi.learn.noise`)."""
    B = tcp_p.shape[0]
    dtype, device = tcp_p.dtype, tcp_p.device
    per_row = rows(generators, B)
    if per_row is None:
        eps, U = _draws(B, pred_horizon, noise, batch_generator(generators), dtype)
    else:  # each row's ε then ω from its own generator
        draws = [_draws(1, pred_horizon, noise, g, dtype) for g in per_row]
        eps, U = (torch.cat(x) for x in zip(*draws, strict=True))
    eps, U = eps.to(device), U.to(device)
    if noise == "thesis":  # RANDN(R³, SO(3)) in the world frame
        return THESIS_POSITION_NOISE * eps, U
    R_tcp = tcp_R[:, None]  # (B, 1, 2, 3, 3)
    p0 = tcp_p[:, None] + POSITION_NOISE * (R_tcp @ eps[..., None]).squeeze(-1)
    return p0, R_tcp @ U


def _draws(B: int, pred_horizon: int, noise: str, generator: torch.Generator | None,
           dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    """ε (B, T_p, 2, 3) and U (B, T_p, 2, 3, 3) of :func:`initial_poses`, on the CPU."""
    eps = torch.randn(B, pred_horizon, ARMS, 3, generator=generator, dtype=dtype)
    if ROTATION_NOISE is None or noise == "thesis":
        return eps, random_rotation((B, pred_horizon, ARMS), generator, dtype=dtype)
    return eps, so3_exp(ROTATION_NOISE * torch.randn(B, pred_horizon, ARMS, 3,
                                                     generator=generator, dtype=dtype))
