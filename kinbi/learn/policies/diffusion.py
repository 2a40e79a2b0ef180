"""Diffusion Policy on delta-action chunks (thesis section 8.2; algorithms 8.1, 8.2).

ε prediction over the cosine schedule's ``train_steps`` (100) steps,

    a_t = √ᾱ_t a + √(1 − ᾱ_t) ε,   L = ‖ε − ε_θ(a_t, o, t)‖²,

and deterministic DDIM inference over ``inference_steps`` steps (eq. 8.3), the predicted
clean chunk clamped to the normalised range [-1, 1] at every step (see ``ddim_step``). The
network is the vector transformer (:mod:`kinbi.learn.policies.vector`) with the integer
step k as its time.
"""

from __future__ import annotations

import torch
from torch import Tensor

from kinbi.learn.noise import Generators, integers
from kinbi.learn.policies.config import PolicyConfig
from kinbi.learn.policies.kind import PolicyKind
from kinbi.learn.policies.vector import VectorPolicy
from kinbi.learn.schedules import cosine_alpha_bar, ddim_step, ddim_timesteps, diffuse

WEIGHT_DECAY = 1e-3
"""AdamW's weight decay of the denoiser's parameters."""

ENCODER_WEIGHT_DECAY = 1e-6
"""AdamW's weight decay of the observation encoder's (``net.obs_in``)."""


class DiffusionPolicy(VectorPolicy):
    """Diffusion Policy (``kind='dp'``, module doc)."""

    sampler_update = "ddim"
    """The C sampler's update of its chunks (:mod:`kinbi.learn.native.vector`)."""
    alpha_bar: Tensor
    """The cosine schedule's ᾱ_t for t = 0..train_steps (train_steps + 1,), a buffer."""

    def __init__(self, config: PolicyConfig, obs_dim: int, action_dim: int):
        super().__init__(config, obs_dim, action_dim, time_scale=1.0)
        self.register_buffer("alpha_bar", cosine_alpha_bar(config.train_steps,
                                                           dtype=torch.float32))

    def training_inputs(self, batch: dict[str, Tensor],
                        generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """The loss's inputs that do not depend on the weights: the observations, the noised
        chunk ``a_t`` (B, T_p, A), its step ``t`` (B,) in [1, train_steps] and the target ε,
        drawn from ``generator`` in the order noise, then the step."""
        obs, action = batch["obs"], batch["action"]
        noise = self.noise_like(action, generator)
        k = integers(1, self.config.train_steps + 1, action.shape[0], generator, action.device)
        a_t = diffuse(action, noise, self.alpha_bar[k][:, None, None])
        return {"obs": obs, "a_t": a_t, "t": k.to(action.dtype), "target": noise}

    def sample_with(self, step, batch: dict[str, Tensor],
                    generators: Generators = None) -> dict[str, Tensor]:
        """DDIM from a⁰ ~ N(0, I); the observations' cross-attention memory once per chunk,
        the time tokens' of all steps in one call (K rows, whatever B)."""
        a, obs_emb = self.start_chunk(batch["obs"], generators)
        dtype, device = a.dtype, a.device
        steps = ddim_timesteps(self.config.inference_steps, self.config.train_steps)
        t_emb = self.net.time_in(torch.tensor([float(t) for t in steps], dtype=dtype,
                                              device=device))
        obs_kv, time_kv = self.net.cross_memory(obs_emb, t_emb)
        for i, t in enumerate(steps):
            tau = steps[i + 1] if i + 1 < len(steps) else 0
            eps = step(a, obs_kv, time_kv[i])
            a = ddim_step(a, eps, self.alpha_bar[t], self.alpha_bar[tau], clip=1.0)
        return {"action": a}

    def param_groups(self) -> list[dict]:
        """Two groups: the denoiser (:data:`WEIGHT_DECAY`), then the observation encoder
        ``net.obs_in`` (:data:`ENCODER_WEIGHT_DECAY`), each in parameter order."""
        encoder = {id(p) for p in self.net.obs_in.parameters()}
        return [{"params": [p for p in self.parameters() if id(p) not in encoder],
                 "weight_decay": WEIGHT_DECAY},
                {"params": [p for p in self.parameters() if id(p) in encoder],
                 "weight_decay": ENCODER_WEIGHT_DECAY}]


DIFFUSION = PolicyKind("dp", DiffusionPolicy, DiffusionPolicy.from_sizes, label="DP",
                       short_label="DP", colour="#1f77b4", options=("obs_frames",),
                       checks_obs_layout=True, native_sampler=True,
                       keys_sampler=True)
"""Diffusion Policy's registry entry."""
