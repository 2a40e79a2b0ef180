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
- ``layers`` encoder blocks: :class:`~kinbi.learn.nets.ipa.IPABlock` (ActionFlow), or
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
generator (ActionFlow only).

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
the last block computes only the action tokens' outputs (the head reads nothing else). In
eval mode the whole step (:class:`_Step`) runs as a TorchScript trace per input shape, or
with ``compile_sampler`` compiled by ``torch.compile``; in float32 on CPU all K steps of a
chunk run in one call of the C sampler instead (:attr:`native_sampler`,
:mod:`kinbi.learn.native.actionflow`; ActionFlow: 17 ms per chunk on one core of the 2-core
EPYC, 13 ms on two, against 79 ms traced and 35 ms compiled).
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor, nn

from kinbi.errors import ConfigError, InvalidTargetError
from kinbi.learn.lie_torch import matrix_to_quat, quat_to_matrix, random_rotation, so3_exp
from kinbi.learn.native.actionflow import NativeSampler
from kinbi.learn.native.build import NativeUnavailableError
from kinbi.learn.nets.ipa import IPABlock, MHABlock
from kinbi.learn.nets.transformer import SinusoidalEmbedding
from kinbi.learn.policies.base import Policy, PolicyConfig, compile_for_inference
from kinbi.learn.pose_flow import euler_step, interpolate_with_target, pose_flow_loss
from kinbi.learn.schedules import exponential_flow_times, sample_flow_times

ARMS = 2
"""N_a: the two arms, left then right (the order of ``action_poses``)."""

POSITION_NOISE = 0.1
"""σ_p [m]: standard deviation of the initial positions around the TCP (in its frame)."""

ROTATION_NOISE: float | None = 0.5
"""σ_r [rad] of the initial rotations R0 = R_tcp Exp(σ_r ω), ω ~ N(0, I₃); None: uniform."""

LENGTH_SCALE = 10.0
"""Positions enter the network in units of 1 / LENGTH_SCALE m (decimetres)."""

TCP_NAMES = ("left_tcp", "right_tcp")


def tcp_index_from_names(pose_names: Sequence[str]) -> tuple[int, int]:
    """Indices (left, right) of ``left_tcp`` and ``right_tcp`` in the observed pose names."""
    missing = [n for n in TCP_NAMES if n not in pose_names]
    if missing:
        raise ConfigError(f"pose names {list(pose_names)} lack {missing}")
    return pose_names.index(TCP_NAMES[0]), pose_names.index(TCP_NAMES[1])


class NativeFallbackWarning(UserWarning):
    """The C sampler could not be built or loaded; the torch sampler runs instead."""


class _NativePlan(NamedTuple):
    """The C sampler of one token count and its chunk-independent inputs."""

    sampler: NativeSampler
    dt: Tensor
    """Steps Δt_k of the exponential schedule (K,)."""
    t_emb: Tensor
    """Time embeddings of the K steps (K, D)."""
    time_part: Tensor | None
    """ActionFlow: the first IPA's to_in weight times each t_emb (K, F); noIPA: None."""
    params: list[Tensor]
    versions: tuple[tuple[int, int], ...]
    """:func:`_weights_key` of the parameters when packed (a change means stale weights)."""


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


def _weights_key(params: list[Tensor]) -> tuple[tuple[int, int], ...]:
    """(in-place version, storage address) of every parameter: weights changed in place
    (load_state_dict, an optimiser step) bump the version, ``.data =`` moves the address."""
    return tuple((t._version, t.data_ptr()) for t in params)


@contextlib.contextmanager
def _torch_threads(n: int):
    """torch's intra-op threads set to ``n`` inside the block, restored after it."""
    before = torch.get_num_threads()
    if before != n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if before != n:
            torch.set_num_threads(before)


def _unchecked_guards() -> contextlib.AbstractContextManager:
    """Calls of compiled functions skip re-evaluating their guards (``torch.compile`` stance
    ``skip_guard_eval_unsafe``, torch >= 2.6; no change on older versions)."""
    try:
        return torch.compiler.set_stance("default", skip_guard_eval_unsafe=True)
    except (AttributeError, TypeError):
        return contextlib.nullcontext()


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
    native_sampler: bool = True
    """Eval-mode sampling in float32 on CPU: all flow steps of a chunk in one call of the C
    sampler (:mod:`kinbi.learn.native.actionflow`), the same arithmetic to float32 rounding
    and about twice as fast as ``compile_sampler``; where it cannot be built (no C
    compiler, no AVX2/FMA) the TorchScript / compiled step runs, after one warning. Not
    saved with the weights."""
    native_threads: int = 1
    """Threads of the C sampler: 1, or 2 for a second core that is otherwise idle (13.1
    instead of 17.4 ms per ActionFlow chunk here; with that core busy, 25 ms median and up to
    144 ms, against 17.5 ms on one thread, so one is the default)."""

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
            blocks = [IPABlock(D, config.heads, dropout=config.dropout)
                      for _ in range(config.layers)]
        else:
            blocks = [MHABlock(D, config.heads, dropout=config.dropout)
                      for _ in range(config.layers)]
        self.encoder = _Encoder(blocks, nn.Linear(D, 7), T_p * ARMS)
        self._traced: dict[tuple, nn.Module] = {}
        self._native: dict[int, _NativePlan] = {}  # per observation-token count
        self.compile_sampler = False

    # ------------------------------------------------------------------ tracing
    def train(self, mode: bool = True) -> ActionFlowPolicy:
        self._traced.clear()  # traced graphs are for inference only
        self._native.clear()
        return super().train(mode)

    def _apply(self, fn, recurse: bool = True):
        self._traced.clear()  # .to() / .double() may replace the tensors a trace holds
        self._native.clear()
        return super()._apply(fn, recurse)

    def _native_plan(self, obs_poses: Tensor) -> _NativePlan | None:
        """The C sampler, packed from the current weights, with the chunk-independent time
        inputs; None where it does not apply (training, weights or observations not float32
        on CPU, switched off, or not buildable here: warned)."""
        if (self.training or not self.native_sampler
                or obs_poses.dtype != torch.float32 or obs_poses.device.type != "cpu"
                or self.action_pos.dtype != torch.float32):
            return None
        n_obs = self.config.obs_horizon * self.poses
        plan = self._native.get(n_obs)
        if plan is not None and plan.versions == _weights_key(plan.params):
            return plan
        self._native.clear()
        try:
            n_action = ARMS * self.config.pred_horizon
            K = self.config.inference_steps
            sampler = NativeSampler(self.encoder, n_action, n_action + n_obs, K, LENGTH_SCALE,
                                    self.pose_in)
        except NativeUnavailableError as exc:  # remembered by build.load: no rebuild per chunk
            warnings.warn(f"C sampler unavailable, using the torch sampler: {exc}",
                          NativeFallbackWarning, stacklevel=3)
            return None
        except ConfigError as exc:  # sizes the C sampler does not implement
            warnings.warn(f"C sampler not used for this model, using the torch sampler: {exc}",
                          NativeFallbackWarning, stacklevel=3)
            self.native_sampler = False
            return None
        times = exponential_flow_times(K, self.config.train_steps)
        t_emb = self.time_in(times[:-1])  # (K, D)
        time_part = None if self.pose_in is not None else nn.functional.linear(
            t_emb, self.encoder.blocks[0].attn.to_in.weight)  # ActionFlow only
        params = list(self.parameters())
        plan = _NativePlan(sampler, times[1:] - times[:-1], t_emb, time_part, params,
                           _weights_key(params))
        self._native[n_obs] = plan
        return plan

    def _sample_native(self, plan: _NativePlan, obs: ObsTokens, p: Tensor, R: Tensor
                       ) -> Tensor:
        """The flow of :meth:`sample` in C, one scene of the batch at a time: the chunk
        (B, T_p, 2, 8)."""
        B = p.shape[0]
        s_fixed = torch.cat([self.action_pos.expand(B, -1, -1), obs.s], dim=1)
        base = None  # ActionFlow: the first IPA's to_in without the time term
        if self.pose_in is None:
            base = self.encoder.blocks[0].attn.to_in(s_fixed)
        chunks = [plan.sampler.run(s_fixed[b], obs.R[b], obs.p[b],
                                   None if base is None else base[b], plan.time_part,
                                   plan.t_emb, plan.dt, p[b].reshape(-1, 3),
                                   R[b].reshape(-1, 3, 3), self.native_threads)[2]
                  for b in range(B)]
        return torch.stack(chunks).view(*p.shape[:-1], 8)

    def _inference_step(self, args: tuple[Tensor, ...]) -> nn.Module:
        """The sampler step (:class:`_Step`) for these inputs, per input shape: eager in
        training mode; in eval mode traced with TorchScript (the same operations with far
        less per-operation overhead at batch 1 on CPU) or, with ``compile_sampler``,
        compiled by Inductor (about half the trace's time per chunk at batch 1 on CPU, after
        a compile of tens of seconds per shape, cached on disk by Inductor; the trace if
        compiling fails)."""
        step = _Step(self)
        if self.training:
            return step
        key = tuple((tuple(a.shape), a.dtype, a.device) for a in args) + (self.compile_sampler,)
        if key not in self._traced:
            compiled = compile_for_inference(step, args) if self.compile_sampler else None
            if compiled is None:
                with warnings.catch_warnings():  # the blocks' shape checks become constants
                    warnings.simplefilter("ignore", torch.jit.TracerWarning)
                    compiled = torch.jit.trace(step, args, check_trace=False)
            self._traced[key] = compiled
        return self._traced[key]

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

    def encode_observations(self, obs_poses: Tensor, obs_features: Tensor) -> ObsTokens:
        """Observation tokens of (B, T_o, N, 7) poses and (B, T_o, N, F) features."""
        B = obs_poses.shape[0]
        R = quat_to_matrix(obs_poses[..., 3:])  # (B, T_o, N, 3, 3)
        p = obs_poses[..., :3]
        left, right = int(self.tcp_index[0]), int(self.tcp_index[1])
        tcp_R, tcp_p = R[:, -1, [left, right]], p[:, -1, [left, right]]
        R, p = R.flatten(1, 2), LENGTH_SCALE * p.flatten(1, 2)
        s = self.obs_pos.to(obs_poses.dtype).expand(B, -1, -1)
        if self.obs_in is not None:
            s = s + self.obs_in(obs_features.flatten(1, 2))
        if self.pose_in is not None:
            s = s + self._pose_embedding(R, p)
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

    def initial_poses(self, obs: ObsTokens, generator: torch.Generator | None
                      ) -> tuple[Tensor, Tensor]:
        """Scene-attached noise (p0 (B, T_p, 2, 3), R0 (B, T_p, 2, 3, 3)), module doc."""
        B, T_p = obs.tcp_p.shape[0], self.config.pred_horizon
        dtype, device = obs.tcp_p.dtype, obs.tcp_p.device
        eps = torch.randn(B, T_p, ARMS, 3, generator=generator, dtype=dtype, device=device)
        if ROTATION_NOISE is None:
            U = random_rotation((B, T_p, ARMS), generator, dtype=dtype, device=device)
        else:
            U = so3_exp(ROTATION_NOISE * torch.randn(B, T_p, ARMS, 3, generator=generator,
                                                     dtype=dtype, device=device))
        R_tcp = obs.tcp_R[:, None]  # (B, 1, 2, 3, 3)
        p0 = obs.tcp_p[:, None] + POSITION_NOISE * (R_tcp @ eps[..., None]).squeeze(-1)
        return p0, R_tcp @ U

    # ------------------------------------------------------------------ policy
    def forward(self, batch: dict[str, Tensor],
                generator: torch.Generator | None = None) -> Tensor:
        """Loss of eq. 8.14 (a scalar) on a batch of pose windows (algorithm 8.5)."""
        obs_poses, obs_features = self._check_obs(batch)
        B = obs_poses.shape[0]
        action = self._check_actions(batch, B).to(obs_poses.dtype)
        obs = self.encode_observations(obs_poses, obs_features)
        t = sample_flow_times((B,), generator, self.config.train_steps, obs_poses.dtype,
                              obs_poses.device)
        p0, R0 = self.initial_poses(obs, generator)
        p1, R1 = action[..., :3], quat_to_matrix(action[..., 3:7])
        t_b = t[:, None, None]  # (B, 1, 1) against the (B, T_p, 2) poses
        p_t, R_t, u_p, u_r = interpolate_with_target(p0, R0, p1, R1, t_b)
        v = self.velocity(p_t, R_t, obs, t)
        return pose_flow_loss(v.u_p, v.u_r, v.grip, u_p, u_r, action[..., 7]).total

    @torch.no_grad()
    def sample(self, batch: dict[str, Tensor],
               generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """A chunk {"action_poses": (B, T_p, 2, 8)} (position, wxyz with w ≥ 0, gripper)."""
        obs_poses, obs_features = self._check_obs(batch)
        plan = self._native_plan(obs_poses)
        if plan is not None:
            # torch on one thread meanwhile: its idle OpenMP workers would otherwise spin on
            # the core of the C sampler's second thread (measured: 19.5 instead of 12.9 ms)
            with _torch_threads(1):
                obs = self.encode_observations(obs_poses, obs_features)
                p, R = self.initial_poses(obs, generator)
                return {"action_poses": self._sample_native(plan, obs, p, R)}
        B = obs_poses.shape[0]
        obs = self.encode_observations(obs_poses, obs_features)
        p, R = self.initial_poses(obs, generator)
        times = exponential_flow_times(self.config.inference_steps, self.config.train_steps,
                                       dtype=obs_poses.dtype, device=obs_poses.device)
        t_emb = self.time_in(times[:-1])  # (K, D): every step's embedding in one call
        first = self._first_projection(obs, t_emb)  # (base, (K, F)) or None
        grip = torch.zeros(p.shape[:-1], dtype=p.dtype, device=p.device)

        def step_args(k: int, p: Tensor, R: Tensor) -> tuple[Tensor, ...]:
            args = (p, R, obs.s, obs.R, obs.p, t_emb[k].expand(B, -1), times[k + 1] - times[k])
            return args if first is None else args + (first[0], first[1][k].expand(B, -1))

        step = self._inference_step(step_args(0, p, R))
        # a compiled step was compiled (guards evaluated) for exactly these inputs: the
        # loop skips re-checking its guards on every call (about 5 % of a chunk)
        compiled = self.compile_sampler and not self.training \
            and not isinstance(step, torch.jit.ScriptModule)
        with _unchecked_guards() if compiled else contextlib.nullcontext():
            for k in range(times.numel() - 1):
                p, R, grip = step(*step_args(k, p, R))
        chunk = torch.cat([p, matrix_to_quat(R), grip.clamp(-1.0, 1.0)[..., None]], dim=-1)
        return {"action_poses": chunk}
