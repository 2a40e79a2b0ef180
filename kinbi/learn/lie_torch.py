"""Batched SO(3) / SE(3) helpers in torch (float32 and float64, autograd-safe).

The torch counterpart of :mod:`kinbi.sim.lie` for the policies: every function takes any
number of leading batch dimensions ``...`` and broadcasts them. Conventions are kinbi's:

- rotation vectors are axis-angle ``w = θ·axis`` [rad], shape (..., 3);
- quaternions are **wxyz**, shape (..., 4);
- an SE(3) element is the pair ``(R, p)``: rotation (..., 3, 3) and translation (..., 3),
  acting on points as ``x ↦ R x + p``.

Small-angle branches use Taylor series with *safe* substitutes in the unused branch of
``torch.where``, so that values and gradients stay finite at θ = 0 (a NaN in the branch
that ``where`` discards would still poison the gradient).
"""

from __future__ import annotations

import torch
from torch import Tensor

_EXP_TAYLOR_THETA2 = 1e-6
"""Below this θ² the Taylor series of sin θ/θ and (1 − cos θ)/θ² is used (error ~θ⁶/5040)."""

_LOG_TAYLOR_THETA2 = 1e-8
"""Below this (3 − tr R) ≈ θ² the Taylor series of θ / (2 sin θ) is used."""

_LOG_NEAR_PI_COS = -0.9
"""Below this cos θ (θ ≳ 2.69 rad) the axis comes from the symmetric part of R."""


def hat(w: Tensor) -> Tensor:
    """Skew-symmetric matrix [w]× (..., 3, 3) of a vector w (..., 3), so [w]× x = w × x."""
    x, y, z = w.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack(
        [zero, -z, y,
         z, zero, -x,
         -y, x, zero], dim=-1).reshape(*w.shape[:-1], 3, 3)


def vee(W: Tensor) -> Tensor:
    """Inverse of :func:`hat` on the skew part: (..., 3, 3) -> (..., 3), ½(W − Wᵀ)∨."""
    return 0.5 * torch.stack(
        [W[..., 2, 1] - W[..., 1, 2],
         W[..., 0, 2] - W[..., 2, 0],
         W[..., 1, 0] - W[..., 0, 1]], dim=-1)


def so3_exp(w: Tensor) -> Tensor:
    """Exp: rotation vector (..., 3) -> rotation matrix (..., 3, 3) (Rodrigues).

    Exp(w) = I + A(θ) [w]× + B(θ) [w]×², θ = |w|, A = sin θ / θ, B = (1 − cos θ) / θ²,
    with B evaluated as ½ (sin(θ/2) / (θ/2))² (no cancellation) and both replaced by their
    Taylor series 1 − θ²/6 + θ⁴/120 and ½ − θ²/24 + θ⁴/720 for θ² < 1e-6.
    """
    theta2 = (w * w).sum(-1)  # (...,)
    small = theta2 < _EXP_TAYLOR_THETA2
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    half = 0.5 * theta
    A = torch.where(small, 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0, torch.sin(theta) / theta)
    B = torch.where(small, 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0,
                    0.5 * (torch.sin(half) / half) ** 2)
    K = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(K.shape)
    return eye + A[..., None, None] * K + B[..., None, None] * (K @ K)


def so3_log(R: Tensor) -> Tensor:
    """Log: rotation matrix (..., 3, 3) -> rotation vector (..., 3) with angle θ in [0, π].

    θ = atan2(|s|, c) with s = vee(R) = sin θ · axis and c = (tr R − 1) / 2; atan2 stays
    well conditioned at both ends, unlike acos near 0 and π. Three regimes:

    - θ ≈ 0 (3 − tr R < 1e-8): w = (1 + θ²/6) s, the Taylor series of θ / sin θ with
      θ² ≈ 3 − tr R;
    - generic: w = θ / sin θ · s;
    - θ near π (c < −0.9): s is tiny and ill-conditioned as a direction, so the axis is read
      from the symmetric part, a aᵀ = (½(R + Rᵀ) − c I) / (1 − c), taking the column of the
      largest diagonal entry; its sign is chosen to agree with s (at θ = π exactly, both
      signs are valid logs).
    """
    s = vee(R)  # (..., 3) = sin θ · axis
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    c = 0.5 * (tr - 1.0)
    s_norm2 = (s * s).sum(-1)
    small = (3.0 - tr) < _LOG_TAYLOR_THETA2
    near_pi = c < _LOG_NEAR_PI_COS
    s_norm = torch.sqrt(torch.where(small, torch.ones_like(s_norm2), s_norm2))
    theta = torch.atan2(s_norm, c)  # (...,) in [0, π]

    # θ ≈ 0 and generic: w = θ / sin θ · s
    generic = ~(small | near_pi)
    sin_safe = torch.where(generic, s_norm, torch.ones_like(s_norm))
    theta2_taylor = torch.clamp(3.0 - tr, min=0.0)
    factor = torch.where(small, 1.0 + theta2_taylor / 6.0, theta / sin_safe)
    w_regular = factor[..., None] * s

    # θ near π: axis from the symmetric part
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    one_minus_c = torch.where(near_pi, 1.0 - c, torch.ones_like(c))
    M = (0.5 * (R + R.transpose(-1, -2)) - c[..., None, None] * eye) / one_minus_c[..., None, None]
    diag = torch.diagonal(M, dim1=-2, dim2=-1)  # (..., 3)
    k = diag.argmax(-1, keepdim=True)  # (..., 1)
    col = torch.gather(M, -1, k[..., None].expand(*M.shape[:-1], 1)).squeeze(-1)  # (..., 3)
    d = torch.gather(diag, -1, k).squeeze(-1)
    d_safe = torch.where(near_pi, d, torch.ones_like(d)).clamp(min=1e-12)
    axis = col / torch.sqrt(d_safe)[..., None]
    sign = torch.where((axis * s).sum(-1) < 0, -torch.ones_like(c), torch.ones_like(c))
    w_pi = (sign * theta)[..., None] * axis

    return torch.where(near_pi[..., None], w_pi, w_regular)


def quat_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrix (..., 3, 3) of a wxyz quaternion (..., 4); q is normalised first."""
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
         2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
         2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        dim=-1).reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat(R: Tensor) -> Tensor:
    """Unit wxyz quaternion (..., 4) of a rotation matrix (..., 3, 3), with w ≥ 0.

    Shepperd's method: of the four algebraically equal solutions (each dividing by one of
    4w², 4x², 4y², 4z²) the one with the largest divisor is taken, then normalised and
    flipped so that w ≥ 0 (at w = 0, a 180° rotation, both signs describe R).
    """
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # 4w², 4x², 4y², 4z² (..., 4)
    sq = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                      1 - m00 + m11 - m22, 1 - m00 - m11 + m22], dim=-1)
    # candidate k is (4 q_k) · q; rows: w, x, y, z largest  -> (..., 4, 4)
    cand = torch.stack([
        torch.stack([sq[..., 0], m21 - m12, m02 - m20, m10 - m01], dim=-1),
        torch.stack([m21 - m12, sq[..., 1], m10 + m01, m02 + m20], dim=-1),
        torch.stack([m02 - m20, m10 + m01, sq[..., 2], m21 + m12], dim=-1),
        torch.stack([m10 - m01, m02 + m20, m21 + m12, sq[..., 3]], dim=-1),
    ], dim=-2)
    best = sq.argmax(-1)  # (...,)
    q = torch.gather(cand, -2, best[..., None, None].expand(*cand.shape[:-2], 1, 4)).squeeze(-2)
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def random_rotation(shape: tuple[int, ...], generator: torch.Generator | None = None,
                    dtype: torch.dtype = torch.float32,
                    device: torch.device | str | None = None) -> Tensor:
    """Uniform (Haar) random rotations (*shape, 3, 3).

    A Gaussian vector in R⁴ normalised to the unit sphere is a uniform unit quaternion, and
    the double cover S³ → SO(3) maps it to a uniform rotation. The same seeded ``generator``
    gives the same rotations (drawn on the CPU, then moved to ``device``).
    """
    q = torch.randn(*shape, 4, generator=generator, dtype=dtype)
    if device is not None:
        q = q.to(device)
    return quat_to_matrix(q)


def se3_inverse(R: Tensor, p: Tensor) -> tuple[Tensor, Tensor]:
    """(R, p)⁻¹ = (Rᵀ, −Rᵀ p); R (..., 3, 3), p (..., 3)."""
    Rt = R.transpose(-1, -2)
    return Rt, -(Rt @ p[..., None]).squeeze(-1)


def se3_apply(R: Tensor, p: Tensor, x: Tensor) -> Tensor:
    """(R, p) · x = R x + p for points x (..., 3); R (..., 3, 3), p (..., 3) broadcast."""
    return (R @ x[..., None]).squeeze(-1) + p


def se3_compose(R1: Tensor, p1: Tensor, R2: Tensor, p2: Tensor) -> tuple[Tensor, Tensor]:
    """(R1, p1) · (R2, p2) = (R1 R2, R1 p2 + p1); all with broadcastable leading dims."""
    return R1 @ R2, (R1 @ p2[..., None]).squeeze(-1) + p1
