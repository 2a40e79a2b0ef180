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
- ``layers`` encoder blocks: :class:`~kinbi.learn.nets.ipa.IPABlock` (ActionFlow, with the
  thesis's IPA ``ipa="thesis"`` by default or the point IPA ``ipa="points"``), or
  :class:`~kinbi.learn.nets.ipa.MHABlock` for noIPA, whose tokens get an MLP embedding of
  their absolute pose added to their features before the first block (figure 8.10), so
  noIPA is not invariant. The pose enters as (p, the 9 entries of R) (12 → D → D) rather
  than the thesis' (p, quaternion): see :meth:`ActionFlowPolicy._pose_embedding`;
- a linear head on the action tokens → (û_p (3), û_r (3), q̂_grip (1)); û_p, û_r are in the
  action token's local frame (eq. 8.13), q̂_grip is absolute.

Inside the network positions are multiplied by :data:`LENGTH_SCALE` (decimetres): a fixed
scale maps a rigid transform to a rigid transform, so invariance is untouched.

Noise attached to the scene. The initial poses are drawn around each arm's current TCP
pose (p_tcp, R_tcp) at the last observation step,

    p0 = p_tcp + σ_p R_tcp ε,   ε ~ N(0, I₃),   σ_p = :data:`POSITION_NOISE` = 0.1 m,
    R0 = R_tcp Exp(σ_r ω),      ω ~ N(0, I₃),   σ_r = :data:`ROTATION_NOISE` = 0.5 rad,

the same for training and sampling: the "RANDN(R³, SO(3))" of algorithms 8.5/8.6 as a
Gaussian in the TCP's frame and tangent space. (``ROTATION_NOISE = None`` draws
R0 = R_tcp U with U uniform on SO(3) instead: that flow must turn by up to π, its target
Log(R0ᵀ R1) jumps near π, and it trains markedly slower.)

A global transform T_δ of the scene maps (p0, R0) to T_δ (p0, R0) for the same ε, ω; with
the invariant network and local-frame velocities every Euler step commutes with T_δ, so the
whole sampler is equivariant: sample(T_δ · scene) = T_δ · sample(scene) for a fixed
generator (ActionFlow only). This is ``noise="tcp"``, the default.

``noise="thesis"`` draws the prior as algorithms 8.5/8.6 write it, RANDN(R³, SO(3)):
p0 ~ N(0, I₃) [m] in the world frame (:data:`THESIS_POSITION_NOISE`) and R0 uniform on
SO(3), for training and sampling. That prior does not move with the scene, so the sampler
is no longer equivariant (the network still is invariant).

Which observed poses are the TCPs: ``tcp_index = (left, right)``, indices into the N
observed poses (the dataset's ``pose_names``; see :func:`tcp_index_from_names`). It is kept
in a persistent buffer, so it travels with the weights in a checkpoint and a policy rebuilt
with the default is corrected by ``load_state_dict``. The default ``None`` means the last
two poses, which holds when every object name sorts before ``left_tcp`` (lift, handover,
pick_place, place_ball) but not for hinged_bin, peg_in_hole, quad_insert or transport:
build those with ``tcp_index_from_names(dataset.pose_names)``.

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
:meth:`ActionFlowPolicy.sample` runs the step (:class:`_Step`) eagerly; the samplers of
:mod:`kinbi.learn.inference` trace or compile it, or run all K steps of a chunk in one
call of the C sampler (float32 on CPU).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor, nn

from kinbi.errors import ConfigError, InvalidTargetError
from kinbi.learn.lie_torch import matrix_to_quat, quat_to_matrix, random_rotation, so3_exp
from kinbi.learn.nets.ipa import IPABlock, MHABlock
from kinbi.learn.nets.transformer import SinusoidalEmbedding
from kinbi.learn.noise import Generators, rows
from kinbi.learn.policies.base import Policy, PolicyConfig
from kinbi.learn.pose_flow import euler_step, interpolate_with_target, pose_flow_loss
from kinbi.learn.schedules import exponential_flow_times, sample_flow_times

ARMS = 2
"""N_a: the two arms, left then right (the order of ``action_poses``)."""

POSITION_NOISE = 0.1
"""σ_p [m]: standard deviation of the initial positions around the TCP (in its frame)."""

ROTATION_NOISE: float | None = 0.5
"""σ_r [rad] of the initial rotations R0 = R_tcp Exp(σ_r ω), ω ~ N(0, I₃); None: uniform."""

THESIS_POSITION_NOISE = 1.0
"""σ [m] of the initial positions of ``noise="thesis"``: p0 ~ N(0, σ² I₃) in the world frame
(the thesis's RANDN(R³), standard normal in metres), with R0 uniform on SO(3)."""

LENGTH_SCALE = 10.0
"""Positions enter the network in units of 1 / LENGTH_SCALE m (decimetres)."""

TCP_NAMES = ("left_tcp", "right_tcp")


def tcp_index_from_names(pose_names: Sequence[str]) -> tuple[int, int]:
    """Indices (left, right) of ``left_tcp`` and ``right_tcp`` in the observed pose names."""
    missing = [n for n in TCP_NAMES if n not in pose_names]
    if missing:
        raise ConfigError(f"pose names {list(pose_names)} lack {missing}")
    return pose_names.index(TCP_NAMES[0]), pose_names.index(TCP_NAMES[1])


class ObsTokens(NamedTuple):
    """Observation tokens, fixed over one chunk's flow (token order: step, then pose)."""

    s: Tensor
    """Input embeddings without the time term (B, T_o·N, D)."""
    R: Tensor
    """Frames' rotations (B, T_o·N, 3, 3)."""
    p: Tensor
    """Frames' positions, scaled by LENGTH_SCALE (B, T_o·N, 3)."""
    tcp_R: Tensor
    """Rotations of the (left, right) TCPs at the last observation step (B, 2, 3, 3)."""
    tcp_p: Tensor
    """Positions [m] of the (left, right) TCPs at the last observation step (B, 2, 3)."""


class Velocity(NamedTuple):
    """Model output per action token (B, T_p, 2, ·)."""

    u_p: Tensor
    """Translational velocity in the token's local frame (B, T_p, 2, 3) [m per unit t]."""
    u_r: Tensor
    """Rotational velocity in the local frame (B, T_p, 2, 3) [rad per unit t]."""
    grip: Tensor
    """Absolute gripper prediction (B, T_p, 2)."""


class _Encoder(nn.Module):
    """The encoder blocks and the linear head (a module of its own so it can be traced).

    ``forward(s (B, N_t, D), R (B, N_t, 3, 3), p (B, N_t, 3), proj) -> (B, n_action, 7)``:
    the head's output for the first ``n_action`` tokens (the action tokens); ``proj``: the
    first IPA block's ``to_in(s)`` if the caller computed it (ActionFlow only).
    """

    def __init__(self, blocks: list[nn.Module], head: nn.Linear, n_action: int):
        super().__init__()
        self.blocks = nn.ModuleList(blocks)
        self.head = head
        self.n_action = n_action

    def forward(self, s: Tensor, R: Tensor, p: Tensor, proj: Tensor | None = None) -> Tensor:
        last = len(self.blocks) - 1
        for i, block in enumerate(self.blocks):
            # the last block computes only the action tokens' outputs (all are attended to)
            queries = self.n_action if i == last else None
            if i == 0 and proj is not None:  # the first IPA's to_in(s), given
                s = block(s, R, p, queries=queries, proj=proj)
            else:
                s = block(s, R, p, queries=queries)
        return self.head(s)


def _action_tokens(action_pos: Tensor, pose_in: nn.Module | None, p: Tensor, R: Tensor,
                   obs_s: Tensor, obs_R: Tensor, obs_p: Tensor, t_emb: Tensor
                   ) -> tuple[Tensor, Tensor, Tensor]:
    """All tokens (s (B, N_t, D), R (B, N_t, 3, 3), p (B, N_t, 3)), action tokens first, for
    action frames p (B, T_p, 2, 3), R (B, T_p, 2, 3, 3), the observation tokens and t_emb
    (B, D); ``pose_in``: noIPA's pose embedding (None for ActionFlow)."""
    B, n = p.shape[0], action_pos.shape[0]
    R_a = R.reshape(B, n, 3, 3)
    p_a = LENGTH_SCALE * p.reshape(B, n, 3)
    s_a = action_pos.to(p.dtype).expand(B, -1, -1)
    if pose_in is not None:
        s_a = s_a + pose_in(torch.cat([p_a, R_a.flatten(-2)], dim=-1))
    s = torch.cat([s_a, obs_s], dim=1) + t_emb[:, None, :]
    return s, torch.cat([R_a, obs_R], dim=1), torch.cat([p_a, obs_p], dim=1)


class _Step(nn.Module):
    """One Euler step of the sampler: tokens at the current action poses, encoder, head and
    the update of eq. 8.15 (a module of its own so that the whole step is traced or compiled
    as one graph; it shares the policy's parameters and is not one of its submodules).

    ``forward(p (B, T_p, 2, 3), R (B, T_p, 2, 3, 3), obs_s, obs_R, obs_p, t_emb (B, D), dt
    (), *first) -> (p, R, grip (B, T_p, 2))``: the next poses and this step's gripper
    prediction; ``first`` (ActionFlow): the parts of the first IPA's input projection, see
    :meth:`ActionFlowPolicy._first_projection`.
    """

    def __init__(self, policy: ActionFlowPolicy):
        super().__init__()
        self.action_pos = policy.action_pos
        self.pose_in = policy.pose_in
        self.encoder = policy.encoder

    def forward(self, p: Tensor, R: Tensor, obs_s: Tensor, obs_R: Tensor, obs_p: Tensor,
                t_emb: Tensor, dt: Tensor, *first: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        tokens = _action_tokens(self.action_pos, self.pose_in, p, R, obs_s, obs_R, obs_p, t_emb)
        # ActionFlow: the first IPA's to_in of the tokens = a part fixed over the chunk plus
        # this step's time term (first = (base (B, N_t, F), time (B, F)))
        proj = first[0] + first[1][:, None] if first else None
        out = self.encoder(*tokens, proj=proj).view(*p.shape[:-1], 7)
        p, R = euler_step(p, R, out[..., :3], out[..., 3:6], dt)
        return p, R, out[..., 6]


class _Mish(nn.Module):
    """Mish, x tanh(softplus(x)): the function of ``nn.Mish`` from three ATen kernels, about
    1.6x faster forward and backward than its fused CPU kernel."""

    def forward(self, x: Tensor) -> Tensor:
        return x * torch.tanh(nn.functional.softplus(x))


def _mlp(d_in: int, d_emb: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d_emb), _Mish(), nn.Linear(d_emb, d_emb))


def _check_tcp_index(tcp_index: tuple[int, int] | None, poses: int) -> tuple[int, int]:
    if tcp_index is None:
        return poses - 2, poses - 1
    if len(tcp_index) != 2:
        raise ConfigError(f"tcp_index must be (left, right), got {tcp_index!r}")
    left, right = (int(i) for i in tcp_index)
    if left == right or not (0 <= left < poses and 0 <= right < poses):
        raise ConfigError(f"tcp_index {tcp_index!r} must be two distinct indices in "
                          f"[0, {poses}) (the observed poses)")
    return left, right


class ActionFlowPolicy(Policy):
    """ActionFlow (``kind='actionflow'``, IPA) or noIPA (``kind='noipa'``); module doc.

    Args:
        config: hyperparameters (T_o, T_p, D_emb, heads, layers, dropout, flow steps).
        poses: N, the observed poses per step.
        features: F, the feature width per observed pose (0: none).
        tcp_index: (left, right) indices of the TCPs among the N poses; ``None``: the last
            two (see the module doc for the tasks where that is wrong).
    """

    form = "pose"

    def __init__(self, config: PolicyConfig, poses: int, features: int,
                 tcp_index: tuple[int, int] | None = None):
        super().__init__()
        if config.kind not in ("actionflow", "noipa"):
            raise ConfigError(f"ActionFlowPolicy is actionflow or noipa, not {config.kind!r}")
        if poses < 2:
            raise ConfigError(f"need at least the two TCP poses, got poses = {poses}")
        if features < 0:
            raise ConfigError(f"features must be >= 0, got {features}")
        self.config = config
        self.poses, self.features = poses, features
        self.register_buffer("tcp_index", torch.tensor(_check_tcp_index(tcp_index, poses)))
        D = config.d_emb
        T_o, T_p = config.obs_horizon, config.pred_horizon
        self.obs_in = _mlp(features, D) if features else None
        self.pose_in = _mlp(3 + 9, D) if config.kind == "noipa" else None
        self.action_pos = nn.Parameter(0.02 * torch.randn(T_p * ARMS, D))
        self.obs_pos = nn.Parameter(0.02 * torch.randn(T_o * poses, D))
        self.time_in = nn.Sequential(SinusoidalEmbedding(D, float(config.train_steps)),
                                     nn.Linear(D, 4 * D), _Mish(), nn.Linear(4 * D, D))
        if config.kind == "actionflow":
            blocks = [IPABlock(D, config.heads, dropout=config.dropout, ipa=config.ipa)
                      for _ in range(config.layers)]
        else:
            blocks = [MHABlock(D, config.heads, dropout=config.dropout)
                      for _ in range(config.layers)]
        self.encoder = _Encoder(blocks, nn.Linear(D, 7), T_p * ARMS)

    # ------------------------------------------------------------------ inputs
    def _check_obs(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        for key in ("obs_poses", "obs_features"):
            if key not in batch:
                raise InvalidTargetError(f"pose batch lacks {key!r} (has {sorted(batch)})")
        poses, feats = batch["obs_poses"], batch["obs_features"]
        T_o, N, F = self.config.obs_horizon, self.poses, self.features
        if poses.ndim != 4 or poses.shape[1:] != (T_o, N, 7):
            raise InvalidTargetError(f"obs_poses must be (B, T_o, N, 7) = (B, {T_o}, {N}, 7), "
                                     f"got {tuple(poses.shape)}")
        if feats.shape != (*poses.shape[:3], F):
            raise InvalidTargetError(f"obs_features must be (B, T_o, N, F) = "
                                     f"{(*poses.shape[:3], F)}, got {tuple(feats.shape)}")
        if not (poses.is_floating_point() and bool(torch.isfinite(poses).all())):
            raise InvalidTargetError("obs_poses must be finite floating-point values")
        if not bool(torch.isfinite(feats).all()):
            raise InvalidTargetError("obs_features must be finite")
        return poses, feats.to(poses.dtype)

    def _check_actions(self, batch: dict[str, Tensor], B: int) -> Tensor:
        if "action_poses" not in batch:
            raise InvalidTargetError(f"pose batch lacks 'action_poses' (has {sorted(batch)})")
        a = batch["action_poses"]
        shape = (B, self.config.pred_horizon, ARMS, 8)
        if a.shape != shape:
            raise InvalidTargetError(f"action_poses must be (B, T_p, 2, 8) = {shape}, "
                                     f"got {tuple(a.shape)}")
        if not (a.is_floating_point() and bool(torch.isfinite(a).all())):
            raise InvalidTargetError("action_poses must be finite floating-point values")
        return a

    # ------------------------------------------------------------------ model
    def _pose_embedding(self, R: Tensor, p: Tensor) -> Tensor:
        """noIPA: MLP of (scaled position, row-major R) (..., 12) -> (..., D).

        The thesis feeds (p, quaternion) (7,). Any one-signed quaternion (e.g. w ≥ 0) jumps
        to −q where w crosses 0, and kinbi's downward TCPs sit right there (w ≈ 0.01), so a
        rotation of a fraction of a degree flips the input. The matrix entries are the
        quadratic, sign-free function of q: continuous, same information.
        """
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
        lin = self.encoder.blocks[0].attn.to_in
        B = obs.s.shape[0]
        # (2 T_p, F)
        base_a = nn.functional.linear(self.action_pos.to(obs.s.dtype), lin.weight, lin.bias)
        base = torch.cat([base_a.expand(B, -1, -1), lin(obs.s)], dim=1)
        return base, nn.functional.linear(t_emb, lin.weight)

    def _tokens(self, p: Tensor, R: Tensor, obs: ObsTokens, t_emb: Tensor
                ) -> tuple[Tensor, Tensor, Tensor]:
        """All tokens (s (B, N_t, D), R (B, N_t, 3, 3), p (B, N_t, 3)), action tokens first,
        for action frames p (B, T_p, 2, 3), R (B, T_p, 2, 3, 3) and t_emb (B, D)."""
        return _action_tokens(self.action_pos, self.pose_in, p, R, obs.s, obs.R, obs.p, t_emb)

    def _split(self, out: Tensor) -> Velocity:
        """Head output (B, 2 T_p, 7) as per-arm velocities and gripper."""
        out = out.view(out.shape[0], self.config.pred_horizon, ARMS, 7)
        return Velocity(out[..., :3], out[..., 3:6], out[..., 6])

    def initial_poses(self, obs: ObsTokens, generators: Generators
                      ) -> tuple[Tensor, Tensor]:
        """Scene-attached noise (p0 (B, T_p, 2, 3), R0 (B, T_p, 2, 3, 3)), module doc;
        ``generators``: one for the batch or one per row (:mod:`kinbi.learn.noise`)."""
        B = obs.tcp_p.shape[0]
        dtype, device = obs.tcp_p.dtype, obs.tcp_p.device
        per_row = rows(generators, B)
        if per_row is None:
            eps, U = self._draws(B, generators, dtype)
        else:  # each row's ε then ω from its own generator
            draws = [self._draws(1, g, dtype) for g in per_row]
            eps, U = (torch.cat(x) for x in zip(*draws, strict=True))
        eps, U = eps.to(device), U.to(device)
        if self.config.noise == "thesis":  # RANDN(R³, SO(3)) in the world frame
            return THESIS_POSITION_NOISE * eps, U
        R_tcp = obs.tcp_R[:, None]  # (B, 1, 2, 3, 3)
        p0 = obs.tcp_p[:, None] + POSITION_NOISE * (R_tcp @ eps[..., None]).squeeze(-1)
        return p0, R_tcp @ U

    def _draws(self, B: int, generator: torch.Generator | None, dtype: torch.dtype
               ) -> tuple[Tensor, Tensor]:
        """ε (B, T_p, 2, 3) and U (B, T_p, 2, 3, 3) of :meth:`initial_poses`, on the CPU."""
        T_p = self.config.pred_horizon
        eps = torch.randn(B, T_p, ARMS, 3, generator=generator, dtype=dtype)
        if ROTATION_NOISE is None or self.config.noise == "thesis":
            return eps, random_rotation((B, T_p, ARMS), generator, dtype=dtype)
        return eps, so3_exp(ROTATION_NOISE * torch.randn(B, T_p, ARMS, 3,
                                                         generator=generator, dtype=dtype))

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
        action = self._check_actions(batch, B).to(obs_poses.dtype)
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
        return _Step(self)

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

    def sample_with(self, step, batch: dict[str, Tensor],
                    generators: Generators = None) -> dict[str, Tensor]:
        """A chunk {"action_poses": (B, T_p, 2, 8)} (position, wxyz with w ≥ 0, gripper)
        by algorithm 8.6, every Euler step computed by ``step`` (a :class:`_Step`)."""
        obs, p, R = self.prepare_flow(batch, generators)
        B = p.shape[0]
        times = self.flow_times(p.dtype, p.device)
        t_emb = self.time_in(times[:-1])  # (K, D): every step's embedding in one call
        first = self._first_projection(obs, t_emb)  # (base, (K, F)) or None
        grip = torch.zeros(p.shape[:-1], dtype=p.dtype, device=p.device)
        for k in range(times.numel() - 1):
            args = (p, R, obs.s, obs.R, obs.p, t_emb[k].expand(B, -1), times[k + 1] - times[k])
            if first is not None:
                args += (first[0], first[1][k].expand(B, -1))
            p, R, grip = step(*args)
        chunk = torch.cat([p, matrix_to_quat(R), grip.clamp(-1.0, 1.0)[..., None]], dim=-1)
        return {"action_poses": chunk}
