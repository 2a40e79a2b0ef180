"""The sampler of Diffusion Policy and Flow Matching in C (``vector_sampler.c``): all K steps
of the chunks of a batch of scenes in one call, float32 on the CPU.

:class:`VectorKernel` packs a policy's
:class:`~kinbi.learn.nets.transformer.ConditionalTransformer` (``policy.net``; the same
tensors the torch sampler uses, read by their module paths) once: every linear layer's
weight Wᵀ as 16-column panels (:func:`~kinbi.learn.native.actionflow.pack_linear`), its bias
padded likewise. :class:`CVectorSampler` is the
:class:`~kinbi.learn.inference.base.Sampler` around it. Per chunk, torch draws the initial
noise a⁰ ~ N(0, I) (B, T_p, A) from the rows' generators exactly as the torch sampler does
(:func:`kinbi.learn.noise.normal`); the C code computes the observation tokens and their
cross-attention keys and values, then the K steps:

- Flow Matching: Euler over the exponential schedule, a ← a + v_θ(a, o, t_k) Δt_k (eq. 8.7);
- Diffusion Policy: DDIM over ``inference_steps`` steps with the clamp of the predicted clean
  chunk to [-1, 1] (:func:`~kinbi.learn.schedules.ddim_step`, eq. 8.3).

What depends on the weights alone is computed in torch when packing, by the torch path's own
operations: each step's time embedding and the time token's keys and values of every layer
(K, L, 2D), and the steps' coefficients (FM: Δt_k; DP: √(1 − ᾱ_t), √ᾱ_t,
√max(1 − ᾱ_t, 1e-12), √ᾱ_τ, √(1 − ᾱ_τ) in float32). The chunks agree with the torch sampler
to float32 rounding (other summation orders, erf to 1.5e-7, subnormals flushed to zero), and
scene b of a batch gets bitwise the chunk it gets alone, on one thread or two, with either
instruction set (``vector_sampler.c``'s comment says why).
"""

from __future__ import annotations

import ctypes
import math
import threading
from typing import NamedTuple, cast

import torch
from torch import Tensor, nn

from kinbi.errors import ConfigError, InvalidTargetError
from kinbi.learn.inference.native import check_float32_cpu, torch_threads
from kinbi.learn.native.actionflow import ISAS, KernelIsa, pack_linear, pad_bias
from kinbi.learn.native.build import load
from kinbi.learn.nets.transformer import ConditionalTransformer
from kinbi.learn.noise import Generators, normal
from kinbi.learn.policies.policy import Policy
from kinbi.learn.policies.vector import VectorPolicy
from kinbi.learn.schedules import ddim_timesteps, exponential_flow_times

_DIMS = ("d_emb", "heads", "d_ff", "layers", "obs_dim", "obs_horizon", "action_dim",
         "pred_horizon", "steps", "update")
_EULER, _DDIM = 0, 1
"""The C code's updates: Flow Matching's Euler step, Diffusion Policy's DDIM step."""
UPDATES = {"ddim": _DDIM, "euler": _EULER}
"""The updates the C sampler implements, by the name a vector policy class gives its own
(``sampler_update``: Diffusion Policy ``ddim``, Flow Matching ``euler``)."""
DDIM_CLIP = 1.0
"""DDIM's clamp of the predicted clean chunk (the data's normalised range)."""


def _f32(t: Tensor) -> Tensor:
    return t.detach().to(torch.float32).contiguous()


def _obs_linears(net: ConditionalTransformer) -> tuple[nn.Linear, nn.Linear]:
    """The two linear layers of ``net.obs_in`` = Linear, Mish, Linear (:func:`_check_net`)."""
    first, _, last = net.obs_in
    return cast(nn.Linear, first), cast(nn.Linear, last)


def _check_net(net: ConditionalTransformer) -> None:
    """ConfigError unless ``net`` is the conditional transformer this kernel implements:
    pre-norm GELU decoder layers of plain multi-head attention with biases, LayerNorms with
    weight and bias, ``obs_in`` = Linear, Mish, Linear, and the causal self-attention mask."""
    first, act, last = (list(net.obs_in) + [None, None, None])[:3]
    if len(net.obs_in) != 3 or not isinstance(first, nn.Linear) or not isinstance(act, nn.Mish) \
            or not isinstance(last, nn.Linear):
        raise ConfigError("the C vector sampler needs obs_in = Linear, Mish, Linear")
    norms = [net.norm]
    for layer in net.decoder.layers:
        if not layer.norm_first or layer.activation is not nn.functional.gelu:
            raise ConfigError("the C vector sampler needs pre-norm GELU decoder layers")
        for attn in (layer.self_attn, layer.multihead_attn):
            if (not attn._qkv_same_embed_dim or attn.in_proj_bias is None
                    or attn.bias_k is not None or attn.add_zero_attn):
                raise ConfigError("the C vector sampler needs plain attention with biases")
        norms += [layer.norm1, layer.norm2, layer.norm3]
    if any(n.weight is None or n.bias is None for n in norms):
        raise ConfigError("the C vector sampler needs LayerNorms with weight and bias")
    T = net.action_pos.shape[1]
    causal = torch.triu(torch.full((T, T), float("-inf")), 1)
    if not torch.equal(net.causal_mask.detach().cpu().float(), causal):
        raise ConfigError("the C vector sampler needs the causal self-attention mask")


class VectorKernel(KernelIsa):
    """The packed conditional transformer of one DP or FM policy (module doc).

    Args:
        net: the policy's ``ConditionalTransformer``.
        steps: K, the sampler's steps; update: ``"euler"`` (FM) or ``"ddim"`` (DP).

    Raises:
        NativeUnavailableError: the C kernel cannot be built or loaded here.
        ConfigError: a network or sizes this kernel does not implement ("does not support
            these sizes").
    """

    label = "C vector sampler"

    def __init__(self, net: ConditionalTransformer, steps: int, update: str):
        self.lib = load("vector_sampler")
        self.lib.kinbi_vec_avx512.restype = ctypes.c_int
        self.lib.kinbi_vec_avx512.argtypes = []
        self.lib.kinbi_vec_workspace.restype = ctypes.c_long
        self.lib.kinbi_vec_workspace.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
        self.lib.kinbi_vec_sample.restype = ctypes.c_int
        self.lib.kinbi_vec_sample.argtypes = (
            [ctypes.c_void_p] * 3 + [ctypes.c_int] * 2 + [ctypes.c_void_p] * 5
            + [ctypes.c_long, ctypes.c_int, ctypes.c_int])
        self._choose_isa(bool(self.lib.kinbi_vec_avx512()))
        _check_net(net)
        first, last = _obs_linears(net)
        layers: list[nn.TransformerDecoderLayer] = list(net.decoder.layers)
        D = net.action_in.out_features
        self.sizes = dict(d_emb=D, heads=layers[0].self_attn.num_heads,
                          d_ff=layers[0].linear1.out_features, layers=len(layers),
                          obs_dim=first.in_features,
                          obs_horizon=net.cond_pos.shape[1] - 1,
                          action_dim=net.action_in.in_features,
                          pred_horizon=net.action_pos.shape[1], steps=steps,
                          update=UPDATES[update])
        if any(layer.self_attn.num_heads != self.sizes["heads"]
               or layer.multihead_attn.num_heads != self.sizes["heads"] for layer in layers):
            raise ConfigError("the C vector sampler needs one head count for all layers")
        self.dims = (ctypes.c_int * len(_DIMS))(*(self.sizes[k] for k in _DIMS))
        self.group: int | None = None
        """Scenes per group (the linear layers run over a group's rows at once): None picks
        as many as keep a group's workspace small (``GROUP_FLOATS``); changes no result."""
        floats = self.lib.kinbi_vec_workspace(self.dims, 1, 0)
        if floats < 0:
            raise ConfigError(f"the C vector sampler does not support these sizes: {self.sizes}")
        self.workspace = torch.zeros(int(floats), dtype=torch.float32)  # grows with B
        consts = [1.0 / math.sqrt(D // self.sizes["heads"]), DDIM_CLIP, net.norm.eps]
        self.tensors: list[Tensor] = [  # keeps every packed tensor alive
            pack_linear(net.action_in.weight), pad_bias(net.action_in.bias),
            _f32(net.action_pos[0]), pack_linear(first.weight), pad_bias(first.bias),
            pack_linear(last.weight), pad_bias(last.bias), _f32(net.cond_pos[0, 1:]),
            _f32(net.norm.weight), _f32(net.norm.bias), pack_linear(net.head.weight),
            pad_bias(net.head.bias)]
        for layer in layers:
            self_attn, cross = layer.self_attn, layer.multihead_attn
            W, b = cross.in_proj_weight, cross.in_proj_bias
            self.tensors += [
                _f32(layer.norm1.weight), _f32(layer.norm1.bias),
                pack_linear(self_attn.in_proj_weight), pad_bias(self_attn.in_proj_bias),
                pack_linear(self_attn.out_proj.weight), pad_bias(self_attn.out_proj.bias),
                _f32(layer.norm2.weight), _f32(layer.norm2.bias),
                pack_linear(W[:D]), pad_bias(b[:D]),
                pack_linear(cross.out_proj.weight), pad_bias(cross.out_proj.bias),
                _f32(layer.norm3.weight), _f32(layer.norm3.bias),
                pack_linear(layer.linear1.weight), pad_bias(layer.linear1.bias),
                pack_linear(layer.linear2.weight), pad_bias(layer.linear2.bias),
                pack_linear(W[D:]), pad_bias(b[D:])]
            consts += [layer.norm1.eps, layer.norm2.eps, layer.norm3.eps]
        self.consts = (ctypes.c_float * len(consts))(*consts)
        self.weights = (ctypes.c_void_p * len(self.tensors))(
            *(t.data_ptr() for t in self.tensors))
        self._lock = threading.Lock()  # one chunk at a time: the workspace is shared

    def run(self, obs: Tensor, a0: Tensor, time_kv: Tensor, coef: Tensor, threads: int = 1
            ) -> Tensor:
        """The chunks (B, T_p, A) of B scenes: obs (B, T_o, D_obs), the initial noise a0
        (B, T_p, A); shared by all scenes, the time token's keys and values time_kv
        (K, L, 2D) and the steps' coefficients coef (K, 5) (module doc). Row b is bitwise
        the chunk of scene b alone, for any B, group size and thread count (1 or 2)."""
        z = self.sizes
        B = obs.shape[0] if obs.dim() == 3 else -1
        shapes = {"obs": (obs, (B, z["obs_horizon"], z["obs_dim"])),
                  "a0": (a0, (B, z["pred_horizon"], z["action_dim"])),
                  "time_kv": (time_kv, (z["steps"], z["layers"], 2 * z["d_emb"])),
                  "coef": (coef, (z["steps"], 5))}
        for name, (t, shape) in shapes.items():
            if tuple(t.shape) != shape:
                want = ", ".join("B" if s == -1 else str(s) for s in shape)
                raise InvalidTargetError(f"C vector sampler: {name} must be ({want}), got "
                                         f"{tuple(t.shape)}")
        a = a0.detach().to(torch.float32, copy=True).contiguous()
        if B == 0:
            return a
        inputs = [_f32(t) for t in (obs, time_kv, coef)]
        with self._lock:  # ctypes releases the GIL: another thread could enter
            group = 0 if self.group is None else max(1, int(self.group))
            floats = self.lib.kinbi_vec_workspace(self.dims, B, group)
            if floats > self.workspace.numel():  # grows for larger groups, never shrinks
                self.workspace = torch.zeros(int(floats), dtype=torch.float32)
            rc = self.lib.kinbi_vec_sample(
                self.dims, self.consts, self.weights, B, group, inputs[0].data_ptr(),
                a.data_ptr(), inputs[1].data_ptr(), inputs[2].data_ptr(),
                self.workspace.data_ptr(), self.workspace.numel(), int(threads),
                ISAS.index(self._isa))
        if rc != 0:
            raise ConfigError(f"the C vector sampler rejected its call ({rc}): sizes "
                              f"{self.sizes}, B {B}, isa {self._isa}")
        return a


class _Plan(NamedTuple):
    """The packed kernel of the current weights and its chunk-independent inputs."""

    kernel: VectorKernel
    time_kv: Tensor
    """The time token's cross-attention keys and values of every step and layer (K, L, 2D)."""
    coef: Tensor
    """The steps' update coefficients (K, 5) (module doc)."""
    modules: list[nn.Module]
    """The policy's modules when packed."""
    key: list
    """:func:`weights_key` when packed."""
    held: list
    """The children and tensors whose ids the key holds, kept alive (an id is not reused)."""


def weights_key(modules: list[nn.Module]) -> list:
    """What changes when any weight of ``modules`` may have changed: each module's children,
    and each parameter's and buffer's identity, storage address, dtype and in-place version
    counter (so ``load_state_dict``, with or without ``assign``, ``.to()``, an optimiser step
    and a replaced submodule all change it). The promise of
    :func:`~kinbi.learn.inference.base.weights_version` at a fifth of its cost per chunk
    (42 instead of 224 µs for DP), the modules being listed once per packing."""
    key: list = []
    for m in modules:
        key.extend(map(id, m._modules.values()))
        for tensors in (m._parameters, m._buffers):
            for t in tensors.values():
                if t is not None:
                    key += (id(t), t.data_ptr(), t.dtype, t._version)
    return key


@torch.no_grad()
def step_inputs(policy: VectorPolicy) -> tuple[Tensor, Tensor]:
    """``(time_kv (K, L, 2D), coef (K, 5))`` of ``policy`` (module doc), computed by the
    operations of the torch sampler (``DiffusionPolicy.sample_with`` /
    ``FlowMatchingPolicy.sample_with``, ``cross_memory``, ``ddim_step``)."""
    config, net = policy.config, policy.net
    coef = torch.zeros(config.inference_steps, 5, dtype=torch.float32)
    if UPDATES[policy.sampler_update] == _DDIM:
        steps = ddim_timesteps(config.inference_steps, config.train_steps)
        t_emb = net.time_in(torch.tensor([float(t) for t in steps], dtype=torch.float32))
        ab = cast(Tensor, policy.alpha_bar)  # Diffusion Policy's ᾱ (train_steps + 1,)
        for i, t in enumerate(steps):
            ab_t, ab_tau = ab[t], ab[steps[i + 1] if i + 1 < len(steps) else 0]
            coef[i] = torch.stack([(1.0 - ab_t).sqrt(), ab_t.sqrt(),
                                   (1.0 - ab_t).clamp_min(1e-12).sqrt(), ab_tau.sqrt(),
                                   (1.0 - ab_tau).sqrt()])
    else:
        times = exponential_flow_times(config.inference_steps, config.train_steps,
                                       dtype=torch.float32)
        t_emb = net.time_in(times[:-1])
        coef[:, 0] = times[1:] - times[:-1]
    time = t_emb + net.cond_pos[0, :1]
    D = time.shape[-1]
    time_kv = [nn.functional.linear(time, layer.multihead_attn.in_proj_weight[D:],
                                    layer.multihead_attn.in_proj_bias[D:])
               for layer in net.decoder.layers]
    return torch.stack(time_kv, dim=1).contiguous(), coef


class CVectorSampler:
    """Diffusion Policy / Flow Matching chunks from the C sampler (module doc), a
    :class:`~kinbi.learn.inference.base.Sampler`: ``sample(batch, generators)`` returns
    ``{"action": (B, T_p, A)}`` from ``batch["obs"]`` (B, T_o, D_obs).

    Raises (on construction): NativeUnavailableError where the kernel cannot be built or
    loaded, ConfigError for another kind, a network or sizes it does not implement, or a
    policy not float32 on the CPU (callers fall back to a torch sampler).
    """

    name = "native"

    def __init__(self, policy: Policy, threads: int = 1):
        if getattr(policy, "sampler_update", None) not in UPDATES or not hasattr(policy, "net"):
            raise ConfigError(f"the C vector sampler runs vector policies of the updates "
                              f"{' / '.join(UPDATES)}, not {type(policy).__name__}")
        if threads not in (1, 2):
            raise ConfigError(f"the C vector sampler runs on 1 or 2 threads, not {threads}")
        # a vector policy by what it has (checked above): its update and its transformer
        self.policy = cast(VectorPolicy, policy)
        self.device = torch.device("cpu")
        self.dtype = torch.float32
        self.threads = int(threads)
        self._check()
        self._plan = self._pack()

    def _check(self) -> None:
        check_float32_cpu(self.policy)

    def _pack(self) -> _Plan:
        config = self.policy.config
        kernel = VectorKernel(self.policy.net, config.inference_steps,
                              self.policy.sampler_update)
        time_kv, coef = step_inputs(self.policy)
        modules = list(self.policy.modules())
        held = [v for m in modules for d in (m._modules, m._parameters, m._buffers)
                for v in d.values()]
        return _Plan(kernel, time_kv, coef, modules, weights_key(modules), held)

    @property
    def kernel(self) -> VectorKernel:
        """The packed kernel of the current weights."""
        return self._plan.kernel

    def sample(self, batch: dict[str, Tensor], generators: Generators = None
               ) -> dict[str, Tensor]:
        policy = self.policy
        if policy.training:
            raise ConfigError("samplers run eval-mode policies; call policy.eval() first")
        if weights_key(self._plan.modules) != self._plan.key:
            self._check()
            self._plan = self._pack()
        plan = self._plan
        obs = batch["obs"].to("cpu", torch.float32)
        z = plan.kernel.sizes
        if obs.dim() != 3 or obs.shape[1:] != (z["obs_horizon"], z["obs_dim"]):
            raise InvalidTargetError(f"C vector sampler: obs must be (B, {z['obs_horizon']}, "
                                     f"{z['obs_dim']}), got {tuple(obs.shape)}")
        # torch on one thread meanwhile (its idle OpenMP workers would spin on the core of
        # the second C thread, as for the ActionFlow sampler)
        with torch.no_grad(), torch_threads(1):
            a0 = normal(obs.shape[0], (z["pred_horizon"], z["action_dim"]), generators,
                        torch.float32)
            chunk = plan.kernel.run(obs, a0, plan.time_kv, plan.coef, self.threads)
        return {"action": chunk}
