"""KINBI_PORTABLE_MATH=1 pins numpy's, OpenBLAS's, MKL's and ATen's kernels to their AVX2
paths when kinbi is imported (kinbi.portable_math), keeps a variable the user set, and marks
every study step's cache key; without it nothing is set and the keys are those of before."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from kinbi.portable_math import OPT_IN, PORTABLE_MATH_ENV

ROOT = Path(__file__).resolve().parents[1]
PROBE = ("import json, os, kinbi, torch; from kinbi.portable_math import in_effect; "
         "from kinbi.experiments.steps import device_key; "
         f"names = {list(PORTABLE_MATH_ENV)!r}; "
         "print(json.dumps({'env': {k: os.environ.get(k) for k in names}, "
         "'aten': torch.backends.cpu.get_cpu_capability(), 'in_effect': in_effect(), "
         "'key': device_key('cpu')}))")


def _probe(**env: str) -> dict:
    clean = {k: v for k, v in os.environ.items() if k not in PORTABLE_MATH_ENV and k != OPT_IN}
    out = subprocess.run([sys.executable, "-c", PROBE], env=clean | env, cwd=ROOT, text=True,
                         capture_output=True, timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_by_default_nothing_is_pinned_and_keys_are_unchanged():
    r = _probe()
    assert all(v is None for v in r["env"].values())
    assert r["key"] == {}


def test_portable_math_pins_the_libraries_imported_after_kinbi_and_marks_the_keys():
    r = _probe(**{OPT_IN: "1"})
    assert r["env"] == PORTABLE_MATH_ENV
    assert r["aten"] in ("AVX2", "DEFAULT")
    assert r["in_effect"] == {"torch": True, "numpy": True}
    assert r["key"] == {"math": "portable"}


def test_a_users_variable_is_kept():
    r = _probe(**{OPT_IN: "1", "MKL_CBWR": "COMPATIBLE"})
    assert r["env"]["MKL_CBWR"] == "COMPATIBLE"
    assert r["env"]["ATEN_CPU_CAPABILITY"] == "avx2"
