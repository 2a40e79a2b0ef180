"""Replaying stored demonstrations: the env a dataset was made with, and verification.

``verify`` restores every stored state, recomputes the observations and compares them with
the stored ones, and steps every stored action from its state and compares the result with
the next stored state: a dataset passes only if both agree to ``tol`` (1e-12) everywhere.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from kinbi.data.store import DatasetError, demo_names, env_args, reading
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

    def ok(self, tol: float = TOLERANCE) -> bool:
        return self.obs_error <= tol and self.state_error <= tol


def check_demo(env: BimanualTask, group: h5py.Group, name: str) -> DemoCheck:
    states = group["states"][()]
    actions = group["actions"][()]
    final = group["final_state"][()]
    obs = {k: group["obs"][k][()] for k in group["obs"]}
    T = len(actions)
    if len(states) != T or any(len(v) != T for v in obs.values()):
        raise DatasetError(f"{name}: states, actions and observations differ in length")
    obs_error = state_error = 0.0
    for t in range(T):
        env.set_state(states[t])
        now = env.observe()
        if set(now) != set(obs):
            raise DatasetError(f"{name}: stored observation keys {sorted(obs)} differ from "
                               f"the task's {sorted(now)}")
        for key, value in now.items():
            obs_error = max(obs_error, float(np.max(np.abs(value - obs[key][t]))))
        env.step(actions[t])
        after = states[t + 1] if t + 1 < T else final
        state_error = max(state_error, float(np.max(np.abs(env.get_state() - after))))
    return DemoCheck(name, T, obs_error, state_error)


def verify(path: str | Path, demos: list[str] | None = None) -> list[DemoCheck]:
    """Replay every demo (or ``demos``) of the dataset at ``path``."""
    path = Path(path)
    with reading(path) as f:
        env = env_for(env_args(f), path)
        names = demo_names(f) if demos is None else demos
        out = []
        for name in names:
            if name not in f["data"]:
                raise DatasetError(f"{path}: no demo {name!r}")
            try:
                out.append(check_demo(env, f["data"][name], name))
            except (KeyError, ValueError, OSError) as exc:
                raise DatasetError(f"{path}: demo {name} is damaged ({exc})") from None
        return out


def info(path: str | Path) -> dict:
    """Summary of a dataset: episodes, steps, success counts, keys, env args."""
    path = Path(path)
    with reading(path) as f:
        data = f["data"]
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
