"""Pose flow (eq. 8.8–8.15), flow/diffusion schedules and DDIM (eq. 8.3), in float64."""

import math

import numpy as np
import pytest
import torch

from kinbi.errors import ConfigError, InvalidTargetError
from kinbi.learn.lie_torch import random_rotation, so3_exp, so3_log
from kinbi.learn.pose_flow import (
    FlowLossWeights,
    euler_step,
    integrate,
    interpolate,
    pose_flow_loss,
    sample_noise_pose,
    target_velocity,
    velocity_to_target,
)
from kinbi.learn.schedules import (
    cosine_alpha_bar,
    ddim_step,
    ddim_timesteps,
    diffuse,
    exponential_flow_indices,
    exponential_flow_times,
    linear_flow_times,
    sample_flow_times,
)

F64 = torch.float64


@pytest.fixture
def poses():
    """Noise and target poses (32,): p (32, 3), R (32, 3, 3)."""
    g = torch.Generator().manual_seed(2024)
    p0, R0 = sample_noise_pose((32,), g, dtype=F64)
    p1, R1 = sample_noise_pose((32,), g, dtype=F64)
    return p0, R0, p1, R1


def test_flow_starts_at_noise_and_ends_at_target(poses):
    p0, R0, p1, R1 = poses
    pa, Ra = interpolate(p0, R0, p1, R1, 0.0)
    pb, Rb = interpolate(p0, R0, p1, R1, 1.0)
    assert (pa - p0).abs().max() < 1e-14 and (Ra - R0).abs().max() < 1e-14
    assert (pb - p1).abs().max() < 1e-14 and (Rb - R1).abs().max() < 1e-12
    # per-sample times (32,) and the midpoint halves the geodesic angle
    t = torch.full((32,), 0.5, dtype=F64)
    _, Rm = interpolate(p0, R0, p1, R1, t)
    half = so3_log(R0.transpose(-1, -2) @ Rm).norm(dim=-1)
    full = so3_log(R0.transpose(-1, -2) @ R1).norm(dim=-1)
    assert (half - 0.5 * full).abs().max() < 1e-12


@pytest.mark.parametrize("t", [0.0, 0.1, 0.37, 0.5, 0.8, 0.99])
def test_rotation_velocity_closed_forms_agree(poses, t):
    """eq. 8.10 = eq. 8.11 through R_tᵀ R1 = Exp((1 − t) Log(R0ᵀ R1)) (eq. 8.12)."""
    p0, R0, p1, R1 = poses
    p_t, R_t = interpolate(p0, R0, p1, R1, t)
    u_r = so3_log(R0.transpose(-1, -2) @ R1)  # eq. 8.10
    assert (R_t.transpose(-1, -2) @ R1 - so3_exp((1 - t) * u_r)).abs().max() < 1e-12  # 8.12
    u_r_811 = so3_log(R_t.transpose(-1, -2) @ R1) / (1 - t)  # eq. 8.11
    assert (u_r_811 - u_r).abs().max() < 1e-10
    # eq. 8.13 targets equal the current-pose (eq. 8.11) form on the flow
    u_p, u_r_target = target_velocity(p0, R0, p1, R1, t)
    assert (u_r_target - u_r).abs().max() < 1e-14
    assert (u_p - (R_t.transpose(-1, -2) @ (p1 - p0)[..., None]).squeeze(-1)).abs().max() < 1e-14
    v_p, v_r = velocity_to_target(p_t, R_t, p1, R1, t)
    assert (v_p - u_p).abs().max() < 1e-10 and (v_r - u_r).abs().max() < 1e-10
    # u_p is local: rotated back to the world it is the constant p1 − p0 (eq. 8.9)
    assert ((R_t @ u_p[..., None]).squeeze(-1) - (p1 - p0)).abs().max() < 1e-14


def test_velocity_to_target_rejects_t_one(poses):
    p0, R0, p1, R1 = poses
    with pytest.raises(InvalidTargetError):
        velocity_to_target(p1, R1, p1, R1, 1.0)


def _exact_fields(p0, R0, p1, R1):
    """Two perfect models: from the current pose (eq. 8.11 form) and eq. 8.13 at R_k."""
    def from_current(p, R, t):
        return velocity_to_target(p, R, p1, R1, t)

    u_r = so3_log(R0.transpose(-1, -2) @ R1)

    def conditional(p, R, t):
        return (R.transpose(-1, -2) @ (p1 - p0)[..., None]).squeeze(-1), u_r

    return {"from_current": from_current, "conditional": conditional}


@pytest.mark.parametrize("field", ["from_current", "conditional"])
@pytest.mark.parametrize("k_steps", [1, 5, 25])
def test_euler_with_exact_field_reaches_target_on_the_geodesic(poses, field, k_steps):
    p0, R0, p1, R1 = poses
    schedule = exponential_flow_times(k_steps, dtype=F64)
    out = integrate(p0, R0, _exact_fields(p0, R0, p1, R1)[field], schedule)
    assert out.p_path.shape == (k_steps + 1, 32, 3) and out.R_path.shape == (k_steps + 1, 32, 3, 3)
    assert (out.p - p1).abs().max() < 1e-5 and (out.R - R1).abs().max() < 1e-5
    # the whole path is eq. 8.8: world-frame straight line and geodesic R0 Exp(t Log(R0ᵀR1))
    p_ref, R_ref = interpolate(p0, R0, p1, R1, schedule[:, None].expand(-1, 32))
    assert (out.p_path - p_ref).abs().max() < 1e-10
    assert (out.R_path - R_ref).abs().max() < 1e-10


def test_world_frame_velocity_applied_as_local_leaves_the_line(poses):
    """Counter-check: treating the world velocity p1 − p0 as local breaks eq. 8.8."""
    p0, R0, p1, R1 = poses
    u_r = so3_log(R0.transpose(-1, -2) @ R1)
    out = integrate(p0, R0, lambda p, R, t: (p1 - p0, u_r), exponential_flow_times(10, dtype=F64))
    assert (out.p - p1).abs().max() > 1e-2


def test_euler_step_is_eq_8_15():
    g = torch.Generator().manual_seed(1)
    p, R = sample_noise_pose((8,), g, dtype=F64)
    u_p, u_r = torch.randn(2, 8, 3, generator=g, dtype=F64)
    p2, R2 = euler_step(p, R, u_p, u_r, 0.1)
    assert torch.allclose(p2, p + 0.1 * (R @ u_p[..., None]).squeeze(-1))
    assert torch.allclose(R2, R @ so3_exp(0.1 * u_r))


def test_exponential_schedule_is_a_shrinking_subset_of_training_times():
    train = linear_flow_times(dtype=F64)
    assert train.shape == (101,) and train[0] == 0 and train[-1] == 1
    assert torch.allclose(train[1:] - train[:-1], torch.full((100,), 0.01, dtype=F64))
    for k in (1, 2, 5, 10, 25, 35, 50, 99, 100):
        sched = exponential_flow_times(k, dtype=F64)
        idx = np.array(exponential_flow_indices(k))
        assert sched.shape == (k + 1,) and sched[0] == 0.0 and sched[-1] == 1.0
        steps = np.diff(idx)
        assert (steps >= 1).all()  # strictly increasing times
        assert (np.diff(steps) <= 0).all()  # larger steps first
        if k not in (1, 100):
            assert steps[0] > steps[-1]
        # every time is a training time, exactly
        assert all(bool((train == t).any()) for t in sched)
    assert np.diff(exponential_flow_indices(10, 20)).tolist() == [5, 4, 3, 2, 1, 1, 1, 1, 1, 1]
    for bad in (0, 101):
        with pytest.raises(ConfigError):
            exponential_flow_times(bad)
    with pytest.raises(ConfigError):
        exponential_flow_times(10, rate=0.0)


def test_training_time_samples_lie_on_the_grid_and_are_seeded():
    t = sample_flow_times((1000,), torch.Generator().manual_seed(0), dtype=F64)
    assert torch.equal(t, sample_flow_times((1000,), torch.Generator().manual_seed(0), dtype=F64))
    assert torch.allclose(t * 100, (t * 100).round()) and t.min() == 0 and t.max() == 1


def test_cosine_schedule_and_ddim_recover_the_clean_sample():
    ab = cosine_alpha_bar()
    assert ab.shape == (101,) and ab[0] == 1.0 and (ab[1:] < ab[:-1]).all() and ab[-1] > 0
    # f(t)/f(0) before the β clip at the last step
    s = 0.008
    f = lambda t: math.cos((t / 100 + s) / (1 + s) * math.pi / 2) ** 2  # noqa: E731
    assert abs(float(ab[50]) - f(50) / f(0)) < 1e-12
    g = torch.Generator().manual_seed(3)
    a0, eps = torch.randn(2, 4, 8, 14, generator=g, dtype=F64)
    for t in (1, 10, 50, 99, 100):
        a_t = diffuse(a0, eps, ab[t])
        for tau in sorted({0, t // 2, t - 1}):
            a_tau = ddim_step(a_t, eps, ab[t], ab[tau])
            assert (a_tau - diffuse(a0, eps, ab[tau])).abs().max() < 1e-10
        assert (ddim_step(a_t, eps, ab[t], ab[0]) - a0).abs().max() < 1e-10
    # per-sample ᾱ broadcast (B, 1, 1) and the DDIM step list
    t = torch.tensor([5, 60, 100, 33])
    a_t = diffuse(a0, eps, ab[t][:, None, None])
    assert (ddim_step(a_t, eps, ab[t][:, None, None], 1.0) - a0).abs().max() < 1e-10
    # clipped: inside [-1, 1] still exact; a wrong ε̂ at t = T stays bounded (unclipped the
    # error is amplified by 1 / √ᾱ_T ≈ 2000)
    inside = a0.clamp(-1, 1)
    a_t = diffuse(inside, eps, ab[60])
    assert (ddim_step(a_t, eps, ab[60], ab[0], clip=1.0) - inside).abs().max() < 1e-10
    a_T = diffuse(inside, eps, ab[100])
    wrong = eps + 0.05 * torch.randn(eps.shape, generator=g, dtype=F64)
    assert (ddim_step(a_T, wrong, ab[100], ab[96]) - diffuse(inside, eps, ab[96])).abs().max() > 3
    assert (ddim_step(a_T, wrong, ab[100], ab[96], clip=1.0)
            - diffuse(inside, eps, ab[96])).abs().max() < 0.5
    steps = ddim_timesteps(25)
    assert len(steps) == 25 and steps[0] == 100 and steps[-1] == 4 and steps == sorted(steps)[::-1]


def test_loss_is_zero_when_exact_and_weighted_as_eq_8_14():
    g = torch.Generator().manual_seed(4)
    u_p, u_r = torch.randn(2, 5, 16, 3, generator=g, dtype=F64)
    grip = torch.rand(5, 16, generator=g, dtype=F64)
    exact = pose_flow_loss(u_p, u_r, grip, u_p, u_r, grip)
    assert exact.total == 0 and exact.position == 0 and exact.rotation == 0 and exact.gripper == 0
    d = 0.1
    dp = pose_flow_loss(u_p + d, u_r, grip, u_p, u_r, grip)  # |δ|² = 3 d² per pose
    dr = pose_flow_loss(u_p, u_r + d, grip, u_p, u_r, grip)
    dg = pose_flow_loss(u_p, u_r, grip + d, u_p, u_r, grip)
    assert math.isclose(dp.total, 2 * 3 * d**2) and math.isclose(dp.position, 3 * d**2)
    assert math.isclose(dr.total, 1 * 3 * d**2) and math.isclose(dr.rotation, 3 * d**2)
    assert math.isclose(dg.total, 2 * d**2) and math.isclose(dg.gripper, d**2)
    both = pose_flow_loss(u_p + d, u_r + d, grip + d, u_p, u_r, grip, FlowLossWeights(1, 0, 3))
    assert math.isclose(both.total, 3 * d**2 + 3 * d**2)
    # (..., 1) gripper shape, masking out padded poses
    mask = torch.zeros(5, 16, dtype=torch.bool)
    mask[:, :8] = True
    err = u_p.clone()
    err[:, 8:] += 100.0
    masked = pose_flow_loss(err, u_r, grip[..., None], u_p, u_r, grip[..., None], mask=mask)
    assert masked.total == 0
    with pytest.raises(InvalidTargetError):
        pose_flow_loss(u_p, u_r, grip, u_p[:, :8], u_r, grip)
    with pytest.raises(ConfigError):
        FlowLossWeights(position=-1.0)


def test_flow_accepts_extra_batch_dims_and_float32():
    g = torch.Generator().manual_seed(6)
    p0 = torch.randn(2, 16, 3, generator=g)
    R0 = random_rotation((2, 16), g)
    p1 = torch.randn(2, 16, 3, generator=g)
    R1 = random_rotation((2, 16), g)
    out = integrate(p0, R0, _exact_fields(p0, R0, p1, R1)["conditional"],
                    exponential_flow_times(25))
    assert out.p.dtype == torch.float32
    assert (out.p - p1).abs().max() < 1e-4 and (out.R - R1).abs().max() < 1e-4
