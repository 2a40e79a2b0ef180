"""What Diffusion Policy and Flow Matching share: the vector-window transformer.

Both run :class:`~kinbi.learn.nets.transformer.ConditionalTransformer` on the vector
windows: observations (B, T_o, D), actions (B, T_p, A), normalised to [-1, 1]; both regress
a target with ‖target − net(a_t, o, t)‖² and sample from a⁰ ~ N(0, I) with the
observations' cross-attention memory computed once per chunk. What differs (the noising,
the time scale, the sampler's schedule) is in :mod:`kinbi.learn.policies.diffusion` and
:mod:`kinbi.learn.policies.flow_matching`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import torch
from torch import Tensor, nn

from kinbi.learn.nets.transformer import ConditionalTransformer
from kinbi.learn.noise import Generators, normal
from kinbi.learn.policies.config import PolicyConfig
from kinbi.learn.policies.policy import Policy


class _DenoiseStep(nn.Module):
    """One network call of the sampler: ``forward(a (B, T_p, A), obs_kv (L, B, T_o, 2D),
    time_kv (L, 2D)) -> (B, T_p, A)`` (ε or velocity), with the cross-attention memory of
    the observations and of every step's time computed once per chunk by the policy's
    ``sample_with``; per scene (:meth:`ConditionalTransformer.decode_per_scene`), so a
    row's chunk does not depend on the batch it is in."""

    def __init__(self, net: ConditionalTransformer):
        super().__init__()
        self.net = net

    def forward(self, a: Tensor, obs_kv: Tensor, time_kv: Tensor) -> Tensor:
        return self.net.decode_per_scene(a, obs_kv, time_kv)


class VectorPolicy(Policy):
    """A denoising transformer on vector windows (module doc); ``time_scale``: what the
    flow or diffusion time is multiplied by before its sinusoidal embedding."""

    form = "vector"
    sampler_update: str
    """The C sampler's update of its chunks (:mod:`kinbi.learn.native.vector`), set by the
    subclasses that it runs (Diffusion Policy ``ddim``, Flow Matching ``euler``)."""

    def __init__(self, config: PolicyConfig, obs_dim: int, action_dim: int,
                 time_scale: float):
        super().__init__()
        self.config = config
        self.obs_dim, self.action_dim = obs_dim, action_dim
        self.net = ConditionalTransformer(action_dim, obs_dim, config.obs_horizon,
                                          config.pred_horizon, config.d_emb, config.heads,
                                          config.layers, config.dropout, time_scale=time_scale)

    @classmethod
    def from_sizes(cls, config: PolicyConfig, sizes: dict[str, int]) -> VectorPolicy:
        """A fresh policy for a vector dataset's sizes (``obs_dim``, ``action_dim``): the
        registry's builder (of the subclasses, whose constructors take (config, obs_dim,
        action_dim): this class is abstract)."""
        build = cast("Callable[[PolicyConfig, int, int], VectorPolicy]", cls)
        return build(config, sizes["obs_dim"], sizes["action_dim"])

    def training_loss(self, inputs: dict[str, Tensor]) -> Tensor:
        """‖target − net(a_t, obs, t)‖² averaged (a scalar): a pure function of the weights
        and the tensors of :meth:`training_inputs` (no host sync, no draw)."""
        pred = self.net(inputs["a_t"], inputs["obs"], inputs["t"])
        return torch.mean((pred - inputs["target"]) ** 2)

    def step_module(self) -> nn.Module:
        return _DenoiseStep(self.net)

    def token_count(self) -> int:
        """T_p action tokens attending to T_o observation tokens and one time token."""
        return self.config.pred_horizon + self.config.obs_horizon + 1

    def noise_like(self, action: Tensor, generator: Generators) -> Tensor:
        """ε ~ N(0, I) of the shape of ``action`` (B, T_p, A), drawn from ``generator``."""
        return normal(action.shape[0], tuple(action.shape[1:]), generator, action.dtype,
                      action.device)

    def start_chunk(self, obs: Tensor, generators: Generators) -> tuple[Tensor, Tensor]:
        """What a chunk's sampler starts from: a⁰ ~ N(0, I) (B, T_p, A) from ``generators``,
        then the observations' embedding (B, T_o, D), scene by scene."""
        B, dtype, device = obs.shape[0], obs.dtype, obs.device
        a = normal(B, (self.config.pred_horizon, self.action_dim), generators, dtype, device)
        return a, self.net.encode_per_scene(obs)
