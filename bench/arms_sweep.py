"""Expert success of every task on every registered arm (and mixed rigs), through the CLI.

Each (task, arm) cell is one ``kinbi expert --task T --arm A --episodes N --seed S --json``
run, its JSON kept under ``--out``; a cell whose JSON exists is not rerun, so an interrupted
sweep continues where it stopped. The summary (``--out``/summary.json and a Markdown table
on stdout) gives success, MuJoCo warnings, failure reasons and expert env steps/s
(control steps per wall second of the expert's episodes, planning included)::

    nice -n 19 .venv/bin/python bench/arms_sweep.py --episodes 100 --out docs/bench/arms
    nice -n 19 .venv/bin/python bench/arms_sweep.py --arms ur5 panda+ur5 --tasks lift

One process per cell; ``--jobs`` runs that many cells side by side.
"""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import tyro

from kinbi.robots.cross_arm import cross_arm_rigs
from kinbi.robots.spec import list_arms
from kinbi.tasks import list_tasks

DEFAULT_ARMS = ("panda", *cross_arm_rigs())
"""The Panda and the catalogue's cross-arm set (:func:`~kinbi.robots.cross_arm.cross_arm_rigs`)."""


@dataclass(frozen=True)
class Args:
    out: Path = Path("docs/bench/arms")
    """folder of the per-cell JSONs and summary.json"""
    arms: tuple[str, ...] = DEFAULT_ARMS
    """registered arms, or left+right pairs for mixed rigs"""
    tasks: tuple[str, ...] = ()
    """tasks (default: every registered task)"""
    episodes: int = 100
    seed: int = 0
    backend: str = "osc"
    jobs: int = 1
    """cells run side by side"""


def cell_path(args: Args, task: str, arm: str) -> Path:
    label = f"{args.backend}_{args.episodes}_s{args.seed}"
    return args.out / f"{task}__{arm.replace('+', '-')}__{label}.json"


def run_cell(args: Args, task: str, arm: str) -> dict:
    path = cell_path(args, task, arm)
    if not path.is_file():
        cmd = [sys.executable, "-m", "kinbi.cli", "expert", "--task", task, "--arm", arm,
               "--episodes", str(args.episodes), "--seed", str(args.seed),
               "--backend", args.backend, "--json", str(path)]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            return {"task": task, "arm": arm, "error": done.stderr.strip().splitlines()[-1:]}
    return json.loads(path.read_text())


def main(args: Args) -> None:
    args.out.mkdir(parents=True, exist_ok=True)
    tasks = args.tasks or tuple(list_tasks())
    for arm in args.arms:
        for name in arm.split("+"):
            if name not in list_arms():
                raise SystemExit(f"arms_sweep: unknown arm {name!r}; valid: {list_arms()}")
    cells = [(t, a) for a in args.arms for t in tasks]
    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        results = list(pool.map(lambda c: run_cell(args, *c), cells))
    rows = []
    for r in results:
        if "error" in r:
            rows.append(r)
            continue
        rows.append({k: r[k] for k in ("task", "arm", "backend", "episodes", "seed",
                                       "success_rate", "mujoco_warnings", "failed_seeds",
                                       "failure_reasons")}
                    | {"steps_per_second": (r["mean_length"] / r["seconds_per_episode"]
                                            if r["mean_length"] else None)})
    (args.out / "summary.json").write_text(json.dumps(rows, indent=2) + "\n")
    print("| task | " + " | ".join(args.arms) + " |")
    print("|---|" + "---:|" * len(args.arms))
    by = {(r["task"], r["arm"]): r for r in rows}
    for task in tasks:
        cells_md = []
        for arm in args.arms:
            r = by[(task, arm)]
            if "error" in r:
                cells_md.append("error")
                continue
            rate = r["steps_per_second"]
            cells_md.append(f"{r['success_rate']:.0%} ("
                            + (f"{rate:.0f}/s" if rate else "plan infeasible")
                            + (f", {r['mujoco_warnings']} warn" if r["mujoco_warnings"] else "")
                            + ")")
        print(f"| `{task}` | " + " | ".join(cells_md) + " |")


if __name__ == "__main__":
    main(tyro.cli(Args))
