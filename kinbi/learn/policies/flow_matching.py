"""Flow Matching on delta-action chunks (thesis section 8.3; algorithms 8.3, 8.4).

The straight flow from noise a⁰ ~ N(0, I) to the data a¹ (eq. 8.5), t uniform on the linear
training grid of ``train_steps`` points,

    a_t = t a¹ + (1 − t) a⁰,   L = ‖(a¹ − a⁰) − v_θ(a_t, o, t)‖²  (eq. 8.6),

and Euler integration (eq. 8.7) over the exponential inference schedule of
``inference_steps`` steps. The network is the vector transformer
(:mod:`kinbi.learn.policies.vector`) with t · ``train_steps`` as its time.
"""

from __future__ import annotations

import torch
from torch import Tensor

from kinbi.learn.noise import Generators
from kinbi.learn.policies.config import PolicyConfig
from kinbi.learn.policies.kind import PolicyKind
from kinbi.learn.policies.vector import VectorPolicy
from kinbi.learn.schedules import exponential_flow_times, sample_flow_times


class FlowMatchingPolicy(VectorPolicy):
    """Flow Matching (``kind='fm'``, module doc)."""

    sampler_update = "euler"
    """The C sampler's update of its chunks (:mod:`kinbi.learn.native.vector`)."""

    def __init__(self, config: PolicyConfig, obs_dim: int, action_dim: int):
        super().__init__(config, obs_dim, action_dim, time_scale=float(config.train_steps))

    def training_inputs(self, batch: dict[str, Tensor],
                        generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """The loss's inputs that do not depend on the weights: the observations, the
        interpolated chunk ``a_t`` (B, T_p, A), its time ``t`` (B,) and the target
        a¹ − a⁰, drawn from ``generator`` in the order noise, then t."""
        obs, action = batch["obs"], batch["action"]
        noise = self.noise_like(action, generator)
        t = sample_flow_times((action.shape[0],), generator, self.config.train_steps,
                              action.dtype, action.device)
        a_t = t[:, None, None] * action + (1.0 - t[:, None, None]) * noise
        return {"obs": obs, "a_t": a_t, "t": t, "target": action - noise}

    def sample_with(self, step, batch: dict[str, Tensor],
                    generators: Generators = None) -> dict[str, Tensor]:
        """Euler from a⁰ ~ N(0, I); the observations' cross-attention memory once per chunk,
        the time tokens' of all steps in one call (K rows, whatever B)."""
        a, obs_emb = self.start_chunk(batch["obs"], generators)
        times = exponential_flow_times(self.config.inference_steps, self.config.train_steps,
                                       dtype=a.dtype).to(a.device)
        obs_kv, time_kv = self.net.cross_memory(obs_emb, self.net.time_in(times[:-1]))
        for k in range(times.numel() - 1):
            a = a + step(a, obs_kv, time_kv[k]) * (times[k + 1] - times[k])
        return {"action": a}


FLOW_MATCHING = PolicyKind("fm", FlowMatchingPolicy, FlowMatchingPolicy.from_sizes,
                           label="FM", short_label="FM", colour="#ff7f0e",
                           options=("obs_frames",),
                           checks_obs_layout=True, native_sampler=True,
                           keys_sampler=True)
"""Flow Matching's registry entry."""
