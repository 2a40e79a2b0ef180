"""Collection and evaluation on a two-node Ray cluster (Ray's own test cluster on this
machine: two nodes of one CPU each on 127.0.0.1), one node killed mid-run: the killed
node's shard runs again on the other, no finished episode is lost or written twice, and the
files and results equal a local run's bit for bit (same seeds, same states, same actions).

The node is killed while it is known to run a shard: the shard function is wrapped so that,
on the victim node, it first leaves a marker file and waits (the test kills the node when
the marker appears); everywhere else, and on the retry, it runs as it is.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

ray = pytest.importorskip("ray")

from kinbi.data import collect as collect_module  # noqa: E402
from kinbi.data.collect import CollectConfig, collect  # noqa: E402
from kinbi.exec.ray import LOCAL_ONLY_ENV  # noqa: E402
from kinbi.learn import evaluate as evaluate_module  # noqa: E402
from kinbi.learn import rollouts as rollouts_module  # noqa: E402
from kinbi.learn.evaluate import evaluate  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

EPISODES = 4
VICTIM: dict = {}
"""Which node the wrapped shards stall on, and where they leave their marker (read in the
Ray workers: this module is pickled by value)."""


def _stall_on_victim() -> None:
    import ray as ray_in_worker

    if ray_in_worker.get_runtime_context().get_node_id() == VICTIM.get("node"):
        Path(VICTIM["marker"]).write_text("running on the victim")
        time.sleep(60)  # the node dies meanwhile


def run_episode_stalled(task, backend, arm, seed):
    _stall_on_victim()
    return collect_module.run_episode(task, backend, arm, seed)


def rollouts_stalled(job):
    _stall_on_victim()
    return rollouts_module.roll_out(job)


@pytest.fixture(scope="module")
def cluster():
    """A head node and a worker node, one CPU each, on 127.0.0.1; the driver connected."""
    from ray._private import ray_constants
    from ray.cluster_utils import Cluster

    os.environ[LOCAL_ONLY_ENV] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False  # nodes take 127.0.0.1 and listen there only
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    fast = {"health_check_initial_delay_ms": 0, "health_check_period_ms": 200,
            "health_check_failure_threshold": 3}
    c = Cluster(initialize_head=True, head_node_args={
        "num_cpus": 1, "include_dashboard": False, "node_ip_address": "127.0.0.1",
        "_system_config": fast})
    c.add_node(num_cpus=1, node_ip_address="127.0.0.1")
    ray.init(address=c.address, logging_level="warning")
    c.wait_for_nodes()
    yield c
    ray.shutdown()
    c.shutdown()


def _kill_when_marked(cluster, victim, marker: Path) -> threading.Thread:
    def watch():
        end = time.monotonic() + 120
        while not marker.exists() and time.monotonic() < end:
            time.sleep(0.05)
        cluster.remove_node(victim, allow_graceful=False)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


def _victim(cluster, tmp_path: Path, name: str):
    """A fresh worker node to kill (the earlier one may be gone), armed for the stall."""
    for node in list(cluster.worker_nodes):
        cluster.remove_node(node, allow_graceful=False)
    node = cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")
    cluster.wait_for_nodes()
    marker = tmp_path / f"{name}.marker"
    VICTIM.update(node=node.node_id, marker=str(marker))
    return node, marker


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The same seeds collected locally, in this process."""
    path = tmp_path_factory.mktemp("local") / "lift.hdf5"
    collect(CollectConfig("lift", EPISODES, path), progress=False)
    return path


def test_the_cluster_listens_on_loopback_only(cluster):
    nodes = [n for n in ray.nodes() if n["Alive"]]
    assert len(nodes) == 2 and {n["NodeManagerAddress"] for n in nodes} == {"127.0.0.1"}


def test_a_gpu_request_on_a_cluster_without_gpus_is_refused_not_queued(cluster):
    from kinbi.exec import ExecutorError, Resources, make_executor

    with pytest.raises(ExecutorError, match="asks for 1 GPU.*has 0"):
        with make_executor("ray", 2) as ex:
            ex.map(abs, [(-1,)], Resources(gpus=1.0))


def test_collection_survives_a_killed_node_with_the_local_files_bits(
        cluster, reference, tmp_path, monkeypatch):
    victim, marker = _victim(cluster, tmp_path, "collect")
    monkeypatch.setattr(collect_module, "run_episode", run_episode_stalled)
    killer = _kill_when_marked(cluster, victim, marker)
    out = tmp_path / "lift.hdf5"
    report = collect(CollectConfig("lift", EPISODES, out, workers=2, executor="ray"),
                     progress=False)
    killer.join(timeout=5)
    assert marker.exists() and report.retried >= 1  # the victim's episode ran again
    assert report.kept == EPISODES
    with h5py.File(out) as a, h5py.File(reference) as b:
        assert sorted(a["data"]) == sorted(b["data"])
        seeds = [int(a["data"][n].attrs["seed"]) for n in sorted(a["data"])]
        assert seeds == [int(b["data"][n].attrs["seed"]) for n in sorted(b["data"])]
        assert len(set(seeds)) == len(seeds)  # nothing written twice
        for name in b["data"]:
            for key in ("states", "actions"):
                assert np.array_equal(a["data"][name][key][()], b["data"][name][key][()])


@pytest.fixture(scope="module")
def checkpoint(reference, tmp_path_factory) -> Path:
    from kinbi.learn.policies.base import PolicyConfig
    from kinbi.learn.train import TrainConfig, train

    out = tmp_path_factory.mktemp("fm") / "fm"
    config = PolicyConfig(kind="fm", d_emb=16, heads=2, layers=1, inference_steps=2)
    train(TrainConfig(reference, out, config, epochs=1, batch_size=32, ema_decay=0.0,
                      demos=2), progress=False)
    return out


def _episodes(r: dict) -> list[tuple]:
    return list(zip(r["seeds"], r["success"], r["lengths"], r["actions_sha256"],
                    r["failures"], strict=True))


def test_evaluation_survives_a_killed_node_with_the_local_results(
        cluster, checkpoint, tmp_path, monkeypatch):
    local = evaluate(checkpoint, 6, seed=3, horizon=10)
    real = evaluate_module.roll_out
    victim, marker = _victim(cluster, tmp_path, "eval")
    monkeypatch.setattr(evaluate_module, "roll_out", rollouts_stalled)
    killer = _kill_when_marked(cluster, victim, marker)
    journal = tmp_path / "shards"
    r = evaluate(checkpoint, 6, seed=3, horizon=10, batch=2, workers=2, executor="ray",
                 journal=journal)
    killer.join(timeout=5)
    assert marker.exists() and r["retried"] >= 1 and r["shards"] == 3
    assert _episodes(r) == _episodes(local)  # bit for bit: the actions' SHA-256 too
    assert r["success_rate"] == local["success_rate"]
    assert len(list(journal.glob("shard-*.json"))) == 3  # each shard kept once
    # a driver that died after some shards continues from them: only the rest run again
    (journal / sorted(p.name for p in journal.glob("shard-*.json"))[0]).unlink()
    monkeypatch.setattr(evaluate_module, "roll_out", real)
    again = evaluate(checkpoint, 6, seed=3, horizon=10, batch=2, workers=2,
                     executor="ray", journal=journal)
    assert again["shards"] == 2 and again["batch"] == 1  # the two missing seeds only
    assert _episodes(again) == _episodes(local)


def test_an_interrupted_ray_collection_continues_to_the_same_file(
        cluster, reference, tmp_path, monkeypatch):
    """Ctrl-C in the driver after two episodes (the running tasks are cancelled): the same
    command continues the file to the local run's bits."""
    from kinbi.data.store import DatasetWriter

    _victim(cluster, tmp_path, "none")  # two nodes again; no shard stalls (no marker)
    VICTIM.clear()
    real, calls = DatasetWriter.add, []

    def interrupted(self, result):
        calls.append(result.seed)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self, result)

    monkeypatch.setattr(DatasetWriter, "add", interrupted)
    out = tmp_path / "lift.hdf5"
    with pytest.raises(KeyboardInterrupt):
        collect(CollectConfig("lift", EPISODES, out, workers=2, executor="ray"),
                progress=False)
    monkeypatch.setattr(DatasetWriter, "add", real)
    report = collect(CollectConfig("lift", EPISODES, out, workers=2, executor="ray"),
                     progress=False)
    assert report.kept == EPISODES and report.new_episodes >= EPISODES - 2
    with h5py.File(out) as a, h5py.File(reference) as b:
        assert sorted(a["data"]) == sorted(b["data"])
        for name in b["data"]:
            assert np.array_equal(a["data"][name]["states"][()], b["data"][name]["states"][()])


def test_a_study_on_ray_has_the_local_keys_and_results(cluster, tmp_path):
    """Every step a Ray task (the collect step's episodes nested Ray tasks): the same cache
    keys, dataset, weights and rollouts as the same study run locally in this process."""
    from kinbi.experiments import run_study

    _victim(cluster, tmp_path, "none")
    VICTIM.clear()
    on_ray = run_study("sanity", "ci", tmp_path / "ray", workers=2, policies=("fm",),
                       executor="ray")
    local = run_study("sanity", "ci", tmp_path / "local", policies=("fm",))
    assert on_ray["compute"]["executor"] == "ray" and on_ray["compute"]["steps_executed"] == 3
    for field in ("datasets", "results"):
        assert on_ray[field] == local[field]
    strip = ("epochs", "steps", "batch_size", "final_loss", "weights", "best_periodic",
             "loss_curve", "train_seconds")
    assert [{k: v for k, v in m.items() if k not in strip} for m in on_ray["models"]] == \
        [{k: v for k, v in m.items() if k not in strip} for m in local["models"]]
    assert [(e["key"], e["outputs_sha256"]) for e in on_ray["episodes"]] == \
        [(e["key"], e["outputs_sha256"]) for e in local["episodes"]]
