"""The pose-token network of ActionFlow and noIPA: its tokens, encoder and sampler step.

One token per pose: N_t = 2 T_p + N T_o tokens (action tokens first, arm by arm within a
step, then observation tokens, pose by pose within a step), each carrying a frame (p, R)
and a feature vector of width D_emb. Positions enter the network multiplied by
:data:`LENGTH_SCALE` (decimetres): a fixed scale maps a rigid transform to a rigid
transform, so invariance is untouched. The policy itself is
:class:`~kinbi.learn.policies.actionflow.ActionFlowPolicy`.

Which observed poses are the TCPs: ``tcp_index = (left, right)``, indices into the N
observed poses (the dataset's ``pose_names``; see :func:`tcp_index_from_names`). The policy
keeps it in a persistent buffer, so it travels with the weights in a checkpoint and a policy
rebuilt with the default is corrected by ``load_state_dict``. The default ``None`` means the
last two poses, which holds when every object name sorts before ``left_tcp`` (lift,
handover, pick_place, place_ball) but not for hinged_bin, peg_in_hole, quad_insert or
transport: build those with ``tcp_index_from_names(dataset.pose_names)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple, Protocol

import torch
from torch import Tensor, nn

from kinbi.errors import ConfigError, InvalidTargetError
from kinbi.learn.pose_flow import euler_step

ARMS = 2
"""N_a: the two arms, left then right (the order of ``action_poses``)."""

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


class Encoder(nn.Module):
    """The encoder blocks and the linear head (a module of its own so it can be compiled).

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


def action_tokens(action_pos: Tensor, pose_in: nn.Module | None, p: Tensor, R: Tensor,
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


class FlowModel(Protocol):
    """What :class:`FlowStep` runs of its policy (an
    :class:`~kinbi.learn.policies.actionflow.ActionFlowPolicy`, whose module imports this
    one)."""

    @property
    def action_pos(self) -> Tensor:
        """The action tokens' position parameters (2 T_p, D)."""
        ...

    @property
    def pose_in(self) -> nn.Module | None:
        """noIPA's pose embedding (None for ActionFlow)."""
        ...

    @property
    def encoder(self) -> Encoder:
        """The encoder blocks and the head."""
        ...


class FlowStep(nn.Module):
    """One Euler step of the sampler: tokens at the current action poses, encoder, head and
    the update of eq. 8.15 (a module of its own so that the whole step is compiled
    as one graph; it shares the policy's parameters and is not one of its submodules).

    ``forward(p (B, T_p, 2, 3), R (B, T_p, 2, 3, 3), obs_s, obs_R, obs_p, t_emb (B, D), dt
    (), *first) -> (p, R, grip (B, T_p, 2))``: the next poses and this step's gripper
    prediction; ``first`` (ActionFlow): the parts of the first IPA's input projection, see
    :meth:`~kinbi.learn.policies.actionflow.ActionFlowPolicy._first_projection`.
    ``policy``: the :class:`~kinbi.learn.policies.actionflow.ActionFlowPolicy` whose
    ``action_pos``, ``pose_in`` and ``encoder`` it runs.
    """

    def __init__(self, policy: FlowModel):
        super().__init__()
        self.action_pos = policy.action_pos
        self.pose_in = policy.pose_in
        self.encoder = policy.encoder

    def forward(self, p: Tensor, R: Tensor, obs_s: Tensor, obs_R: Tensor, obs_p: Tensor,
                t_emb: Tensor, dt: Tensor, *first: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        tokens = action_tokens(self.action_pos, self.pose_in, p, R, obs_s, obs_R, obs_p, t_emb)
        # ActionFlow: the first IPA's to_in of the tokens = a part fixed over the chunk plus
        # this step's time term (first = (base (B, N_t, F), time (B, F)))
        proj = first[0] + first[1][:, None] if first else None
        out = self.encoder(*tokens, proj=proj).view(*p.shape[:-1], 7)
        p, R = euler_step(p, R, out[..., :3], out[..., 3:6], dt)
        return p, R, out[..., 6]


class Mish(nn.Module):
    """Mish, x tanh(softplus(x)): the function of ``nn.Mish`` from three ATen kernels, about
    1.6x faster forward and backward than its fused CPU kernel."""

    def forward(self, x: Tensor) -> Tensor:
        return x * torch.tanh(nn.functional.softplus(x))


def mlp(d_in: int, d_emb: int) -> nn.Sequential:
    """An embedding MLP d_in -> D -> D with Mish between."""
    return nn.Sequential(nn.Linear(d_in, d_emb), Mish(), nn.Linear(d_emb, d_emb))


def check_tcp_index(tcp_index: tuple[int, int] | None, poses: int) -> tuple[int, int]:
    """``tcp_index`` as (left, right) indices into ``poses`` observed poses (``None``: the
    last two), else ConfigError."""
    if tcp_index is None:
        return poses - 2, poses - 1
    if len(tcp_index) != 2:
        raise ConfigError(f"tcp_index must be (left, right), got {tcp_index!r}")
    left, right = (int(i) for i in tcp_index)
    if left == right or not (0 <= left < poses and 0 <= right < poses):
        raise ConfigError(f"tcp_index {tcp_index!r} must be two distinct indices in "
                          f"[0, {poses}) (the observed poses)")
    return left, right




def check_obs(batch: dict[str, Tensor], obs_horizon: int, poses: int, features: int
              ) -> tuple[Tensor, Tensor]:
    """The batch's ``obs_poses`` (B, T_o, N, 7) and ``obs_features`` (B, T_o, N, F) (in the
    poses' dtype), checked: InvalidTargetError for a missing key, a wrong shape or a value
    that is not finite."""
    for key in ("obs_poses", "obs_features"):
        if key not in batch:
            raise InvalidTargetError(f"pose batch lacks {key!r} (has {sorted(batch)})")
    obs_poses, feats = batch["obs_poses"], batch["obs_features"]
    T_o, N, F = obs_horizon, poses, features
    if obs_poses.ndim != 4 or obs_poses.shape[1:] != (T_o, N, 7):
        raise InvalidTargetError(f"obs_poses must be (B, T_o, N, 7) = (B, {T_o}, {N}, 7), "
                                 f"got {tuple(obs_poses.shape)}")
    if feats.shape != (*obs_poses.shape[:3], F):
        raise InvalidTargetError(f"obs_features must be (B, T_o, N, F) = "
                                 f"{(*obs_poses.shape[:3], F)}, got {tuple(feats.shape)}")
    if not (obs_poses.is_floating_point() and bool(torch.isfinite(obs_poses).all())):
        raise InvalidTargetError("obs_poses must be finite floating-point values")
    if not bool(torch.isfinite(feats).all()):
        raise InvalidTargetError("obs_features must be finite")
    return obs_poses, feats.to(obs_poses.dtype)


def check_actions(batch: dict[str, Tensor], B: int, pred_horizon: int) -> Tensor:
    """The batch's ``action_poses`` (B, T_p, 2, 8), checked like :func:`check_obs`."""
    if "action_poses" not in batch:
        raise InvalidTargetError(f"pose batch lacks 'action_poses' (has {sorted(batch)})")
    a = batch["action_poses"]
    shape = (B, pred_horizon, ARMS, 8)
    if a.shape != shape:
        raise InvalidTargetError(f"action_poses must be (B, T_p, 2, 8) = {shape}, "
                                 f"got {tuple(a.shape)}")
    if not (a.is_floating_point() and bool(torch.isfinite(a).all())):
        raise InvalidTargetError("action_poses must be finite floating-point values")
    return a
