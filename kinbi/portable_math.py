"""One floating-point code path on every x86-64 CPU with AVX2, so that a seeded run gives the
same bits on an AVX-512 Xeon as on an AVX2 EPYC.

The libraries under kinbi pick their kernels at run time by the CPU's instruction sets, and
other kernels sum in other orders: a seeded training on an AVX-512 machine and on an AVX2
one give other weights (measured here: pinning ATen to its default kernels, or MKL to its
COMPATIBLE path, changes the weights of a 3-epoch training). These environment variables
pin each library to its AVX2 path; they take effect in a process that sets them before it
imports the library, and in every process it starts:

=============================  ===============================================  ========
variable                       library (what it pins)                           value
=============================  ===============================================  ========
``ATEN_CPU_CAPABILITY``        torch's ATen (vectorised element-wise, norms)    avx2
``MKL_CBWR``                   Intel MKL (torch's GEMM; conditional numerical   AVX2,
                               reproducibility, strict)                         STRICT
``OPENBLAS_CORETYPE``          OpenBLAS (numpy's linear algebra)                Haswell
``NPY_DISABLE_CPU_FEATURES``   numpy's dispatched ufunc loops (exp, sin, ...)   AVX-512
=============================  ===============================================  ========

On an AVX2 machine these are the paths the libraries take anyway (the weights, datasets and
rollouts are bit for bit those of an unpinned run: checked on the 2-core EPYC); on an
AVX-512 machine they give up its wider kernels (training somewhat slower) for the AVX2
machine's bits. ``kinbi`` applies them when it is imported (so in the CLI, its workers and
any script that imports kinbi before numpy and torch); ``KINBI_NATIVE_MATH=1`` leaves every
library to its own choice. A variable the user has set is never changed. kinbi's C sampler
needs no pinning: its AVX2 and AVX-512 kernels give identical bits
(``kinbi/learn/native/actionflow_sampler.c``). What stays machine-dependent: MuJoCo and
Pinocchio are compiled without run-time dispatch, so they differ only between builds.
"""

from __future__ import annotations

import os
import sys

PORTABLE_MATH_ENV = {
    "ATEN_CPU_CAPABILITY": "avx2",
    "MKL_CBWR": "AVX2,STRICT",
    "OPENBLAS_CORETYPE": "Haswell",
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
}
"""The variables :func:`apply` sets (module doc)."""

OPT_OUT = "KINBI_NATIVE_MATH"
"""Set to 1: :func:`apply` sets nothing."""

PINNED_MODULES = ("torch", "numpy")
"""Libraries that read the variables when they are imported."""


def apply() -> dict[str, str]:
    """Set every variable of :data:`PORTABLE_MATH_ENV` the environment does not already
    have (nothing with ``KINBI_NATIVE_MATH=1``); returns what it set. Libraries already
    imported in this process keep their kernels (:func:`in_effect` tells); processes
    started afterwards get the pinned ones."""
    if os.environ.get(OPT_OUT, "") not in ("", "0"):
        return {}
    added = {k: v for k, v in PORTABLE_MATH_ENV.items() if k not in os.environ}
    os.environ.update(added)
    return added


def in_effect() -> dict[str, bool]:
    """Per library of :data:`PINNED_MODULES`: whether this process runs its pinned path
    (imported after the variables were set; torch: its ATen capability is AVX2 or lower)."""
    out = {}
    for name in PINNED_MODULES:
        module = sys.modules.get(name)
        if module is None:
            out[name] = bool(_pinned())
        elif name == "torch":
            out[name] = module.backends.cpu.get_cpu_capability() in ("AVX2", "DEFAULT")
        else:  # numpy: no AVX-512 loop enabled
            from numpy._core._multiarray_umath import __cpu_features__

            out[name] = not any(__cpu_features__.get(f)
                                for f in PORTABLE_MATH_ENV["NPY_DISABLE_CPU_FEATURES"].split())
    return out


def _pinned() -> bool:
    return all(os.environ.get(k) for k in PORTABLE_MATH_ENV)
