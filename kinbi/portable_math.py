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

They change bits on this very machine too: with ``MKL_CBWR`` set at all (even to ``AUTO``)
MKL runs its reproducible kernels, and the DP and FM rollouts of a tiny checkpoint took
other actions on the AVX2 EPYC (the trained weights were the same). So the pinning is
opt-in: ``KINBI_PORTABLE_MATH=1`` (in the environment of the command, before kinbi is
imported) sets the variables of the table (a variable the user has set is never changed), and
every study step made under it carries ``"math": "portable"`` in its cache key
(:func:`cache_key_part`), so that pinned and unpinned steps never share a key. Without it
nothing changes: the results in docs/results/ were made unpinned. On an AVX-512 machine the
pinned paths give up its wider kernels (training somewhat slower) for the AVX2 machine's
bits; whether an AVX-512 Xeon pinned this way reproduces the EPYC's bits has not been
checked yet. kinbi's C sampler needs no pinning: its AVX2 and AVX-512 kernels give
identical bits (``kinbi/learn/native/actionflow_sampler.c``). MuJoCo and Pinocchio are
compiled without run-time dispatch, so they differ only between builds.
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

OPT_IN = "KINBI_PORTABLE_MATH"
"""Set to 1: :func:`apply` pins the libraries (module doc)."""

PINNED_MODULES = ("torch", "numpy")
"""Libraries that read the variables when they are imported."""


def requested() -> bool:
    """Whether this process runs with ``KINBI_PORTABLE_MATH=1``."""
    return os.environ.get(OPT_IN, "") not in ("", "0")


def apply() -> dict[str, str]:
    """With ``KINBI_PORTABLE_MATH=1``: set every variable of :data:`PORTABLE_MATH_ENV` the
    environment does not already have, and return what it set (otherwise nothing).
    Libraries already imported in this process keep their kernels (:func:`in_effect`
    tells); processes started afterwards get the pinned ones."""
    if not requested():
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


def cache_key_part() -> dict[str, str]:
    """What a study step adds to its cache key: ``{"math": "portable"}`` under
    ``KINBI_PORTABLE_MATH=1``, else nothing (the keys of unpinned steps are those of
    before the option existed)."""
    return {"math": "portable"} if requested() else {}


def _pinned() -> bool:
    return all(os.environ.get(k) for k in PORTABLE_MATH_ENV)
