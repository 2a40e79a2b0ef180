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
from torch import Tensor, nn

from kinbi.errors import ConfigError
from kinbi.learn.nets.transformer import ConditionalTransformer
from kinbi.learn.noise import Generators, integers, normal
from kinbi.learn.policies.base import Policy, PolicyConfig
from kinbi.learn.schedules import (
    cosine_alpha_bar,
    ddim_step,
    ddim_timesteps,
    diffuse,
    exponential_flow_times,
    sample_flow_times,
)


class _DenoiseStep(nn.Module):
    """One network call of the sampler: ``forward(a (B, T_p, A), obs_kv (L, B, T_o, 2D),
    time_kv (L, 2D)) -> (B, T_p, A)`` (ε or velocity), with the cross-attention memory of
    the observations and of every step's time computed once per chunk by
    :meth:`VectorPolicy.sample_with`; per scene
    (:meth:`ConditionalTransformer.decode_per_scene`), so a row's chunk does not depend on
    the batch it is in."""

    def __init__(self, net: ConditionalTransformer):
        super().__init__()
        self.net = net

    def forward(self, a: Tensor, obs_kv: Tensor, time_kv: Tensor) -> Tensor:
        return self.net.decode_per_scene(a, obs_kv, time_kv)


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

    def training_inputs(self, batch: dict[str, Tensor], generator: Generators = None
                        ) -> dict[str, Tensor]:
        """The loss's inputs that do not depend on the weights: the observations, the noised
        chunk ``a_t`` (B, T_p, A), its time ``t`` (B,) and the regression ``target``
        (ε for dp, a¹ − a⁰ for fm), drawn from ``generator`` in the order
        :meth:`forward` always drew them (noise, then t)."""
        obs, action = batch["obs"], batch["action"]
        B = action.shape[0]
        noise = normal(B, tuple(action.shape[1:]), generator, action.dtype, action.device)
        if self.config.kind == "dp":
            k = integers(1, self.config.train_steps + 1, B, generator, action.device)
            a_t = diffuse(action, noise, self.alpha_bar[k][:, None, None])
            return {"obs": obs, "a_t": a_t, "t": k.to(action.dtype), "target": noise}
        t = sample_flow_times((B,), generator, self.config.train_steps, action.dtype,
                              action.device)
        a_t = t[:, None, None] * action + (1.0 - t[:, None, None]) * noise
        return {"obs": obs, "a_t": a_t, "t": t, "target": action - noise}

    def training_loss(self, inputs: dict[str, Tensor]) -> Tensor:
        """‖target − net(a_t, obs, t)‖² averaged (a scalar): a pure function of the weights
        and the tensors of :meth:`training_inputs` (no host sync, no draw)."""
        pred = self.net(inputs["a_t"], inputs["obs"], inputs["t"])
        return torch.mean((pred - inputs["target"]) ** 2)

    def step_module(self) -> nn.Module:
        return _DenoiseStep(self.net)

    def sample_with(self, step, batch: dict[str, Tensor],
                    generators: Generators = None) -> dict[str, Tensor]:
        """DDIM (dp) or Euler (fm) from a⁰ ~ N(0, I); the observations' cross-attention
        memory once per chunk, the time tokens' of all steps in one call (K rows, whatever
        B)."""
        obs = batch["obs"]
        B, dtype, device = obs.shape[0], obs.dtype, obs.device
        a = normal(B, (self.config.pred_horizon, self.action_dim), generators, dtype, device)
        obs_emb = self.net.encode_per_scene(obs)
        if self.config.kind == "dp":
            steps = ddim_timesteps(self.config.inference_steps, self.config.train_steps)
            t_emb = self.net.time_in(torch.tensor([float(t) for t in steps], dtype=dtype,
                                                  device=device))
            obs_kv, time_kv = self.net.cross_memory(obs_emb, t_emb)
            for i, t in enumerate(steps):
                tau = steps[i + 1] if i + 1 < len(steps) else 0
                eps = step(a, obs_kv, time_kv[i])
                a = ddim_step(a, eps, self.alpha_bar[t], self.alpha_bar[tau], clip=1.0)
        else:
            times = exponential_flow_times(self.config.inference_steps,
                                           self.config.train_steps, dtype=dtype).to(device)
            obs_kv, time_kv = self.net.cross_memory(obs_emb, self.net.time_in(times[:-1]))
            for k in range(times.numel() - 1):
                a = a + step(a, obs_kv, time_kv[k]) * (times[k + 1] - times[k])
        return {"action": a}
