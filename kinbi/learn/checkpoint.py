"""Policy checkpoints: weights as safetensors, everything else as JSON (never pickle).

A checkpoint directory holds

    model.safetensors      the policy's parameters and buffers
    ema.safetensors        the exponential moving average of the weights (if trained with EMA)
    policy.json            kind, PolicyConfig, input/output sizes, observation keys or pose
                           names, normalisation statistics, the dataset's env_args
    train_state.safetensors / train_state.json   optimiser moments, step counters and RNG
                           states for bit-exact resume (written by the trainer)
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from kinbi.errors import KinbiError
from kinbi.learn.data import OBS_LAYOUT, Normalizer
from kinbi.learn.policies.base import Policy, PolicyConfig
from kinbi.learn.policies.registry import build_policy, policy_kind
from kinbi.outputs import atomic_path, write_text_atomic

FORMAT = 1


class CheckpointError(KinbiError):
    """A checkpoint is missing, corrupt, or does not fit what it is used with."""


@dataclass
class PolicyBundle:
    """A policy with what it needs to act: normalisation, input layout, task."""

    policy: Policy
    normalizer: Normalizer
    env_args: dict
    obs_keys: tuple[str, ...]
    """Vector form: the observation keys concatenated (sorted); pose form: pose names."""


def _atomic_json(path: Path, payload: dict) -> None:
    write_text_atomic(path, json.dumps(payload, indent=1))


def _atomic_tensors(path: Path, tensors: dict[str, torch.Tensor]) -> None:
    with atomic_path(path) as tmp:
        save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, str(tmp))


def tensors_sha256(tensors: dict[str, torch.Tensor]) -> str:
    """SHA-256 of a state dict's content: every name, dtype, shape and the raw bytes, in
    name order (what a flipped byte anywhere in the weights changes)."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().contiguous().cpu()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def policy_writers(bundle: PolicyBundle, sizes: dict[str, int],
                   ema: dict[str, torch.Tensor] | None = None, extra: dict | None = None
                   ) -> dict[str, Callable[[Path], None]]:
    """The files of a checkpoint (module doc) as ``name -> write(path)``, weights first;
    ``policy.json`` carries the SHA-256 of each weights file's tensors (``sha256``), checked
    by :func:`load_policy`. For :func:`save_policy`, or a trainer that commits them with
    its own state as one unit (:mod:`kinbi.learn.commit`)."""
    state = {k: v.detach().contiguous().cpu() for k, v in bundle.policy.state_dict().items()}
    tensors = {"model.safetensors": state}
    if ema is not None:
        tensors["ema.safetensors"] = {k: v.detach().contiguous().cpu() for k, v in ema.items()}
    sums = {name: tensors_sha256(t) for name, t in tensors.items()}
    meta = {"sha256": sums, "format": FORMAT, "kind": bundle.policy.config.kind,
            "config": bundle.policy.config.to_dict(), "sizes": sizes,
            "obs_keys": list(bundle.obs_keys), "obs_layout": OBS_LAYOUT,
            "normalizer": bundle.normalizer.to_json(),
            "env_args": bundle.env_args, **(extra or {})}
    writers: dict[str, Callable[[Path], None]] = {
        name: (lambda path, t=t: save_file(t, str(path))) for name, t in tensors.items()}
    writers["policy.json"] = lambda path: path.write_text(json.dumps(meta, indent=1))
    return writers


def save_policy(directory: Path, bundle: PolicyBundle, sizes: dict[str, int],
                ema: dict[str, torch.Tensor] | None = None, extra: dict | None = None) -> None:
    """Write a checkpoint (:func:`policy_writers`), each file atomically, the weights
    before the JSON that vouches for them."""
    directory.mkdir(parents=True, exist_ok=True)
    for name, write in policy_writers(bundle, sizes, ema, extra).items():
        with atomic_path(directory / name) as tmp:
            write(tmp)


def read_policy_json(directory: Path) -> dict:
    """``policy.json`` of a checkpoint directory (or ``pretrained:<name>``); CheckpointError
    if missing or not one."""
    from kinbi.learn.pretrained import resolve_checkpoint

    path = resolve_checkpoint(directory) / "policy.json"
    if not path.is_file():
        raise CheckpointError(f"{directory}: not a kinbi checkpoint (no policy.json)")
    try:
        meta = json.loads(path.read_text())
    except (ValueError, OSError) as exc:  # JSONDecodeError, UnicodeDecodeError
        raise CheckpointError(f"{path}: corrupt ({exc})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: corrupt (a JSON {type(meta).__name__}, not an object)")
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: unknown checkpoint format {meta.get('format')!r}")
    missing = [k for k in ("kind", "config", "sizes", "obs_keys", "normalizer", "env_args")
               if k not in meta]
    if missing:
        raise CheckpointError(f"{path}: corrupt (no {', '.join(missing)})")
    return meta


def load_policy(directory: str | Path, use_ema: bool = True,
                kind: str | None = None, device: str | torch.device = "cpu") -> PolicyBundle:
    """Rebuild a policy from a checkpoint; ``kind``: refuse a checkpoint of another type;
    ``device``: where the policy is put (the weights are read to the CPU first: a
    checkpoint trained on any device loads on any other; ``trained_on`` in policy.json
    only records where it was made).

    Every way a checkpoint can be missing, corrupt or inconsistent raises CheckpointError.
    ``directory`` may name a policy that ships with kinbi: ``pretrained:<name>``
    (:mod:`kinbi.learn.pretrained`).
    """
    from kinbi.learn.pretrained import resolve_checkpoint

    directory = resolve_checkpoint(directory)
    if (directory / "commit.json").is_file():  # kinbi.learn.commit's journal
        raise CheckpointError(f"{directory}: a checkpoint write there was cut short (its "
                              "files are of two epochs); run its training command again to "
                              "finish it")
    meta = read_policy_json(directory)
    path = directory / "policy.json"
    if kind is not None and meta["kind"] != kind:
        raise CheckpointError(f"{directory}: holds a {meta['kind']!r} policy, not {kind!r}")
    try:
        config = PolicyConfig.from_dict(meta["config"])
        policy = build_policy(config, meta["sizes"])
        normalizer = Normalizer.from_json(meta["normalizer"])
        obs_keys = tuple(str(k) for k in meta["obs_keys"])
        env_args = dict(meta["env_args"])
        for key in ("task", "backend", "arm"):
            env_args[key]  # noqa: B018  (KeyError below when absent)
    except (KinbiError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CheckpointError(f"{path}: corrupt or from another kinbi "
                              f"({type(exc).__name__}: {exc})") from None
    if not normalizer.is_finite():
        raise CheckpointError(f"{path}: corrupt (its normaliser holds NaN or infinite "
                              "statistics; a policy would act NaN)")
    if config.kind != meta["kind"]:
        raise CheckpointError(f"{path}: corrupt (kind {meta['kind']!r}, config of a "
                              f"{config.kind!r} policy)")
    if policy_kind(config.kind).checks_obs_layout and meta.get("obs_layout") != OBS_LAYOUT:
        raise CheckpointError(f"{directory}: observation layout {meta.get('obs_layout')!r}, "
                              f"this kinbi builds {OBS_LAYOUT!r} (retrain the policy)")
    recorded = meta.get("sha256") or {}
    if not isinstance(recorded, dict):
        raise CheckpointError(f"{path}: corrupt (sha256 is a {type(recorded).__name__}, not "
                              "an object of file checksums)")
    # EMA weights where the checkpoint has them; a checkpoint whose policy.json records EMA
    # weights that are gone is damaged (never a silent fall back to the raw weights)
    has_ema = (directory / "ema.safetensors").is_file() or "ema.safetensors" in recorded
    name = "ema.safetensors" if use_ema and has_ema else "model.safetensors"
    weights = directory / name
    if not weights.is_file():
        raise CheckpointError(f"{directory}: no {name} (the weights are missing)")
    try:
        state = load_file(str(weights))
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"{weights}: corrupt or unreadable ({exc})") from None
    expected = recorded.get(name)  # absent in checkpoints made before it
    if expected is not None and tensors_sha256(state) != expected:
        raise CheckpointError(f"{weights}: its content does not match the SHA-256 in "
                              "policy.json (damaged, or replaced by other weights)")
    try:
        missing, unexpected = policy.load_state_dict(state, strict=False)
    except RuntimeError as exc:  # a tensor of another shape
        first = str(exc).split("\n\t")[1] if "\n\t" in str(exc) else str(exc)
        raise CheckpointError(f"{weights}: does not fit the {config.kind} policy that "
                              f"policy.json describes ({first.strip()})") from None
    if missing or unexpected:
        raise CheckpointError(f"{weights}: does not fit a {config.kind} policy of this size "
                              f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
    from kinbi.learn.devices import resolve_device

    policy.to(resolve_device(device)).eval()
    return PolicyBundle(policy, normalizer, env_args, obs_keys)
