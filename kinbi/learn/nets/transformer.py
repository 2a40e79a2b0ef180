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
from typing import cast

import torch
from torch import Tensor, nn

from kinbi.errors import ConfigError
from kinbi.learn.nets.attention import multi_head, softmax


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

    causal_mask: Tensor
    """The additive causal self-attention mask of the action tokens (T_p, T_p): −inf above
    the diagonal (a buffer, not saved)."""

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
        return self.decode(a_t, self.obs_in(obs), self.time_in(t))

    def decode(self, a_t: Tensor, obs_emb: Tensor, t_emb: Tensor) -> Tensor:
        """The output for a_t (B, T_p, A) given the encoded observations obs_emb =
        ``obs_in(obs)`` (B, T_o, D) and the time embedding t_emb = ``time_in(t)`` (B, D): the
        part of :meth:`forward` that changes from one sampler step to the next."""
        cond = torch.cat([t_emb[:, None, :], obs_emb], dim=1) + self.cond_pos
        x = self.action_in(a_t) + self.action_pos
        mask = self.causal_mask.to(x.dtype)
        if self.training and self.decoder.layers[0].dropout.p > 0:  # torch's layers draw it
            x = self.decoder(x, cond, tgt_mask=mask)
        else:
            for layer in self.decoder.layers:
                x = _decoder_layer(layer, x, cond, mask)
        return self.head(self.norm(x))

    def encode_per_scene(self, obs: Tensor) -> Tensor:
        """``obs_in(obs)`` (B, T_o, D) computed scene by scene (:func:`per_scene_linear`)."""
        first, act, last = self.obs_in  # Linear, Mish, Linear
        return per_scene_linear(act(per_scene_linear(obs, cast(nn.Linear, first))),
                                cast(nn.Linear, last))

    def cross_memory(self, obs_emb: Tensor, t_emb: Tensor) -> tuple[Tensor, Tensor]:
        """The cross-attention keys and values of every decoder layer, computed once per
        chunk: of the observation tokens (L, B, T_o, 2D), per scene, and of the time token
        for each of the K sampler steps (K, L, 2D) from t_emb (K, D) (the same for every
        scene of a step)."""
        obs = obs_emb + self.cond_pos[:, 1:]
        time = t_emb + self.cond_pos[0, :1]
        obs_kv, time_kv = [], []
        for layer in self.decoder.layers:
            W, b = layer.multihead_attn.in_proj_weight, layer.multihead_attn.in_proj_bias
            D = W.shape[1]
            obs_kv.append(torch.baddbmm(b[D:], obs, W[D:].t().expand(obs.shape[0], -1, -1)))
            time_kv.append(nn.functional.linear(time, W[D:], b[D:]))
        return torch.stack(obs_kv), torch.stack(time_kv, dim=1)

    def decode_per_scene(self, a_t: Tensor, obs_kv: Tensor, time_kv: Tensor) -> Tensor:
        """:meth:`decode` with every matrix product batched per scene (``torch.bmm`` over B
        products of one scene's shape) instead of one product over all B·T rows, and the
        cross-attention keys and values given (:meth:`cross_memory`: obs_kv (L, B, T_o, 2D),
        this step's time_kv (L, 2D)): the same function to float32 rounding (5e-7 here), and
        row b's result depends on scene b alone, bit for bit, whatever B. (One large
        product is not batch-invariant: the BLAS picks its kernel by the row count, e.g. MKL
        gives other last bits for 8 than for 56 rows of a 256 → 64 layer.) The sampler's
        step; training uses :meth:`decode`."""
        B = a_t.shape[0]
        x = per_scene_linear(a_t, self.action_in) + self.action_pos
        mask = self.causal_mask.to(x.dtype)
        for i, layer in enumerate(self.decoder.layers):  # norm_first, dropout off
            h = layer.norm1(x)
            attn = layer.self_attn
            qkv = torch.baddbmm(attn.in_proj_bias, h, attn.in_proj_weight.t().expand(B, -1, -1))
            D = h.shape[-1]
            x = x + _per_scene_attention(qkv[..., :D], qkv[..., D:], attn, mask)
            h = layer.norm2(x)
            attn = layer.multihead_attn
            q = torch.baddbmm(attn.in_proj_bias[:D], h,
                              attn.in_proj_weight[:D].t().expand(B, -1, -1))
            kv = torch.cat([time_kv[i].expand(B, 1, -1), obs_kv[i]], dim=1)
            x = x + _per_scene_attention(q, kv, attn, None)
            h = layer.norm3(x)
            x = x + per_scene_linear(nn.functional.gelu(per_scene_linear(h, layer.linear1)),
                                     layer.linear2)
        return per_scene_linear(self.norm(x), self.head)


def _decoder_layer(layer: nn.TransformerDecoderLayer, x: Tensor, cond: Tensor,
                   mask: Tensor) -> Tensor:
    """``layer(x, cond, tgt_mask=mask)`` of a pre-norm, GELU, dropout-free decoder layer,
    written out on its own weights with :func:`~kinbi.learn.nets.attention.multi_head`
    (the same function to float32 rounding, half the CPU time of torch's layer in training,
    and no host sync, so ``torch.compile`` and ``torch.func`` take it whole):

        x += SelfAttn(LN₁(x), mask);  x += CrossAttn(LN₂(x), cond);  x += FF(LN₃(x)).
    """
    D = x.shape[-1]
    attn = layer.self_attn
    q, k, v = nn.functional.linear(layer.norm1(x), attn.in_proj_weight,
                                   attn.in_proj_bias).split(D, dim=-1)
    x = x + attn.out_proj(multi_head(q, k, v, attn.num_heads, mask))
    attn = layer.multihead_attn
    W, b = attn.in_proj_weight, attn.in_proj_bias
    q = nn.functional.linear(layer.norm2(x), W[:D], b[:D])
    k, v = nn.functional.linear(cond, W[D:], b[D:]).split(D, dim=-1)
    x = x + attn.out_proj(multi_head(q, k, v, attn.num_heads))
    return x + layer.linear2(nn.functional.gelu(layer.linear1(layer.norm3(x))))


def per_scene_linear(x: Tensor, linear: nn.Linear) -> Tensor:
    """``linear(x)`` for x (B, T, K) as B products (T, K) @ (K, N) in one ``torch.baddbmm``
    (the bias added in the product's epilogue)."""
    weight = linear.weight.t().expand(x.shape[0], -1, -1)
    if linear.bias is None:
        return torch.bmm(x, weight)
    return torch.baddbmm(linear.bias, x, weight)


def _per_scene_attention(q: Tensor, kv: Tensor, attn: nn.MultiheadAttention,
                         mask: Tensor | None) -> Tensor:
    """Multi-head attention (``attn``'s heads and output projection, no dropout) of
    projected queries q (B, T, D) over projected keys and values kv (B, S, 2D), additive
    mask (T, S) or None, with per-scene products."""
    B, T, D = q.shape
    H = attn.num_heads
    # contiguous heads: MKL's batched product of strided operands gives other last bits for
    # other batch counts (measured on an AMD EPYC: 18 vs 2 products of (8, 16) @ (16, 8)),
    # of contiguous ones the same bits
    q, k, v = (t.reshape(B, -1, H, D // H).transpose(1, 2).contiguous()
               for t in (q, kv[..., :D], kv[..., D:]))
    # softmax(q kᵀ / √d + mask) v as batched products: for these tiny (T ≤ 16) attentions
    # about 20 % faster on CPU than scaled_dot_product_attention's flash kernel
    logits = torch.matmul(q, k.transpose(-1, -2).contiguous()) * (1.0 / math.sqrt(D // H))
    if mask is not None:
        logits = logits + mask
    out = torch.matmul(softmax(logits), v)
    return per_scene_linear(out.transpose(1, 2).reshape(B, T, D), attn.out_proj)
