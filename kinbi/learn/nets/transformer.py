"""The conditional transformer of Diffusion Policy and Flow Matching (thesis figure 8.3).

T_p action tokens (the noisy action chunk, one token per step, embedded linearly, plus a
learnable position per token) run through N decoder layers: causal self-attention among
the action tokens, cross-attention to a conditioning sequence, and an MLP. The
conditioning sequence holds one token for the diffusion step / flow time (sinusoidal
embedding through an MLP) and T_o tokens of encoded observations (an MLP per step), each
with a learnable position. A final LayerNorm and linear head give one output per action
token: the predicted noise ε (Diffusion Policy) or velocity (Flow Matching).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from kinbi.errors import ConfigError


class SinusoidalEmbedding(nn.Module):
    """Transformer-style embedding of a scalar: [sin(x ω_i), cos(x ω_i)], ω_i = 10000^(−2i/d).

    ``x`` (B,) → (B, dim); flow times in [0, 1] are scaled by ``scale`` (e.g. 100) first so
    that they spread over the frequencies like integer diffusion steps.
    """

    def __init__(self, dim: int, scale: float = 1.0):
        super().__init__()
        if dim % 2:
            raise ConfigError(f"sinusoidal embedding dimension must be even, got {dim}")
        self.dim, self.scale = dim, scale

    def forward(self, x: Tensor) -> Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=x.dtype,
                                                              device=x.device) / half)
        angles = (x * self.scale)[:, None] * freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class ConditionalTransformer(nn.Module):
    """v(a_t (B, T_p, A), obs (B, T_o, D_obs), t (B,)) → (B, T_p, A) (see module doc).

    Attributes set from the arguments: ``d_emb`` embedding width, ``heads``, ``layers``
    decoder layers, ``time_scale`` multiplying t before its sinusoidal embedding.
    """

    def __init__(self, action_dim: int, obs_dim: int, obs_horizon: int, pred_horizon: int,
                 d_emb: int = 64, heads: int = 4, layers: int = 4, dropout: float = 0.0,
                 time_scale: float = 1.0):
        super().__init__()
        if d_emb % heads:
            raise ConfigError(f"d_emb ({d_emb}) must be divisible by heads ({heads})")
        self.pred_horizon = pred_horizon
        self.action_in = nn.Linear(action_dim, d_emb)
        self.action_pos = nn.Parameter(torch.zeros(1, pred_horizon, d_emb))
        self.obs_in = nn.Sequential(nn.Linear(obs_dim, d_emb), nn.Mish(),
                                    nn.Linear(d_emb, d_emb))
        self.time_in = nn.Sequential(SinusoidalEmbedding(d_emb, time_scale),
                                     nn.Linear(d_emb, 4 * d_emb), nn.Mish(),
                                     nn.Linear(4 * d_emb, d_emb))
        self.cond_pos = nn.Parameter(torch.zeros(1, obs_horizon + 1, d_emb))
        layer = nn.TransformerDecoderLayer(d_emb, heads, 4 * d_emb, dropout,
                                           activation="gelu", batch_first=True,
                                           norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, layers)
        self.norm = nn.LayerNorm(d_emb)
        self.head = nn.Linear(d_emb, action_dim)
        mask = torch.triu(torch.full((pred_horizon, pred_horizon), float("-inf")), 1)
        self.register_buffer("causal_mask", mask, persistent=False)
        nn.init.normal_(self.action_pos, std=0.02)
        nn.init.normal_(self.cond_pos, std=0.02)

    def forward(self, a_t: Tensor, obs: Tensor, t: Tensor) -> Tensor:
        cond = torch.cat([self.time_in(t)[:, None, :], self.obs_in(obs)], dim=1) \
            + self.cond_pos
        x = self.action_in(a_t) + self.action_pos
        x = self.decoder(x, cond, tgt_mask=self.causal_mask.to(x.dtype))
        return self.head(self.norm(x))
