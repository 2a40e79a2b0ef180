"""Executors side by side on a loaded machine: local and Ray, 1 and 2 workers, collection
(`lift`, 40 episodes) and evaluation (fm, random weights, 32 episodes of 60 steps, batch
16), interleaved and repeated so that a change in the machine's load hits all of them.

    python bench/executors_interleaved.py OUT.json COLLECT_REPEATS EVAL_REPEATS

Rows as `kinbi bench collect` / `kinbi bench eval` write them, plus the 1-minute load
average before and after each (docs/benchmarks.md, "Executors").
"""
import json
import os
import sys

from kinbi.bench.collect import bench_collect
from kinbi.bench.executors import ray_started
from kinbi.bench.rollouts import bench_eval


def load():
    return os.getloadavg()[0]


def main():
    rows = {"collect": [], "eval": []}
    out = sys.argv[1]
    with ray_started("ray", 2, None) as startup:
        rows["ray_startup_s"] = startup
        print("ray startup", startup, flush=True)
        for rep in range(int(sys.argv[2])):
            for w in (1, 2):
                for ex in ("local", "ray"):
                    l0 = load()
                    r = bench_collect("lift", 40, w, "osc", ex)
                    r.update(rep=rep, load_before=l0, load_after=load())
                    rows["collect"].append(r)
                    print(f"collect rep {rep} {ex} w{w}: {r['episodes_per_minute']:.1f} ep/min, "
                          f"overhead {r['overhead_ms_per_task']:.2f} ms, load {l0:.1f}",
                          flush=True)
                    json.dump(rows, open(out, "w"), indent=1)
        for rep in range(int(sys.argv[3])):
            for w in (1, 2):
                for ex in ("local", "ray"):
                    l0 = load()
                    r = bench_eval("fm", 32, (16,), "cpu", 60, w, None, ex)
                    r.update(rep=rep, load_before=l0, load_after=load())
                    rows["eval"].append(r)
                    run = r["runs"][0]
                    print(f"eval rep {rep} {ex} w{w}: {run['episodes_per_minute']:.1f} ep/min, "
                          f"shards {run['shards']}, overhead {r['overhead_ms_per_task']:.2f} "
                          f"ms, load {l0:.1f}", flush=True)
                    json.dump(rows, open(out, "w"), indent=1)


if __name__ == "__main__":
    main()
