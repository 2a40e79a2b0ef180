"""Policy checkpoints: weights as safetensors, everything else as JSON (never pickle).

A checkpoint directory holds

    model.safetensors      the policy's parameters and buffers
    ema.safetensors        the exponential moving average of the weights (if trained with EMA)
    policy.json            kind, PolicyConfig, input/output sizes, observation keys or pose
                           names, normalisation statistics, the dataset's env_args
    train_state.safetensors / train_state.json   optimiser moments, step counters and RNG
                           states for bit-exact resume (written by the trainer)

A training run's directory is a checkpoint and its training state, committed as one unit
every epoch (:func:`commit_checkpoint`), beside ``log.csv``, ``tb/`` and ``best/``; the
section "Training runs" below checks it (:func:`check_run_directory`), finishes a commit a
kill cut short (:func:`recover_run`) and resumes it (:func:`resume_run`).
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
from kinbi.learn.commit import NEXT, CommitError, commit_files, file_sha256, recover, verify
from kinbi.learn.data import OBS_LAYOUT, Normalizer
from kinbi.learn.policies.base import Policy, PolicyConfig
from kinbi.learn.policies.registry import build_policy, policy_kind
from kinbi.outputs import atomic_path, os_reason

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
    writers = {name: _safetensors_writer(t) for name, t in tensors.items()}

    def write_meta(path: Path) -> None:
        path.write_text(json.dumps(meta, indent=1))
    writers["policy.json"] = write_meta
    return writers


def _safetensors_writer(tensors: dict[str, torch.Tensor]) -> Callable[[Path], None]:
    """``write(path)``: ``tensors`` as a safetensors file at ``path``."""
    def write(path: Path) -> None:
        save_file(tensors, str(path))
    return write


def _copier(src: Path) -> Callable[[Path], None]:
    """``write(path)``: the bytes of ``src`` into ``path``."""
    def write(path: Path) -> None:
        path.write_bytes(src.read_bytes())
    return write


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


# ---------------------------------------------------------------- training runs
RUN_FILES = frozenset({"model.safetensors", "ema.safetensors", "policy.json", "log.csv",
                       "train_state.json", "train_state.safetensors", "best", "commit.json",
                       "tb", "wandb", "wandb_id"})
"""What a run directory holds (``*.tmp`` and ``*.next`` files of an interrupted write
aside)."""

STATE_FILES = ("model.safetensors", "ema.safetensors", "policy.json",
               "train_state.safetensors")
"""The files ``train_state.json`` vouches for (by SHA-256), every one of them committed
with it as one unit."""

COMMIT_HOOK = None
"""Called at every point of a checkpoint's commit where a kill could land
(:func:`kinbi.learn.commit.commit_files`); tests set it to interrupt one there."""


def check_run_directory(out: Path, kind: str) -> None:
    """``out`` can take a run of policy ``kind``: absent, empty, a run to resume
    (``train_state.json``), or a run of ``kind`` begun here (its ``log.csv``) whose first
    checkpoint was never completed. Anything else is refused before a byte is written
    (CheckpointError naming it): a directory of other files (a dataset's, a project's), a
    checkpoint copied or exported without its training state (no log: a ``best/`` copy),
    or a checkpoint of another kind, which a fresh run would overwrite."""
    if not out.is_dir():
        return
    entries = {p.name for p in out.iterdir() if not p.name.endswith((".tmp", ".next"))}
    if not entries or "train_state.json" in entries:
        return
    others = sorted(entries - RUN_FILES)
    if others:
        raise CheckpointError(f"{out}: holds files that are not a training run's ("
                              f"{', '.join(others[:3])}{', ...' if len(others) > 3 else ''})"
                              "; choose a new or empty --out")
    held = _held_kind(out) if "policy.json" in entries else None
    if held is not None and held != kind:
        raise CheckpointError(f"{out}: holds a {held!r} checkpoint, not {kind!r}; "
                              "choose another --out")
    if "log.csv" not in entries:
        raise CheckpointError(f"{out}: holds a checkpoint without its training state "
                              "(train_state.json) or log: a copy, which a new run would "
                              "overwrite; choose another --out")


def _held_kind(out: Path) -> str | None:
    try:
        return json.loads((out / "policy.json").read_text()).get("kind")
    except (OSError, ValueError, AttributeError):
        return None


def recover_run(out: Path) -> None:
    """Finish a commit a kill cut short in run directory ``out`` and in its ``best/``
    (:func:`kinbi.learn.commit.recover`: completed if its journal was written, else
    undone)."""
    for directory in (Path(out), Path(out) / "best"):
        if directory.is_dir():
            recover(directory)


def _flat_optimizer(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    state = opt.state_dict()
    tensors = {f"state.{i}.{k}": v for i, s in state["state"].items() for k, v in s.items()
               if isinstance(v, torch.Tensor)}
    return tensors, {"param_groups": state["param_groups"]}


def _unflat_optimizer(tensors: dict[str, torch.Tensor], meta: dict) -> dict:
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        _, i, k = key.split(".", 2)
        state.setdefault(int(i), {})[k] = value
    return {"state": state, "param_groups": meta["param_groups"]}


def commit_checkpoint(out: Path, bundle: PolicyBundle, sizes: dict, ema, opt, run: dict,
                      epoch: int, best: dict, device: torch.device,
                      dataset_sha256: str) -> None:
    """Commit the checkpoint of ``epoch`` as one unit (:mod:`kinbi.learn.commit`): a kill
    or a full disk at any point leaves the previous epoch's files whole, or this epoch's
    once its journal is written; ``train_state.json`` holds the run's configuration
    ``run`` (``TrainConfig.to_json()``), ``best``, the optimiser's groups and the SHA-256
    of every other file (checked on resume). Tensors are written from the CPU
    (safetensors keep no device): it loads anywhere; ``trained_on`` only records where it
    was made. SIGINT / SIGTERM take effect only once the commit is done."""
    from kinbi.workers import signals_deferred

    writers = policy_writers(bundle, sizes, ema, extra={
        "epoch": epoch, "trained_on": str(device), "precision": run["precision"]})
    tensors, meta = _flat_optimizer(opt)
    tensors = {k: v.detach().contiguous().cpu() for k, v in tensors.items()}
    writers["train_state.safetensors"] = lambda path: save_file(tensors, str(path))

    def write_state(path: Path) -> None:  # last: the sums of the files staged before it
        files = {name: file_sha256(out / (name + NEXT)) for name in writers
                 if name != "train_state.json"}
        path.write_text(json.dumps({"config": run, "epoch": epoch,
                                    "best": best, "optimizer": meta,
                                    "dataset_sha256": dataset_sha256, "files": files},
                                   indent=1))
    writers["train_state.json"] = write_state
    try:
        with signals_deferred():
            commit_files(out, writers, COMMIT_HOOK)
    except (OSError, SafetensorError) as exc:
        held = epoch if recover(out) == "completed" else epoch - 1
        raise CheckpointError(f"{out}: cannot write the checkpoint of epoch {epoch} "
                              f"({os_reason(exc)}); the files there "
                              f"hold epoch {held}; free space and run the same command "
                              "again to resume") from None


def copy_best(out: Path) -> None:
    """``out``'s weights and ``policy.json`` into ``out/best``, committed as one unit."""
    names = [n for n in ("model.safetensors", "ema.safetensors", "policy.json")
             if (out / n).is_file()]
    commit_files(out / "best", {n: _copier(out / n) for n in names})


def config_diff(old: dict, new: dict, prefix: str = "") -> list[str]:
    """``key: old -> new`` for every differing entry of two (nested) config dicts."""
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "(absent)"), new.get(k, "(absent)")
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_diff(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: {a!r} there, {b!r} asked")
    return out


def _held_run(out: Path, run: dict) -> dict:
    """``out/train_state.json``, refused (CheckpointError) unless it holds a run of the
    configuration ``run`` (``TrainConfig.to_json()``; the epochs, output, device,
    compilation and tracker may differ, and the dataset's path where its content hash was
    recorded) whose files are the ones it was committed with."""
    try:
        meta = json.loads((out / "train_state.json").read_text())
        # fields older runs lack: what they were trained with (the EMA without warm-up)
        held = {"device": run["device"], "precision": "fp32", "ema_power": 0.0,
                "compile": False, "log": run["log"], **meta["config"]}
        held["policy"] = PolicyConfig.from_dict(held["policy"]).to_dict()  # older fields
        same = {k: held[k] for k in ("epochs", "out", "device", "compile", "log")}  # may
        # differ on resume
        if meta.get("dataset_sha256") is not None:  # the content decides, not its spelling
            same["dataset"] = held["dataset"]  # (w/x.hdf5, ./w/x.hdf5, a moved copy)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{out / 'train_state.json'}: corrupt ({exc!r}); delete the "
                              "directory or choose another --out") from None
    if held != run | same:
        diff = config_diff(held, run | same)
        raise CheckpointError(f"{out}: holds a run with another configuration ("
                              f"{'; '.join(diff)}); choose another --out")
    try:  # the files of one epoch, as committed (runs from before the manifest: unchecked)
        verify(out, meta.get("files", {}))
    except CommitError as exc:
        raise CheckpointError(f"{out}: cannot resume: {exc}; the files there are not one "
                              "epoch's whole checkpoint; delete the directory or choose "
                              "another --out") from None
    return meta


def resume_run(out: Path, run: dict, policy, ema, opt, dataset_sha256: str | None
               ) -> tuple[int, dict, dict | None]:
    """Restore weights, EMA and optimiser from ``out`` (a run of the configuration ``run``,
    ``TrainConfig.to_json()``); (start epoch, best eval, EMA). ``dataset_sha256``: the
    content hash the run must have begun on (None: not checked; runs written before the
    hash was recorded are not checked either)."""
    meta = _held_run(out, run)
    began_on = meta.get("dataset_sha256")
    if dataset_sha256 is not None and began_on is not None and began_on != dataset_sha256:
        raise CheckpointError(f"{out}: this run began on other data than {run['dataset']} "
                              "holds now (its content hash differs); pass "
                              "--allow-other-dataset to continue on it, or choose another --out")
    try:
        policy.load_state_dict(load_file(str(out / "model.safetensors")))
        if ema is not None:
            device = next(policy.parameters()).device
            ema = {k: v.to(device) for k, v in load_file(str(out / "ema.safetensors")).items()}
        opt.load_state_dict(_unflat_optimizer(load_file(str(out / "train_state.safetensors")),
                                              meta["optimizer"]))
        return meta["epoch"], meta["best"], ema
    except (OSError, ValueError, KeyError, TypeError, RuntimeError, SafetensorError) as exc:
        raise CheckpointError(f"{out}: cannot resume, the checkpoint is corrupt or incomplete "
                              f"({type(exc).__name__}: {exc}); delete the directory or choose "
                              "another --out") from None
