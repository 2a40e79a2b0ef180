"""Diffusion Policy and Flow Matching on delta-action chunks (thesis sections 8.2, 8.3).

Both use :class:`~kinbi.learn.nets.transformer.ConditionalTransformer` on the vector
windows: observations (B, T_o, D), actions (B, T_p, A), normalised to [-1, 1].

Diffusion Policy (algorithms 8.1, 8.2): ε prediction over the cosine schedule's 100 steps,

    a_t = √ᾱ_t a + √(1 − ᾱ_t) ε,   L = ‖ε − ε_θ(a_t, o, t)‖²,

and deterministic DDIM inference over ``inference_steps`` steps (eq. 8.3), the predicted
clean chunk clamped to the normalised range [-1, 1] at every step (see ``ddim_step``).

Flow Matching (algorithms 8.3, 8.4): the straight flow from noise a⁰ ~ N(0, I) to the data
a¹ (eq. 8.5), t uniform on the linear training grid,

    a_t = t a¹ + (1 − t) a⁰,   L = ‖(a¹ − a⁰) − v_θ(a_t, o, t)‖²  (eq. 8.6),

and Euler integration (eq. 8.7) over the exponential inference schedule.
"""

from __future__ import annotations

import torch
from torch import Tensor

from kinbi.errors import ConfigError
from kinbi.learn.nets.transformer import ConditionalTransformer
from kinbi.learn.policies.base import Policy, PolicyConfig
from kinbi.learn.schedules import (
    cosine_alpha_bar,
    ddim_step,
    ddim_timesteps,
    diffuse,
    exponential_flow_times,
    sample_flow_times,
)


class VectorPolicy(Policy):
    """Diffusion Policy (``kind='dp'``) or Flow Matching (``kind='fm'``)."""

    form = "vector"

    def __init__(self, config: PolicyConfig, obs_dim: int, action_dim: int):
        super().__init__()
        if config.kind not in ("dp", "fm"):
            raise ConfigError(f"VectorPolicy is dp or fm, not {config.kind!r}")
        self.config = config
        self.obs_dim, self.action_dim = obs_dim, action_dim
        scale = 1.0 if config.kind == "dp" else float(config.train_steps)
        self.net = ConditionalTransformer(action_dim, obs_dim, config.obs_horizon,
                                          config.pred_horizon, config.d_emb, config.heads,
                                          config.layers, config.dropout, time_scale=scale)
        if config.kind == "dp":
            self.register_buffer("alpha_bar", cosine_alpha_bar(config.train_steps,
                                                               dtype=torch.float32))
        self._traced: dict[tuple, torch.jit.ScriptModule] = {}

    def train(self, mode: bool = True) -> VectorPolicy:
        self._traced.clear()  # traced graphs are for inference only
        return super().train(mode)

    def _inference_net(self, a: Tensor, obs: Tensor, t: Tensor):
        """The network traced with TorchScript for this input shape (2-3x less per-call
        overhead at batch 1 on CPU); eager in training mode. (``torch.compile`` needs a
        graph break in ``nn.MultiheadAttention`` with the causal mask here, and is then
        slower than the trace: ``compile_sampler`` is ignored.)"""
        if self.training:
            return self.net
        key = (tuple(a.shape), tuple(obs.shape), a.dtype)
        if key not in self._traced:
            self._traced[key] = torch.jit.trace(self.net, (a, obs, t), check_trace=False)
        return self._traced[key]

    def _noise(self, like: Tensor, generator: torch.Generator | None) -> Tensor:
        return torch.randn(like.shape, generator=generator, dtype=like.dtype)

    def forward(self, batch: dict[str, Tensor],
                generator: torch.Generator | None = None) -> Tensor:
        obs, action = batch["obs"], batch["action"]
        noise = self._noise(action, generator)
        B = action.shape[0]
        if self.config.kind == "dp":
            t = torch.randint(1, self.config.train_steps + 1, (B,), generator=generator)
            a_t = diffuse(action, noise, self.alpha_bar[t][:, None, None])
            return torch.mean((self.net(a_t, obs, t.to(action.dtype)) - noise) ** 2)
        t = sample_flow_times((B,), generator, self.config.train_steps, action.dtype)
        a_t = t[:, None, None] * action + (1.0 - t[:, None, None]) * noise
        return torch.mean((self.net(a_t, obs, t) - (action - noise)) ** 2)

    @torch.no_grad()
    def sample(self, batch: dict[str, Tensor],
               generator: torch.Generator | None = None) -> dict[str, Tensor]:
        obs = batch["obs"]
        B = obs.shape[0]
        a = torch.randn((B, self.config.pred_horizon, self.action_dim), generator=generator,
                        dtype=obs.dtype)
        net = self._inference_net(a, obs, torch.zeros(B, dtype=obs.dtype))
        if self.config.kind == "dp":
            steps = ddim_timesteps(self.config.inference_steps, self.config.train_steps)
            for i, t in enumerate(steps):
                tau = steps[i + 1] if i + 1 < len(steps) else 0
                eps = net(a, obs, torch.full((B,), float(t), dtype=obs.dtype))
                a = ddim_step(a, eps, self.alpha_bar[t], self.alpha_bar[tau], clip=1.0)
        else:
            times = exponential_flow_times(self.config.inference_steps,
                                           self.config.train_steps, dtype=obs.dtype)
            for t0, t1 in zip(times[:-1], times[1:], strict=True):
                v = net(a, obs, torch.full((B,), float(t0), dtype=obs.dtype))
                a = a + v * (t1 - t0)
        return {"action": a}
