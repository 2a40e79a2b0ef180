"""Replaying stored demonstrations: the env a dataset was made with, and verification.

``verify`` checks everything a consumer of a dataset reads. Per demo: the seed attribute
reproduces the first state (``reset(seed)``); every stored state, restored, gives the
stored observations; every stored action, stepped from its state, gives the next stored
state, the stored action pose (the PoseTargets it mapped to), reward and done flag; the
lengths and ``num_samples`` agree. Per file: the demos are ``demo_0 … demo_{n-1}`` with
distinct seeds, ``total`` is the sum of their lengths, ``tried`` counts them and the failed
seeds, and the masks name only demos that exist. A dataset passes only if all of it agrees
to ``tol`` (1e-12); every difference is reported per demo.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from kinbi.data.store import DatasetError, demo_names, env_args, reading
from kinbi.errors import KinbiError
from kinbi.tasks.base import BimanualTask

TOLERANCE = 1e-12


def env_for(args: dict, path: Path | str = "dataset") -> BimanualTask:
    """The environment described by a dataset's ``env_args``."""
    from kinbi.tasks import list_tasks, make_task

    task = args.get("task")
    if task not in list_tasks():
        raise DatasetError(f"{path}: made with task {task!r}, which kinbi does not know "
                           f"(known: {', '.join(list_tasks())})")
    return make_task(task, backend=args["backend"], arm=args["arm"])


@dataclass(frozen=True)
class DemoCheck:
    """Result of replaying one demo.

    Attributes:
        name: the demo group.
        steps: control steps checked.
        obs_error: largest |stored − recomputed| observation value.
        state_error: largest |stored next state − state after stepping the stored action|.
    """

    name: str
    steps: int
    obs_error: float
    state_error: float
    problems: tuple[str, ...] = ()
    """Every other difference found (seed, action poses, rewards, lengths, ...)."""

    def ok(self, tol: float = TOLERANCE) -> bool:
        return self.obs_error <= tol and self.state_error <= tol and not self.problems


def _worst(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float)),
                        initial=0.0))


def check_demo(env: BimanualTask, group: h5py.Group, name: str,
               tol: float = TOLERANCE) -> DemoCheck:
    states = group["states"][()]
    actions = group["actions"][()]
    final = group["final_state"][()]
    obs = {k: group["obs"][k][()] for k in group["obs"]}
    poses = group["action_poses"][()] if "action_poses" in group else None
    rewards = group["rewards"][()] if "rewards" in group else None
    dones = group["dones"][()] if "dones" in group else None
    T = len(actions)
    if len(states) != T or any(len(v) != T for v in obs.values()):
        raise DatasetError(f"{name}: states, actions and observations differ in length")
    problems = []
    for key, array in (("action_poses", poses), ("rewards", rewards), ("dones", dones)):
        if array is None:
            problems.append(f"no {key}")
        elif len(array) != T:
            problems.append(f"{len(array)} {key} for {T} actions")
    if int(group.attrs.get("num_samples", -1)) != T:
        problems.append(f"num_samples {group.attrs.get('num_samples')} but {T} actions")
    if "seed" in group.attrs:  # the seed must reproduce the first state
        env.reset(seed=int(group.attrs["seed"]))
        error = _worst(env.get_state(), states[0]) if T else 0.0
        if error > tol:
            problems.append(f"seed {int(group.attrs['seed'])} does not give the first state "
                            f"(difference {error:.3g})")
        # the recorded scene and state layout must be the ones this seed builds
        if "model_file" in group.attrs and group.attrs["model_file"] != env.model_xml():
            problems.append("model_file is not the scene its seed builds (the MJCF was "
                            "replaced or edited)")
        if "state_layout" in group.attrs:
            try:
                layout = json.loads(group.attrs["state_layout"])
            except (TypeError, ValueError):
                layout = None
            if layout != env.state_layout():
                problems.append("state_layout is not the layout of the task's states")
    else:
        problems.append("no seed attribute")
    obs_error = state_error = pose_error = reward_error = 0.0
    for t in range(T):
        env.set_state(states[t])
        now = env.observe()
        if set(now) != set(obs):
            raise DatasetError(f"{name}: stored observation keys {sorted(obs)} differ from "
                               f"the task's {sorted(now)}")
        for key, value in now.items():
            obs_error = max(obs_error, _worst(value, obs[key][t]))
        _, reward, terminated, _, _ = env.step(actions[t])
        after = states[t + 1] if t + 1 < T else final
        state_error = max(state_error, _worst(env.get_state(), after))
        if poses is not None and t < len(poses) and env.last_targets is not None:
            pose_error = max(pose_error, _worst(env.last_targets.to_array(), poses[t]))
        if rewards is not None and t < len(rewards):
            reward_error = max(reward_error, abs(float(reward) - float(rewards[t])))
    if pose_error > tol:
        problems.append(f"action_poses differ from the replayed targets by {pose_error:.3g}")
    if reward_error > tol:
        problems.append(f"rewards differ from the replay by {reward_error:.3g}")
    if dones is not None and len(dones) == T and T and (not bool(dones[-1])
                                                        or bool(np.any(dones[:-1]))):
        problems.append("dones must be set on the last step only")
    return DemoCheck(name, T, obs_error, state_error, tuple(problems))


def check_file(f: h5py.File) -> list[str]:
    """The file-level differences (module doc) of an open dataset."""
    data = f["data"]
    names = demo_names(f)
    problems = []
    expected = [f"demo_{i}" for i in range(len(names))]
    if names != expected:
        missing = sorted(set(expected) - set(names), key=lambda n: int(n.split("_")[1]))
        problems.append(f"demo groups are not demo_0 … demo_{len(names) - 1}"
                        + (f" (missing {', '.join(missing[:5])})" if missing else ""))
    seeds = [int(data[n].attrs["seed"]) for n in names if "seed" in data[n].attrs]
    if len(set(seeds)) != len(seeds):
        problems.append("two demos share a seed")
    steps = sum(int(data[n].attrs.get("num_samples", 0)) for n in names)
    if "total" in data.attrs and int(data.attrs["total"]) != steps:
        problems.append(f"total says {int(data.attrs['total'])} steps, the demos hold {steps}")
    failed = json.loads(data.attrs.get("failed", "{}"))
    if "tried" in data.attrs and int(data.attrs["tried"]) != len(names) + len(failed):
        problems.append(f"tried says {int(data.attrs['tried'])}, the file holds {len(names)} "
                        f"demos and {len(failed)} failed seeds")
    if "mask" in f:
        for key in f["mask"]:
            named = [n.decode() if isinstance(n, bytes) else str(n) for n in f["mask"][key][()]]
            absent = [n for n in named if n not in data]
            if absent:
                problems.append(f"mask {key} names missing demos {', '.join(absent[:5])}")
            twice = sorted({n for n in named if named.count(n) > 1})
            if twice:  # a demo counted twice: its windows weigh double in training
                problems.append(f"mask {key} names {', '.join(twice[:5])} more than once")
    return problems


def verify(path: str | Path, demos: list[str] | None = None) -> list[DemoCheck]:
    """Replay every demo (or ``demos``) of the dataset at ``path`` (module doc); the
    file-level differences come first, as a check named ``file``."""
    path = Path(path)
    with reading(path) as f:
        if "imported_from" in f["data"].attrs:  # kinbi.data.lerobot_import: no states
            raise DatasetError(f"{path}: imported from a LeRobot export, which holds no "
                               "simulator states: it cannot be replayed (its actions and "
                               "observations are as exported)")
        env = env_for(env_args(f), path)
        names = demo_names(f) if demos is None else demos
        out = []
        file_problems = check_file(f) if demos is None else []
        if file_problems:
            out.append(DemoCheck("file", 0, 0.0, 0.0, tuple(file_problems)))
        for name in names:
            if name not in f["data"]:
                raise DatasetError(f"{path}: no demo {name!r}")
            try:
                out.append(check_demo(env, f["data"][name], name))
            except (KinbiError, KeyError, ValueError, OSError) as exc:
                # this demo cannot be replayed at all (a missing or short array, NaN, a
                # state of another task): said for it, and the other demos still checked
                reason = " ".join(str(exc).split()) or type(exc).__name__
                prefix = f"{name}: "
                reason = reason[len(prefix):] if reason.startswith(prefix) else reason
                out.append(DemoCheck(name, 0, 0.0, 0.0,
                                     (f"cannot be replayed ({reason})",)))
        return out


def info(path: str | Path) -> dict:
    """Summary of a dataset: episodes, steps, success counts, keys, env args (a dataset
    with a damaged object anywhere is refused: DatasetError)."""
    from kinbi.data.store import open_every_member

    path = Path(path)
    with reading(path) as f:
        data = f["data"]
        open_every_member(data)
        names = demo_names(f)
        lengths = [int(data[n].attrs["num_samples"]) for n in names]
        first = data[names[0]] if names else None
        return {
            "file": str(path),
            "env_args": env_args(f),
            "episodes": len(names),
            "steps": int(data.attrs["total"]),
            "mean_length": float(np.mean(lengths)) if lengths else 0.0,
            "seeds": [int(data[n].attrs["seed"]) for n in names],
            "tried": int(data.attrs.get("tried", len(names))),
            "failures": int(data.attrs.get("failures", 0)),
            "failure_reasons": json.loads(data.attrs.get("failure_reasons", "{}")),
            "obs_keys": sorted(first["obs"]) if first is not None else [],
            "datasets": sorted(k for k in first if k != "obs") if first is not None else [],
            "masks": {k: len(f["mask"][k]) for k in f["mask"]} if "mask" in f else {},
        }
