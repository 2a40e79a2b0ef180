"""Compile and load kinbi's C kernels (plain C, no Python or torch headers) with ctypes.

A kernel is compiled once per source text (its ``.c`` file and the shared headers ``*.h``
beside it, e.g. ``kernels.h``) and compiler command into a shared library under
``$KINBI_NATIVE_CACHE`` (default ``~/.cache/kinbi/native``), named by their hash; later
processes load it directly. The compiler is ``$CC`` or ``cc``; compiling takes about
1.5 s. Kernels use AVX2 and FMA, so they load only on x86-64 CPUs that have both; a kernel
may add AVX-512 functions (``__attribute__((target("avx512f")))``, GCC or clang) that it
calls only where the CPU has AVX-512F (``__builtin_cpu_supports``).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
from pathlib import Path

from kinbi.errors import KinbiError
from kinbi.outputs import atomic_path

FLAGS = ("-O3", "-mavx2", "-mfma", "-fPIC", "-shared", "-pthread", "-fno-math-errno",
         "-fno-trapping-math", "-fassociative-math", "-fno-signed-zeros")
"""Compiler flags: AVX2 + FMA code; float reductions may be reassociated (vectorised), but
no finite-math assumption (NaN and inf keep their meaning)."""

SOURCE_DIR = Path(__file__).parent


class NativeUnavailableError(KinbiError, RuntimeError):
    """A C kernel cannot be used here: no compiler, a CPU without AVX2/FMA, or a failed
    build (the message says which); callers fall back to the torch path."""


def cpu_supported() -> bool:
    """x86-64 Linux with AVX2 and FMA (read from /proc/cpuinfo)."""
    if platform.system() != "Linux" or platform.machine() not in ("x86_64", "AMD64"):
        return False
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    flags = next((line.split(":", 1)[1].split() for line in text.splitlines()
                  if line.startswith("flags")), [])
    return "avx2" in flags and "fma" in flags


def cache_dir() -> Path:
    return Path(os.environ.get("KINBI_NATIVE_CACHE",
                               Path.home() / ".cache" / "kinbi" / "native"))


_LOADED: dict[tuple[str, str, str], ctypes.CDLL] = {}
_FAILED: dict[tuple[str, str, str], NativeUnavailableError] = {}


def load(name: str) -> ctypes.CDLL:
    """The shared library of ``<name>.c`` (beside this module), compiled if needed.

    Both outcomes are remembered per (kernel, compiler, cache directory) for the process: a
    failure is raised again without another build attempt.

    Raises:
        NativeUnavailableError: unsupported CPU, no compiler, or the build failed.
    """
    key = (name, os.environ.get("CC", "cc"), str(cache_dir()))
    if key in _FAILED:
        raise _FAILED[key]
    if key not in _LOADED:
        try:
            _LOADED[key] = _build_and_load(name)
        except NativeUnavailableError as exc:
            _FAILED[key] = exc
            raise
    return _LOADED[key]


def _build_and_load(name: str) -> ctypes.CDLL:
    if not cpu_supported():
        raise NativeUnavailableError(f"{name}: needs an x86-64 Linux CPU with AVX2 and FMA")
    source = SOURCE_DIR / f"{name}.c"
    compiler = os.environ.get("CC", "cc")
    path = shutil.which(compiler)
    if path is None:
        raise NativeUnavailableError(f"{name}: no C compiler ({compiler!r} not on PATH)")
    text = source.read_bytes() + b"".join(h.read_bytes()
                                          for h in sorted(SOURCE_DIR.glob("*.h")))
    key = hashlib.sha256(text + repr((compiler, FLAGS)).encode()).hexdigest()[:16]
    target = cache_dir() / f"{name}-{key}.so"
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        # built into the atomic writer's temporary beside the target, flushed and renamed:
        # concurrent builders never see a partial file, nor a later process a truncated
        # one after a power cut (it would load as a broken library, never rebuilt)
        with atomic_path(target) as tmp:
            result = subprocess.run([path, *FLAGS, str(source), "-o", str(tmp), "-lm"],
                                    capture_output=True, text=True)
            if result.returncode != 0:
                raise NativeUnavailableError(
                    f"{name}: {compiler} failed ({result.returncode}): {result.stderr[-2000:]}")
    try:
        return ctypes.CDLL(str(target))
    except OSError as exc:
        raise NativeUnavailableError(f"{name}: cannot load {target}: {exc}") from exc
