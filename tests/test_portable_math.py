"""kinbi pins numpy's, OpenBLAS's, MKL's and ATen's kernels to their AVX2 paths when it is
imported (kinbi.portable_math), unless the user opts out or set a variable already; on a
CPU without AVX-512 the pinned run is bit for bit the unpinned one."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from kinbi.portable_math import OPT_OUT, PORTABLE_MATH_ENV

ROOT = Path(__file__).resolve().parents[1]
PROBE = ("import json, os, kinbi, torch; from kinbi.portable_math import in_effect; "
         f"names = {list(PORTABLE_MATH_ENV)!r}; "
         "print(json.dumps({'env': {k: os.environ.get(k) for k in names}, "
         "'aten': torch.backends.cpu.get_cpu_capability(), 'in_effect': in_effect()}))")


def _run(code: str, **env: str) -> str:
    clean = {k: v for k, v in os.environ.items() if k not in PORTABLE_MATH_ENV and k != OPT_OUT}
    out = subprocess.run([sys.executable, "-c", code], env=clean | env, cwd=ROOT, text=True,
                         capture_output=True, timeout=300, check=True)
    return out.stdout.strip().splitlines()[-1]


def test_importing_kinbi_pins_the_libraries_imported_after_it():
    r = json.loads(_run(PROBE))
    assert r["env"] == PORTABLE_MATH_ENV
    assert r["aten"] in ("AVX2", "DEFAULT")
    assert r["in_effect"] == {"torch": True, "numpy": True}


def test_a_users_variable_is_kept_and_the_opt_out_sets_nothing():
    r = json.loads(_run(PROBE, MKL_CBWR="COMPATIBLE"))
    assert r["env"]["MKL_CBWR"] == "COMPATIBLE"
    assert r["env"]["ATEN_CPU_CAPABILITY"] == "avx2"
    r = json.loads(_run(PROBE, **{OPT_OUT: "1"}))
    assert all(v is None for v in r["env"].values())


TRAIN = """
import hashlib, sys, tempfile, torch
from pathlib import Path
import kinbi
torch.set_num_threads(1)
from kinbi.data.collect import CollectConfig, collect
from kinbi.learn.policies.base import PolicyConfig
from kinbi.learn.train import TrainConfig, train
demos, out = Path(sys.argv[1]), Path(tempfile.mkdtemp())
train(TrainConfig(demos, out, PolicyConfig(kind="fm", d_emb=16, heads=2, layers=1),
                  epochs=2, batch_size=32, lr=5e-4, warmup_epochs=0))
print(hashlib.sha256((out / "model.safetensors").read_bytes()).hexdigest())
"""


def _has_avx512() -> bool:
    try:
        return "avx512f" in Path("/proc/cpuinfo").read_text()
    except OSError:
        return True


@pytest.mark.skipif(_has_avx512(), reason="on an AVX-512 CPU the pinned path is another one")
def test_on_an_avx2_cpu_pinning_changes_no_bit(tmp_path):
    from kinbi.data.collect import CollectConfig, collect

    demos = tmp_path / "lift.hdf5"
    collect(CollectConfig("lift", 2, demos), progress=False)
    code = TRAIN.replace("sys.argv[1]", repr(str(demos)))
    pinned, native = _run(code), _run(code, **{OPT_OUT: "1"})
    assert len(pinned) == 64 and pinned == native
