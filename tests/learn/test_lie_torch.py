"""Torch SO(3)/SE(3) helpers against Pinocchio and kinbi.sim.lie, near 0 and near π."""

import math

import numpy as np
import pinocchio as pin
import pytest
import torch

from kinbi.learn.lie_torch import (
    hat,
    matrix_to_quat,
    quat_to_matrix,
    random_rotation,
    se3_apply,
    se3_compose,
    se3_inverse,
    so3_exp,
    so3_log,
    vee,
)
from kinbi.sim import lie

F64 = torch.float64


def _rotvecs(n: int, angles: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """(n, 3) rotation vectors with random axes and the given angles (n,)."""
    axis = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=F64), dim=-1)
    return axis * angles[:, None]


def _angle_sets(g: torch.Generator, n: int = 200) -> dict[str, torch.Tensor]:
    u = lambda: torch.rand(n, generator=g, dtype=F64)  # noqa: E731
    return {
        "generic": u() * math.pi,
        "near_0": 10.0 ** (-1.0 - 11.0 * u()),  # 1e-12 .. 1e-1
        "zero": torch.zeros(n, dtype=F64),
        # Pinocchio takes θ = acos((tr R − 1) / 2), whose error grows like 1e-16 / (π − θ):
        # ~6e-11 at π − 1e-6, so the comparison stops at π − 1e-5
        "near_pi": math.pi - 10.0 ** (-1.0 - 4.0 * u()),  # π − (1e-5 .. 1e-1)
    }


@pytest.mark.parametrize("regime", ["generic", "near_0", "zero", "near_pi"])
def test_exp_and_log_agree_with_pinocchio(regime):
    g = torch.Generator().manual_seed(7)
    w = _rotvecs(200, _angle_sets(g)[regime], g)
    R = so3_exp(w)
    R_pin = np.stack([pin.exp3(x) for x in w.numpy()])
    assert np.abs(R.numpy() - R_pin).max() < 1e-10
    log_t = so3_log(torch.from_numpy(R_pin)).numpy()
    log_pin = np.stack([pin.log3(x) for x in R_pin])
    assert np.abs(log_t - log_pin).max() < 1e-10
    assert np.abs(log_t - w.numpy()).max() < 1e-10  # and both recover the input


def test_log_stays_exact_very_near_pi():
    """atan2(|vee R|, (tr R − 1) / 2) keeps the angle exact where acos loses digits."""
    g = torch.Generator().manual_seed(8)
    delta = 10.0 ** (-5.0 - 4.0 * torch.rand(200, generator=g, dtype=F64))  # 1e-9 .. 1e-5
    w = _rotvecs(200, math.pi - delta, g)
    R = torch.from_numpy(np.stack([pin.exp3(x) for x in w.numpy()]))
    assert (so3_log(R) - w).abs().max() < 1e-12


def test_log_at_exactly_pi_is_a_valid_log():
    """At θ = π, w and −w are both logs; ours has |w| = π and Exp(w) = R."""
    g = torch.Generator().manual_seed(3)
    w = _rotvecs(100, torch.full((100,), math.pi, dtype=F64), g)
    R = so3_exp(w)
    log = so3_log(R)
    assert torch.allclose(log.norm(dim=-1), torch.full((100,), math.pi, dtype=F64), atol=1e-10)
    assert (so3_exp(log) - R).abs().max() < 1e-10
    log_pin = np.stack([pin.log3(x) for x in R.numpy()])
    up_to_sign = np.minimum(np.abs(log.numpy() - log_pin).max(-1),
                            np.abs(log.numpy() + log_pin).max(-1))
    assert up_to_sign.max() < 1e-10


@pytest.mark.parametrize("dtype,tol", [(torch.float32, 5e-6), (torch.float64, 1e-12)])
def test_round_trips_in_both_dtypes(dtype, tol):
    g = torch.Generator().manual_seed(11)
    R = random_rotation((500,), g, dtype=dtype)
    assert R.dtype == dtype
    assert (so3_exp(so3_log(R)) - R).abs().max() < tol
    assert (quat_to_matrix(matrix_to_quat(R)) - R).abs().max() < tol
    w = so3_log(R)
    assert (so3_log(so3_exp(w)) - w).abs().max() < 10 * tol


def test_hat_is_cross_product_and_vee_inverts_it():
    g = torch.Generator().manual_seed(0)
    w, x = torch.randn(2, 50, 3, generator=g, dtype=F64)
    assert torch.allclose((hat(w) @ x[..., None]).squeeze(-1), torch.linalg.cross(w, x))
    assert torch.allclose(vee(hat(w)), w)


def test_quaternions_match_kinbi_numpy_helpers_wxyz():
    g = torch.Generator().manual_seed(5)
    q = torch.randn(300, 4, generator=g, dtype=F64)
    R = quat_to_matrix(q)
    R_np = np.stack([lie.quat_to_matrix(x) for x in q.numpy()])
    assert np.abs(R.numpy() - R_np).max() < 1e-12
    q_back = matrix_to_quat(R)
    q_np = np.stack([lie.matrix_to_quat(x) for x in R_np])
    assert (q_back[:, 0] >= 0).all()
    assert np.abs(q_back.numpy() - q_np).max() < 1e-12
    q_unit = torch.nn.functional.normalize(q, dim=-1)
    q_unit = torch.where(q_unit[:, :1] < 0, -q_unit, q_unit)
    assert (q_back - q_unit).abs().max() < 1e-12
    # wxyz: a rotation of θ about z is (cos θ/2, 0, 0, sin θ/2)
    Rz = so3_exp(torch.tensor([0.0, 0.0, 0.8], dtype=F64))
    assert torch.allclose(matrix_to_quat(Rz),
                          torch.tensor([math.cos(0.4), 0, 0, math.sin(0.4)], dtype=F64))


def test_matrix_to_quat_is_stable_for_every_largest_component():
    """180° turns about x, y, z and diagonal axes (w = 0) round-trip exactly."""
    axes = torch.tensor([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 1, 1]], dtype=F64)
    R = so3_exp(math.pi * torch.nn.functional.normalize(axes, dim=-1))
    assert (quat_to_matrix(matrix_to_quat(R)) - R).abs().max() < 1e-12


def test_random_rotations_are_proper_and_reproducible():
    R = random_rotation((4, 250), torch.Generator().manual_seed(42), dtype=F64)
    assert R.shape == (4, 250, 3, 3)
    eye = torch.eye(3, dtype=F64)
    assert (R.transpose(-1, -2) @ R - eye).abs().max() < 1e-12
    assert (torch.linalg.det(R) - 1).abs().max() < 1e-12
    again = random_rotation((4, 250), torch.Generator().manual_seed(42), dtype=F64)
    assert torch.equal(R, again)
    other = random_rotation((4, 250), torch.Generator().manual_seed(43), dtype=F64)
    assert not torch.equal(R, other)
    # uniform: E[R] = 0 (a biased sampler, e.g. uniform Euler angles, is not centred)
    big = random_rotation((20000,), torch.Generator().manual_seed(1), dtype=F64)
    assert big.mean(0).abs().max() < 0.02


def test_gradients_are_finite_at_zero_and_pi():
    w = torch.zeros(3, dtype=F64, requires_grad=True)
    R = so3_exp(w)
    (R * torch.arange(9, dtype=F64).reshape(3, 3)).sum().backward()
    assert torch.isfinite(w.grad).all()
    # d Exp(w) / dw at 0 is [e_k]×: the weighted sum picks the skew part of the weights
    assert torch.allclose(w.grad, torch.tensor([2.0, -4.0, 2.0], dtype=F64))
    for R0 in (torch.eye(3, dtype=F64), so3_exp(torch.tensor([math.pi, 0, 0], dtype=F64)),
               so3_exp(torch.tensor([1e-9, 0, 0], dtype=F64))):
        R0 = R0.clone().requires_grad_(True)
        so3_log(R0).sum().backward()
        assert torch.isfinite(R0.grad).all()
    w = torch.tensor([[1e-9, 0, 0], [0.3, -0.2, 0.1]], dtype=F64, requires_grad=True)
    so3_log(so3_exp(w)).sum().backward()
    assert torch.allclose(w.grad, torch.ones_like(w), atol=1e-6)  # log ∘ exp = id


def test_se3_helpers_match_pinocchio():
    g = torch.Generator().manual_seed(9)
    R1, R2 = random_rotation((2, 20), g, dtype=F64)
    p1, p2 = torch.randn(2, 20, 3, generator=g, dtype=F64)
    x = torch.randn(20, 3, generator=g, dtype=F64)
    Rc, pc = se3_compose(R1, p1, R2, p2)
    Ri, pi = se3_inverse(R1, p1)
    y = se3_apply(R1, p1, x)
    for k in range(20):
        T1 = pin.SE3(R1[k].numpy(), p1[k].numpy())
        T2 = pin.SE3(R2[k].numpy(), p2[k].numpy())
        T12 = T1 * T2
        assert np.abs(Rc[k].numpy() - T12.rotation).max() < 1e-12
        assert np.abs(pc[k].numpy() - T12.translation).max() < 1e-12
        assert np.abs(pi[k].numpy() - T1.inverse().translation).max() < 1e-12
        assert np.abs(y[k].numpy() - T1.act(x[k].numpy())).max() < 1e-12
    Rid, pid = se3_compose(Ri, pi, R1, p1)
    assert (Rid - torch.eye(3, dtype=F64)).abs().max() < 1e-12 and pid.abs().max() < 1e-12
