"""ActionFlow and its noIPA variant: pose-based Flow Matching (thesis sections 8.4, 8.5).

Data (pose windows of :mod:`kinbi.learn.data`, *not* normalised — normalisation would
break the invariance; positions are metres, rotations are rotations):

- ``obs_poses`` (B, T_o, N, 7): position and wxyz quaternion of every observed pose;
- ``obs_features`` (B, T_o, N, F): their features (TCPs: the gripper state), zero-padded;
- ``action_poses`` (B, T_p, 2, 8): per arm (left, right) the target TCP position, wxyz
  quaternion and gripper command in [-1, 1] (training only).

Model v_θ(A_t, O, t) (figure 8.8): one token per pose, N_t = 2 T_p + N T_o tokens, each
carrying a frame (p, R) and a feature vector of width D_emb:

- action tokens (T_p, 2) have the noisy action poses A_t as frames and no features (the
  thesis' zero encoder output); arm and step are told apart by the position parameter;
- observation tokens (T_o, N) have the observed poses as frames and their features run
  through an MLP (F → D → D; zeros when F = 0);
- a learnable position parameter x ∈ R^{N_t × D} (arm × step, or observation step × pose)
  and the flow-time embedding (sinusoidal of t·N_train, then an MLP) are added to every
  token;
- ``layers`` encoder blocks, chosen by the registry's builder: :func:`ipa_block`
  (:class:`~kinbi.learn.nets.blocks.IPABlock`; ActionFlow, with the thesis's IPA
  ``ipa="thesis"`` by default or the point IPA ``ipa="points"``), or for noIPA
  (:mod:`kinbi.learn.policies.noipa`) :class:`~kinbi.learn.nets.blocks.MHABlock` with
  ``pose_embedding``: its tokens get an MLP embedding of their absolute pose added to
  their features before the first block (figure 8.10), so noIPA is not invariant. The
  pose enters as (p, the 9 entries of R) (12 → D → D) rather than the thesis'
  (p, quaternion): see :meth:`ActionFlowPolicy._pose_embedding`;
- a linear head on the action tokens → (û_p (3), û_r (3), q̂_grip (1)); û_p, û_r are in the
  action token's local frame (eq. 8.13), q̂_grip is absolute.

Inside the network positions are multiplied by :data:`LENGTH_SCALE` (decimetres): a fixed
scale maps a rigid transform to a rigid transform, so invariance is untouched.

The initial poses of the flow (the prior, ``noise``) are in
:mod:`kinbi.learn.policies.pose_prior`; the tokens, the encoder, the sampler's step and
which observed poses are the TCPs (``tcp_index``) in :mod:`kinbi.learn.policies.pose_tokens`.

Training (algorithm 8.5): t ~ Uniform(𝒯_train), A_t by eq. 8.8, targets by eq. 8.13 in
the local frame of A_t, loss eq. 8.14 with w_p = 2, w_r = 1, w_grip = 2. Sampling
(algorithm 8.6): Euler (eq. 8.15) over ``exponential_flow_times(inference_steps)``; the
gripper is the last prediction clipped to [-1, 1]. Per chunk, the observation tokens' input
embeddings (features, positions and, for noIPA, poses) and the time embeddings of all K
steps are computed once; for ActionFlow also the first IPA's input projection, which is
linear in the tokens: its part of the fixed token embeddings once per chunk, its part of
the K time embeddings in one product. Each step then runs only the encoder blocks, the head
and the Euler update (every token attends to every other, so the blocks cannot be cached);
the last block computes only the action tokens' outputs (the head reads nothing else).
:meth:`ActionFlowPolicy.sample` runs the step
(:class:`~kinbi.learn.policies.pose_tokens.FlowStep`) eagerly; the samplers of
:mod:`kinbi.learn.inference` trace or compile it, or run all K steps of a chunk in one call
of the C sampler (float32 on CPU).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import torch
from torch import Tensor, nn

from kinbi.errors import ConfigError
from kinbi.learn.lie_torch import matrix_to_quat, quat_to_matrix
from kinbi.learn.nets.blocks import IPABlock
from kinbi.learn.nets.transformer import SinusoidalEmbedding
from kinbi.learn.noise import Generators
from kinbi.learn.policies.config import PolicyConfig
from kinbi.learn.policies.kind import PolicyKind
from kinbi.learn.policies.policy import Policy
from kinbi.learn.policies.pose_prior import initial_poses
from kinbi.learn.policies.pose_tokens import (
    ARMS,
    LENGTH_SCALE,
    Encoder,
    FlowStep,
    Mish,
    ObsTokens,
    Velocity,
    action_tokens,
    check_actions,
    check_obs,
    check_tcp_index,
    mlp,
    tcp_index_from_names,
)
from kinbi.learn.pose_flow import interpolate_with_target, pose_flow_loss
from kinbi.learn.schedules import exponential_flow_times, sample_flow_times

BlockFactory = Callable[[PolicyConfig], nn.Module]
"""One encoder block of a config: ``forward(s, R, p, mask, queries[, proj])`` over pose
tokens (:class:`~kinbi.learn.nets.blocks.IPABlock`,
:class:`~kinbi.learn.nets.blocks.MHABlock`)."""


class ActionFlowPolicy(Policy):
    """Pose-based Flow Matching over pose tokens (module doc): ActionFlow with IPA blocks
    (``kind='actionflow'``, :func:`build_actionflow`) or noIPA with plain attention and
    pose embeddings (``kind='noipa'``, :func:`kinbi.learn.policies.noipa.build_noipa`).

    Args:
        config: hyperparameters (T_o, T_p, D_emb, heads, layers, dropout, flow steps).
        poses: N, the observed poses per step.
        features: F, the feature width per observed pose (0: none).
        tcp_index: (left, right) indices of the TCPs among the N poses; ``None``: the last
            two (see :mod:`kinbi.learn.policies.pose_tokens` for the tasks where that is
            wrong).
        block: makes each of the ``layers`` encoder blocks of ``config``.
        pose_embedding: add an MLP embedding of every token's absolute pose to its features
            (noIPA's way for the pose to reach attention blocks that ignore the frames).
    """

    form = "pose"
    tcp_index: Tensor
    """(left, right) indices of the TCPs among the observed poses (2,), a persistent
    buffer."""

    def __init__(self, config: PolicyConfig, poses: int, features: int,
                 tcp_index: tuple[int, int] | None = None, *, block: BlockFactory,
                 pose_embedding: bool):
        super().__init__()
        if poses < 2:
            raise ConfigError(f"need at least the two TCP poses, got poses = {poses}")
        if features < 0:
            raise ConfigError(f"features must be >= 0, got {features}")
        self.config = config
        self.poses, self.features = poses, features
        self.register_buffer("tcp_index", torch.tensor(check_tcp_index(tcp_index, poses)))
        D = config.d_emb
        T_o, T_p = config.obs_horizon, config.pred_horizon
        self.obs_in = mlp(features, D) if features else None
        self.pose_in = mlp(3 + 9, D) if pose_embedding else None
        self.action_pos = nn.Parameter(0.02 * torch.randn(T_p * ARMS, D))
        self.obs_pos = nn.Parameter(0.02 * torch.randn(T_o * poses, D))
        self.time_in = nn.Sequential(SinusoidalEmbedding(D, float(config.train_steps)),
                                     nn.Linear(D, 4 * D), Mish(), nn.Linear(4 * D, D))
        blocks = [block(config) for _ in range(config.layers)]
        self.encoder = Encoder(blocks, nn.Linear(D, 7), T_p * ARMS)

    def token_count(self) -> int:
        """2 T_p action tokens and N T_o observation tokens."""
        return ARMS * self.config.pred_horizon + self.poses * self.config.obs_horizon

    def _check_obs(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        return check_obs(batch, self.config.obs_horizon, self.poses, self.features)

    # ------------------------------------------------------------------ model
    def _pose_embedding(self, R: Tensor, p: Tensor) -> Tensor:
        """noIPA: MLP of (scaled position, row-major R) (..., 12) -> (..., D).

        The thesis feeds (p, quaternion) (7,). Any one-signed quaternion (e.g. w ≥ 0) jumps
        to −q where w crosses 0, and kinbi's downward TCPs sit right there (w ≈ 0.01), so a
        rotation of a fraction of a degree flips the input. The matrix entries are the
        quadratic, sign-free function of q: continuous, same information.
        """
        assert self.pose_in is not None  # noIPA's: observation_embeddings asks only then
        return self.pose_in(torch.cat([p, R.flatten(-2)], dim=-1))

    def observation_frames(self, obs_poses: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The weight-free part of the observation tokens of (B, T_o, N, 7) poses: their
        frames R (B, T_o·N, 3, 3), p (B, T_o·N, 3) (scaled by LENGTH_SCALE) and the (left,
        right) TCPs' tcp_R (B, 2, 3, 3), tcp_p (B, 2, 3) [m] at the last step."""
        R = quat_to_matrix(obs_poses[..., 3:])  # (B, T_o, N, 3, 3)
        p = obs_poses[..., :3]
        left, right = int(self.tcp_index[0]), int(self.tcp_index[1])
        tcp_R, tcp_p = R[:, -1, [left, right]], p[:, -1, [left, right]]
        return R.flatten(1, 2), LENGTH_SCALE * p.flatten(1, 2), tcp_R, tcp_p

    def observation_embeddings(self, R: Tensor, p: Tensor, features: Tensor) -> Tensor:
        """The observation tokens' input embeddings s (B, T_o·N, D) (no time term) of their
        frames R, p (:meth:`observation_frames`) and features (B, T_o·N, F)."""
        s = self.obs_pos.to(R.dtype).expand(R.shape[0], -1, -1)
        if self.obs_in is not None:
            s = s + self.obs_in(features)
        if self.pose_in is not None:
            s = s + self._pose_embedding(R, p)
        return s

    def encode_observations(self, obs_poses: Tensor, obs_features: Tensor) -> ObsTokens:
        """Observation tokens of (B, T_o, N, 7) poses and (B, T_o, N, F) features."""
        R, p, tcp_R, tcp_p = self.observation_frames(obs_poses)
        s = self.observation_embeddings(R, p, obs_features.flatten(1, 2))
        return ObsTokens(s, R, p, tcp_R, tcp_p)

    def velocity(self, p: Tensor, R: Tensor, obs: ObsTokens, t: Tensor) -> Velocity:
        """v_θ(A_t, O, t): action frames p (B, T_p, 2, 3) [m], R (B, T_p, 2, 3, 3), t (B,)."""
        # (training: the first IPA's to_in is one product over all tokens, which measured
        # as fast as :meth:`_first_projection`'s split at batch 128)
        return self._split(self.encoder(*self._tokens(p, R, obs, self.time_in(t))))

    def _first_projection(self, obs: ObsTokens, t_emb: Tensor) -> tuple[Tensor, Tensor] | None:
        """ActionFlow: the first IPA's to_in(s) of the tokens s = [action_pos; obs.s] + t_emb
        as (base (B, N_t, F), time (B', F)) with to_in(s) = base + time[:, None] (it is
        linear): in sampling the base once per chunk and the time part for all K steps at
        once, saving one product per step. None for noIPA (its action tokens embed their
        poses)."""
        if self.pose_in is not None:
            return None
        lin = self.first_to_in()
        B = obs.s.shape[0]
        # (2 T_p, F)
        base_a = nn.functional.linear(self.action_pos.to(obs.s.dtype), lin.weight, lin.bias)
        base = torch.cat([base_a.expand(B, -1, -1), lin(obs.s)], dim=1)
        return base, nn.functional.linear(t_emb, lin.weight)

    def first_to_in(self) -> nn.Linear:
        """ActionFlow: the first block's input projection ``to_in`` (an
        :class:`~kinbi.learn.nets.blocks.IPABlock`'s attention, of either variant)."""
        return cast(IPABlock, self.encoder.blocks[0]).attn.to_in

    def _tokens(self, p: Tensor, R: Tensor, obs: ObsTokens, t_emb: Tensor
                ) -> tuple[Tensor, Tensor, Tensor]:
        """All tokens (s (B, N_t, D), R (B, N_t, 3, 3), p (B, N_t, 3)), action tokens first,
        for action frames p (B, T_p, 2, 3), R (B, T_p, 2, 3, 3) and t_emb (B, D)."""
        return action_tokens(self.action_pos, self.pose_in, p, R, obs.s, obs.R, obs.p, t_emb)

    def _split(self, out: Tensor) -> Velocity:
        """Head output (B, 2 T_p, 7) as per-arm velocities and gripper."""
        out = out.view(out.shape[0], self.config.pred_horizon, ARMS, 7)
        return Velocity(out[..., :3], out[..., 3:6], out[..., 6])

    def initial_poses(self, obs: ObsTokens, generators: Generators
                      ) -> tuple[Tensor, Tensor]:
        """The prior's initial poses (p0 (B, T_p, 2, 3), R0 (B, T_p, 2, 3, 3)) around the
        observation's TCPs (:func:`~kinbi.learn.policies.pose_prior.initial_poses`);
        ``generators``: one for the batch or one per row (:mod:`kinbi.learn.noise`)."""
        return initial_poses(obs.tcp_p, obs.tcp_R, self.config.pred_horizon,
                             self.config.noise, generators)

    def name_observations(self, names: tuple[str, ...]) -> None:
        """Find the two TCPs among the observed pose ``names`` (:func:`tcp_index_from_names`)."""
        self.tcp_index.copy_(torch.tensor(tcp_index_from_names(names)))

    # ------------------------------------------------------------------ policy
    def training_inputs(self, batch: dict[str, Tensor],
                        generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """Algorithm 8.5 up to the network: the checked observations' frames and features,
        t ~ Uniform(𝒯_train) (B,), the scene-attached noise poses, the interpolated poses
        A_t (``p_t`` (B, T_p, 2, 3), ``R_t`` (B, T_p, 2, 3, 3)) and the targets of eq. 8.13
        (``u_p``, ``u_r`` (B, T_p, 2, 3), ``grip`` (B, T_p, 2)); drawn in the order t, ε, ω."""
        obs_poses, obs_features = self._check_obs(batch)
        B = obs_poses.shape[0]
        action = check_actions(batch, B, self.config.pred_horizon).to(obs_poses.dtype)
        R, p, tcp_R, tcp_p = self.observation_frames(obs_poses)
        obs = ObsTokens(obs_poses.new_empty(0), R, p, tcp_R, tcp_p)  # no embeddings needed
        t = sample_flow_times((B,), generator, self.config.train_steps, obs_poses.dtype,
                              obs_poses.device)
        p0, R0 = self.initial_poses(obs, generator)
        p1, R1 = action[..., :3], quat_to_matrix(action[..., 3:7])
        t_b = t[:, None, None]  # (B, 1, 1) against the (B, T_p, 2) poses
        p_t, R_t, u_p, u_r = interpolate_with_target(p0, R0, p1, R1, t_b)
        return {"obs_R": R, "obs_p": p, "obs_features": obs_features.flatten(1, 2),
                "t": t, "p_t": p_t, "R_t": R_t, "u_p": u_p, "u_r": u_r,
                "grip": action[..., 7]}

    def training_loss(self, inputs: dict[str, Tensor]) -> Tensor:
        """Loss of eq. 8.14 (a scalar) of :meth:`training_inputs`."""
        R, p = inputs["obs_R"], inputs["obs_p"]
        s = self.observation_embeddings(R, p, inputs["obs_features"])
        obs = ObsTokens(s, R, p, R.new_empty(0), p.new_empty(0))  # TCPs: not needed here
        v = self.velocity(inputs["p_t"], inputs["R_t"], obs, inputs["t"])
        return pose_flow_loss(v.u_p, v.u_r, v.grip, inputs["u_p"], inputs["u_r"],
                              inputs["grip"]).total

    def step_module(self) -> nn.Module:
        return FlowStep(self)

    def prepare_flow(self, batch: dict[str, Tensor], generators: Generators = None
                     ) -> tuple[ObsTokens, Tensor, Tensor]:
        """What the flow of a chunk starts from: the observation tokens and the initial
        poses (p0 (B, T_p, 2, 3), R0 (B, T_p, 2, 3, 3)) of the checked batch."""
        obs_poses, obs_features = self._check_obs(batch)
        obs = self.encode_observations(obs_poses, obs_features)
        p, R = self.initial_poses(obs, generators)
        return obs, p, R

    def flow_times(self, dtype: torch.dtype = torch.float32,
                   device: torch.device | None = None) -> Tensor:
        """The K + 1 times of the exponential inference schedule (K + 1,)."""
        times = exponential_flow_times(self.config.inference_steps, self.config.train_steps,
                                       dtype=dtype)
        return times if device is None else times.to(device)

    def sample_with(self, step: Callable[..., Any], batch: dict[str, Tensor],
                    generators: Generators = None) -> dict[str, Tensor]:
        """A chunk {"action_poses": (B, T_p, 2, 8)} (position, wxyz with w ≥ 0, gripper)
        by algorithm 8.6, every Euler step computed by ``step`` (a :class:`FlowStep`)."""
        obs, p, R = self.prepare_flow(batch, generators)
        B = p.shape[0]
        times = self.flow_times(p.dtype, p.device)
        t_emb = self.time_in(times[:-1])  # (K, D): every step's embedding in one call
        first = self._first_projection(obs, t_emb)  # (base, (K, F)) or None
        grip = torch.zeros(p.shape[:-1], dtype=p.dtype, device=p.device)
        for k in range(times.numel() - 1):
            args: tuple[Tensor, ...] = (p, R, obs.s, obs.R, obs.p, t_emb[k].expand(B, -1),
                                        times[k + 1] - times[k])
            if first is not None:
                args += (first[0], first[1][k].expand(B, -1))
            p, R, grip = step(*args)
        chunk = torch.cat([p, matrix_to_quat(R), grip.clamp(-1.0, 1.0)[..., None]], dim=-1)
        return {"action_poses": chunk}


def ipa_block(config: PolicyConfig) -> IPABlock:
    """ActionFlow's encoder block: post-norm attention through the frames, ``config.ipa``'s
    (:data:`~kinbi.learn.nets.blocks.IPA_VARIANTS`)."""
    return IPABlock(config.d_emb, config.heads, dropout=config.dropout, ipa=config.ipa)


def build_actionflow(config: PolicyConfig, sizes: dict[str, int]) -> ActionFlowPolicy:
    """ActionFlow for a pose dataset's sizes (``poses``, ``features``): IPA blocks, no pose
    embedding (every block is invariant, so the network is)."""
    return ActionFlowPolicy(config, sizes["poses"], sizes["features"], block=ipa_block,
                            pose_embedding=False)


ACTIONFLOW = PolicyKind("actionflow", ActionFlowPolicy, build_actionflow, label="ActionFlow",
                        short_label="AF", colour="#d62728", options=("ipa", "noise"),
                        native_sampler=True)
"""ActionFlow's registry entry."""
