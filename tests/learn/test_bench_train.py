"""`kinbi bench train`: the fields and their consistency on a tiny network."""

from __future__ import annotations

import json

import pytest

from kinbi.bench.train import FLOPS_PER_CYCLE, bench_train, cpu_peak_gflops
from kinbi.cli import main

TINY = {"d_emb": 16, "heads": 2, "layers": 1}


@pytest.mark.parametrize("kind", ["dp", "actionflow"])
def test_fields_present_and_consistent(kind):
    r = bench_train(kind, batch_size=8, repeats=2, network=TINY)
    assert r["step_ms"] > 0 and r["samples_per_s"] == pytest.approx(8e3 / r["step_ms"])
    assert r["flops_per_step"] > 0
    assert r["mflop_per_sample"] == pytest.approx(r["flops_per_step"] / 8 / 1e6)
    assert r["achieved_gflops"] == pytest.approx(r["flops_per_step"] / r["step_ms"] / 1e6)
    peak = r["peak"]
    assert peak["flops_per_cycle"] in {n for _, n in FLOPS_PER_CYCLE} | {2, 16}
    if peak["peak_gflops"] is not None:  # a clock in /proc/cpuinfo
        assert peak["peak_gflops"] == pytest.approx(peak["clock_ghz"] * peak["flops_per_cycle"])
        assert 0 < r["peak_share"] < 1
    assert r["gemm_gflops"] > 0 and 0 < r["gemm_share"]


def test_flops_scale_with_the_batch():
    small = bench_train("fm", batch_size=4, repeats=1, network=TINY)
    large = bench_train("fm", batch_size=16, repeats=1, network=TINY)
    assert large["flops_per_step"] == pytest.approx(4 * small["flops_per_step"], rel=0.02)


def test_peak_of_this_cpu_is_named():
    peak = cpu_peak_gflops()
    assert peak["isa"] in {name for name, _ in FLOPS_PER_CYCLE} | {"scalar"}


def test_cli_writes_the_json(tmp_path, capsys):
    out = tmp_path / "t.json"
    assert main(["bench", "train", "--policies", "fm", "--batch", "8", "--repeats", "1",
                 "--json", str(out)]) == 0
    runs = json.loads(out.read_text())["runs"]
    assert [(r["policy"], r["batch"], r["compiled"]) for r in runs] == [("fm", 8, False)]
    assert "samples/s" in capsys.readouterr().out
    assert main(["bench", "train", "--policies", "transformer"]) == 2


def test_gpu_check_turns_step_times_into_the_thesis_presets_hours():
    import importlib.util
    import sys
    from pathlib import Path

    from kinbi.experiments.compute import thesis_steps

    path = Path(__file__).parents[2] / "bench" / "gpu_check.py"
    spec = importlib.util.spec_from_file_location("gpu_check", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["gpu_check"] = module  # (its dataclass looks itself up there)
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules["gpu_check"]
    rows = [{"policy": "dp", "batch": 128, "step_ms": 2.0},
            {"policy": "dp", "batch": 128, "step_ms": 1.0},  # the compiled one: the faster
            {"policy": "dp", "batch": 1024, "step_ms": 0.1},  # not the thesis's batch
            {"policy": "actionflow", "batch": 128, "step_ms": 4.0}]
    hours = module.thesis_gpu_hours(rows)
    steps = thesis_steps()
    assert hours["dp"] == pytest.approx(steps["dp"] * 1e-3 / 3600)
    assert hours["actionflow"] == pytest.approx(steps["actionflow"] * 4e-3 / 3600)
    assert hours["total"] == pytest.approx(hours["dp"] + hours["actionflow"])
