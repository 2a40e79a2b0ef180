"""The Euler sampler of ActionFlow and noIPA in C (``actionflow_sampler.c``): the K flow
steps of the chunks of a batch of scenes in one call, float32 on CPU, about twice as fast as
the Inductor-compiled step at batch 1.

Attention modes (the C code's ``ATTENTION``; :data:`_IPA`, :data:`_MHA`, :data:`_FRAME`):

- ``_IPA`` (0): ActionFlow's point IPA (``ipa="points"``,
  :class:`~kinbi.learn.nets.ipa.InvariantPointAttention`);
- ``_MHA`` (1): noIPA's plain multi-head attention (``nn.MultiheadAttention``), with the pose
  embedding added to the action tokens every step;
- ``_FRAME`` (2): the thesis's IPA, ActionFlow's default (``ipa="thesis"``,
  :class:`~kinbi.learn.nets.frame_attention.FrameAttention`): the plain attention's path
  with each head's q, k, v read as homogeneous 4-vectors and transformed by their token's
  frame before the attention, and each output mapped back into its token's frame after it
  (the head width D / H must be a multiple of 4).

The two IPA modes take the first block's input projection split into its part fixed over a
chunk and its per-step time part (``base0``, ``time0``); noIPA projects every step.

:class:`NativeSampler` packs a policy's encoder (IPA or plain attention blocks, the head,
and for noIPA the pose embedding) once: every linear layer's weight Wᵀ (K, N) as
ceil(N / 16) column panels (K, 16), zero-padded, its bias padded likewise.
:meth:`NativeSampler.run_batch` then takes what
:class:`~kinbi.learn.inference.native.CFlowSampler` prepares per chunk — the token
embeddings without the time term, for ActionFlow the first IPA's input projection split
into its fixed part and its per-step time part, the time embeddings and steps Δt_k, the
initial action poses — for B scenes and returns the final poses and the chunks
(:meth:`NativeSampler.run`: one scene). The C code does the torch step's arithmetic in
float32 (other summation orders, erf to 1.5e-7, subnormals flushed to zero), so chunks
agree with the torch sampler to float32 rounding.

Batch invariance: scene b of a batch gets bitwise the chunk it gets alone (every value is
computed by the same float operations whatever the batch size, the scene's place in it,
the group size or the thread count), so evaluation results do not depend on how episodes
are batched. The linear layers run over all the token rows of a group of scenes at once
(attention per scene); by default a group is as many scenes as keep its working set in L2
(:attr:`NativeSampler.group`). Per scene, a batch costs about what single calls cost
(measured on a 2-core Xeon: 0.95x at B = 32): the kernels are compute-bound at one scene's
40 rows already, with the weights in L2 either way.

Kernels: AVX2 + FMA, and AVX-512F matrix and element-wise kernels where the CPU has them
(:attr:`NativeSampler.isa`, chosen at run time); both give identical results (the same
per-lane operations and summation orders). On that Xeon, ActionFlow with the point IPA of
the real sizes takes 5.1 ms per chunk on one thread with the AVX-512 kernels, 8.0 ms with
the AVX2 ones. On a 2-core EPYC (AVX2; best of 300 chunks, the other core busy) the C call
of a chunk took 6.3 ms with the thesis's IPA, 8.1 ms with the point IPA, 6.1 ms for noIPA
(the whole chunk, torch's preparation included: 8.6, 10.2 and 8.6 ms).

Threads: 1 or 2. Two split every step's tokens between the calling thread and one helper
(spin barriers), for when the second core is free; with ``OMP_NUM_THREADS=1`` (evaluation
workers, one per core) use 1.
"""

from __future__ import annotations

import ctypes
import math
import threading
from typing import cast

import torch
from torch import Tensor, nn

from kinbi.errors import ConfigError, InvalidTargetError
from kinbi.learn.native.build import load
from kinbi.learn.nets.blocks import IPABlock, MHABlock
from kinbi.learn.nets.frame_attention import FrameAttention
from kinbi.learn.nets.ipa import _NORM_EPS, InvariantPointAttention
from kinbi.learn.policies.pose_tokens import Encoder

PANEL = 16
"""Column-panel width of the packed weights (two AVX2 registers, one AVX-512 register)."""

ISAS = ("avx2", "avx512")


class KernelIsa:
    """The instruction set a loaded kernel runs (``isa``): "avx512" where the CPU has
    AVX-512F, else "avx2"; settable (e.g. to "avx2" to compare: both give identical
    results). A kernel sets ``_avx512`` (the CPU has it) and calls :meth:`_choose_isa`."""

    label = "native sampler"
    _avx512: bool
    _isa: str

    def _choose_isa(self, avx512: bool) -> None:
        self._avx512 = avx512
        self._isa = "avx512" if avx512 else "avx2"

    @property
    def isa(self) -> str:
        return self._isa

    @isa.setter
    def isa(self, value: str) -> None:
        if value not in ISAS:
            raise ConfigError(f"{self.label}: isa must be one of {ISAS}, got {value!r}")
        if value == "avx512" and not self._avx512:
            raise ConfigError(f"{self.label}: this CPU cannot run the AVX-512 kernels")
        self._isa = value
"""The kernels' instruction sets, as :attr:`NativeSampler.isa` names them (the C code's
numbering)."""

_DIMS = ("d_emb", "heads", "head_dim", "qk_points", "v_points", "d_ff", "layers", "n_action",
         "n_tokens", "steps", "attention")
_IPA, _MHA, _FRAME = 0, 1, 2
"""The C code's attention modes: point IPA (``ipa="points"``), noIPA's plain multi-head
attention, the thesis's frame attention (``ipa="thesis"``)."""


def pack_linear(weight: Tensor) -> Tensor:
    """Linear weight W (N, K) -> Wᵀ as panels (ceil(N / 16), K, 16), zero-padded, float32."""
    N, K = weight.shape
    padded = -(-N // PANEL) * PANEL
    Wt = weight.new_zeros(K, padded, dtype=torch.float32)
    Wt[:, :N] = weight.detach().t()
    return Wt.view(K, padded // PANEL, PANEL).permute(1, 0, 2).contiguous()


def pad_bias(bias: Tensor) -> Tensor:
    """Bias (N,) zero-padded to a multiple of 16, float32."""
    out = bias.new_zeros(-(-bias.numel() // PANEL) * PANEL, dtype=torch.float32)
    out[:bias.numel()] = bias.detach()
    return out


def _f32(t: Tensor) -> Tensor:
    return t.detach().to(torch.float32).contiguous()


def _attention_mode(attn: nn.Module) -> int:
    """The C code's mode of a block's attention module (:data:`_IPA`, :data:`_MHA`,
    :data:`_FRAME`)."""
    if isinstance(attn, InvariantPointAttention):
        return _IPA
    if isinstance(attn, FrameAttention):
        return _FRAME
    if isinstance(attn, nn.MultiheadAttention):
        return _MHA
    raise ConfigError(f"the native sampler does not implement {type(attn).__name__} blocks")


def _mlp_linears(block: IPABlock | MHABlock) -> tuple[nn.Linear, nn.Linear]:
    """A block's MLP layers D -> d_ff and d_ff -> D."""
    return cast(nn.Linear, block.mlp.net[0]), cast(nn.Linear, block.mlp.net[-1])


def _point_consts(attn: nn.Module, heads: int) -> list[float]:
    """Per head the point term's weight of a block's attention: c_h = w_L γ_h w_C / 2 for
    the point IPA, 0 for attentions without point weights."""
    if isinstance(attn, InvariantPointAttention):
        c = (0.5 * attn.w_logits * attn.w_points) * nn.functional.softplus(attn.point_weight)
        return c.detach().double().tolist()
    return [0.0] * heads


def _attention_weights(attn: nn.Module) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """(W_in, b_in, W_out, b_out) of a block's attention: the point IPA's and frame
    attention's ``to_in`` (frame attention: D -> 3 D, q, k, v) and ``to_out`` (D -> D), plain
    attention's ``in_proj`` and ``out_proj``."""
    if isinstance(attn, nn.MultiheadAttention):
        return attn.in_proj_weight, attn.in_proj_bias, attn.out_proj.weight, attn.out_proj.bias
    if isinstance(attn, (InvariantPointAttention, FrameAttention)):
        return attn.to_in.weight, attn.to_in.bias, attn.to_out.weight, attn.to_out.bias
    raise ConfigError(f"the native sampler does not implement {type(attn).__name__} blocks")


class NativeSampler(KernelIsa):
    """The packed encoder of one ActionFlow or noIPA policy (see the module doc).

    Args:
        encoder: the policy's ``_Encoder``: IPA blocks (ActionFlow; all of one attention,
            point IPA or the thesis's frame attention) or plain attention blocks (noIPA),
            and the 7-output head.
        n_action: action tokens 2 T_p; n_tokens: all tokens N_t; steps: K.
        length_scale: the policy's position scale (positions enter the network × it).
        pose_in: noIPA's pose embedding MLP (Linear(12, D), Mish, Linear(D, D)), added to
            the action tokens every step; None for ActionFlow.

    Raises:
        NativeUnavailableError: the C kernel cannot be built or loaded here.
        ConfigError: an encoder this kernel does not implement (another attention, blocks
            of mixed attentions, sizes it does not support: "does not support these
            sizes").
    """

    def __init__(self, encoder: Encoder, n_action: int, n_tokens: int, steps: int,
                 length_scale: float, pose_in: nn.Sequential | None = None):
        self.lib = load("actionflow_sampler")
        self.lib.kinbi_af_avx512.restype = ctypes.c_int
        self.lib.kinbi_af_avx512.argtypes = []
        self.lib.kinbi_af_workspace.restype = ctypes.c_long
        self.lib.kinbi_af_workspace.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
        self.lib.kinbi_af_sample.restype = ctypes.c_int
        self.lib.kinbi_af_sample.argtypes = (
            [ctypes.c_void_p] * 3 + [ctypes.c_int] * 2 + [ctypes.c_void_p] * 11
            + [ctypes.c_long, ctypes.c_int, ctypes.c_int])
        self._choose_isa(bool(self.lib.kinbi_af_avx512()))
        # the blocks it implements (their attention is checked next)
        blocks = cast("list[IPABlock | MHABlock]", list(encoder.blocks))
        attn = blocks[0].attn
        self.attention = _attention_mode(attn)
        if any(_attention_mode(b.attn) != self.attention for b in blocks):
            raise ConfigError("the native sampler needs one attention for all blocks")
        self.ipa = self.attention != _MHA
        """IPA blocks (point or frame attention: invariant, the first projection given as
        base0 + time0) rather than noIPA's plain attention."""
        if self.ipa == (pose_in is not None):
            raise ConfigError("the native sampler takes IPA blocks without a pose embedding "
                              "(ActionFlow) or attention blocks with one (noIPA)")
        d_emb = blocks[0].norm1.normalized_shape[0]
        heads = attn.num_heads if isinstance(attn, nn.MultiheadAttention) else attn.heads
        points = attn if isinstance(attn, InvariantPointAttention) else None  # _IPA's
        d_ff = _mlp_linears(blocks[0])[0].out_features
        self.sizes = dict(d_emb=d_emb, heads=heads, head_dim=d_emb // heads,
                          qk_points=0 if points is None else points.qk_points,
                          v_points=0 if points is None else points.v_points, d_ff=d_ff,
                          layers=len(blocks), n_action=n_action, n_tokens=n_tokens,
                          steps=steps, attention=self.attention)
        self.dims = (ctypes.c_int * len(_DIMS))(*(self.sizes[k] for k in _DIMS))
        self.group: int | None = None
        """Scenes per group of :meth:`run_batch` (its linear layers run over a group's token
        rows at once): None picks as many as keep a group's workspace in L2 (one scene at
        the real model's size, where larger groups measured slower); changes no result."""
        floats = self.lib.kinbi_af_workspace(self.dims, 1, 0)
        if floats < 0:
            raise ConfigError(f"the native sampler does not support these sizes: {self.sizes}")
        self.workspace = torch.zeros(int(floats), dtype=torch.float32)  # grows with B
        # scalar-logit weight: point IPA's w_L / √C, plain and frame attention's 1 / √C
        scale = (1.0 if points is None else points.w_logits) / math.sqrt(d_emb // heads)
        consts = [scale, blocks[0].norm1.eps, _NORM_EPS, float(length_scale)]
        self.tensors: list[Tensor] = []  # keeps every packed tensor alive
        for block in blocks:
            a = block.attn
            if block.norm1.eps != blocks[0].norm1.eps or block.norm2.eps != blocks[0].norm1.eps:
                raise ConfigError("the native sampler needs one LayerNorm eps for all blocks")
            consts += _point_consts(a, heads)
            w_in, b_in, w_out, b_out = _attention_weights(a)
            lin1, lin2 = _mlp_linears(block)
            self.tensors += [pack_linear(w_in), pad_bias(b_in),
                             pack_linear(w_out), pad_bias(b_out),
                             _f32(block.norm1.weight), _f32(block.norm1.bias),
                             pack_linear(lin1.weight), pad_bias(lin1.bias),
                             pack_linear(lin2.weight), pad_bias(lin2.bias),
                             _f32(block.norm2.weight), _f32(block.norm2.bias)]
        self.tensors += [pack_linear(encoder.head.weight), pad_bias(encoder.head.bias)]
        if pose_in is not None:
            first, last = cast(nn.Linear, pose_in[0]), cast(nn.Linear, pose_in[-1])
            if first.in_features != 12:
                raise ConfigError(f"noIPA's pose embedding takes 12 inputs, got "
                                  f"{first.in_features}")
            self.tensors += [pack_linear(first.weight), pad_bias(first.bias),
                             pack_linear(last.weight), pad_bias(last.bias)]
        self.consts = (ctypes.c_float * len(consts))(*consts)
        self.weights = (ctypes.c_void_p * len(self.tensors))(
            *(t.data_ptr() for t in self.tensors))
        self._lock = threading.Lock()  # one chunk at a time: the workspace is shared

    def _shapes(self) -> dict[str, tuple[int, ...]]:
        """Each input's shape for one scene (time0, t_emb and dt are shared by a batch)."""
        z = self.sizes
        n_act, n_tok, K, D = z["n_action"], z["n_tokens"], z["steps"], z["d_emb"]
        F = self.tensors[0].shape[0] * PANEL
        return {"s_fixed": (n_tok, D), "R_obs": (n_tok - n_act, 3, 3),
                "p_obs": (n_tok - n_act, 3), "base0": (n_tok, F), "time0": (K, F),
                "t_emb": (K, D), "dt": (K,), "p0": (n_act, 3), "R0": (n_act, 3, 3)}

    def _check(self, given: dict[str, Tensor | None], batch: int | None) -> None:
        for name, shape in self._shapes().items():
            if batch is not None and name not in ("time0", "t_emb", "dt"):
                shape = (batch, *shape)
            t = given[name]
            if t is None and name in ("base0", "time0") and not self.ipa:
                continue
            if t is None or tuple(t.shape) != shape:
                got = None if t is None else tuple(t.shape)
                raise InvalidTargetError(f"native sampler: {name} must be {shape}, got {got}")

    def run(self, s_fixed: Tensor, R_obs: Tensor, p_obs: Tensor, base0: Tensor | None,
            time0: Tensor | None, t_emb: Tensor, dt: Tensor, p0: Tensor, R0: Tensor,
            threads: int = 1) -> tuple[Tensor, Tensor, Tensor]:
        """One chunk for one scene (no batch dimension; float32):

        s_fixed (N_t, D): token embeddings without the time term (action tokens first);
        R_obs (N_o, 3, 3), p_obs (N_o, 3): observation frames (positions × length scale);
        base0 (N_t, F): the first IPA's to_in(s_fixed) with bias; time0 (K, F): its weight
        times each step's time embedding (both None for noIPA, which projects every step);
        t_emb (K, D); dt (K,): the steps Δt_k;
        p0 (n_action, 3) [m], R0 (n_action, 3, 3): the initial action poses.
        Returns p (n_action, 3), R (n_action, 3, 3) after K steps, and the chunk
        (n_action, 8): position, wxyz quaternion (w ≥ 0) and the last step's gripper
        prediction clipped to [-1, 1]. Bitwise the same as :meth:`run_batch` of a batch that
        holds this scene.
        """
        given = dict(s_fixed=s_fixed, R_obs=R_obs, p_obs=p_obs, base0=base0, time0=time0,
                     t_emb=t_emb, dt=dt, p0=p0, R0=R0)
        self._check(given, None)
        p, R, chunk = self._sample(1, s_fixed[None], R_obs[None], p_obs[None],
                                   None if base0 is None else base0[None],
                                   time0, t_emb, dt, p0[None], R0[None], threads)
        return p[0], R[0], chunk[0]

    def run_batch(self, s_fixed: Tensor, R_obs: Tensor, p_obs: Tensor, base0: Tensor | None,
                  time0: Tensor | None, t_emb: Tensor, dt: Tensor, p0: Tensor, R0: Tensor,
                  threads: int = 1) -> tuple[Tensor, Tensor, Tensor]:
        """The chunks of B scenes in one call: :meth:`run`'s arguments with a leading batch
        dimension — s_fixed (B, N_t, D), R_obs (B, N_o, 3, 3), p_obs (B, N_o, 3), base0
        (B, N_t, F) or None, p0 (B, n_action, 3), R0 (B, n_action, 3, 3) — except time0
        (K, F), t_emb (K, D) and dt (K,), which all scenes share. Returns p (B, n_action, 3),
        R (B, n_action, 3, 3) and the chunks (B, n_action, 8); row b is bitwise what
        :meth:`run` returns for scene b alone, for any B and thread count.
        """
        if s_fixed is None or s_fixed.dim() != 3:
            got = None if s_fixed is None else tuple(s_fixed.shape)
            raise InvalidTargetError(f"native sampler: s_fixed must be (B, N_t, D) = (B, "
                                     f"{', '.join(map(str, self._shapes()['s_fixed']))}), "
                                     f"got {got}")
        B = s_fixed.shape[0]
        given = dict(s_fixed=s_fixed, R_obs=R_obs, p_obs=p_obs, base0=base0, time0=time0,
                     t_emb=t_emb, dt=dt, p0=p0, R0=R0)
        self._check(given, B)
        return self._sample(B, s_fixed, R_obs, p_obs, base0, time0, t_emb, dt, p0, R0,
                            threads)

    def _sample(self, B: int, s_fixed: Tensor, R_obs: Tensor, p_obs: Tensor,
                base0: Tensor | None, time0: Tensor | None, t_emb: Tensor, dt: Tensor,
                p0: Tensor, R0: Tensor, threads: int) -> tuple[Tensor, Tensor, Tensor]:
        n_act = self.sizes["n_action"]
        p = p0.detach().to(torch.float32, copy=True).contiguous()
        R = R0.detach().to(torch.float32, copy=True).contiguous()
        chunk = torch.empty(B, n_act, 8, dtype=torch.float32)
        if B == 0:
            return p, R, chunk
        inputs = [None if t is None else _f32(t)
                  for t in (s_fixed, R_obs, p_obs, base0, time0, t_emb, dt)]
        with self._lock:  # ctypes releases the GIL: another thread could enter
            group = 0 if self.group is None else max(1, int(self.group))
            floats = self.lib.kinbi_af_workspace(self.dims, B, group)
            if floats > self.workspace.numel():  # grows for larger groups, never shrinks
                self.workspace = torch.zeros(int(floats), dtype=torch.float32)
            rc = self.lib.kinbi_af_sample(self.dims, self.consts, self.weights, B, group,
                                          *(None if t is None else t.data_ptr()
                                            for t in inputs), p.data_ptr(),
                                          R.data_ptr(), chunk.data_ptr(),
                                          self.workspace.data_ptr(), self.workspace.numel(),
                                          int(threads), ISAS.index(self._isa))
        if rc != 0:
            raise ConfigError(f"the native sampler rejected its call ({rc}): sizes "
                              f"{self.sizes}, B {B}, isa {self._isa}")
        return p, R, chunk
