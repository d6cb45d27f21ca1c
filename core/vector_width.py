"""Full-width vectors for the compiled kernels on CPUs with AVX-512.

LLVM tunes Intel's AVX-512 CPUs (Skylake-X onwards) to *prefer* 256-bit vectors
(the ``prefer-256-bit`` tuning, chosen when early AVX-512 parts lowered their clock
under 512-bit code), so the SIMD batch (:mod:`core.lanes`, 8 runs of float64 per
group) compiled to two AVX2 registers per row instead of one AVX-512 register.
:func:`prefer_full_width` turns that tuning off for this process's numba by naming
the host's features with ``-prefer-256-bit`` (numba's ``CPU_FEATURES``), before
numba builds its code generator. Measured in ``make bench`` (docs/engine.md).

Arithmetic is unchanged: the lanes are independent, so a wider register does the same
operations on each run; scalar code is not affected. Opt out with
``REHAB_VECTOR_WIDTH=256``; an explicit ``NUMBA_CPU_FEATURES`` always wins. Nothing
happens if numba already compiled something in this process (its code generator,
and the cache's key, are fixed by then) or on CPUs without AVX-512.
"""

from __future__ import annotations

import os

#: The LLVM tuning that keeps AVX-512 CPUs on 256-bit vectors, switched off.
NO_256_PREFERENCE = "-prefer-256-bit"


def prefer_full_width() -> str | None:
    """Give numba the host's features with 512-bit vectors preferred; returns the feature string, or
    None when nothing was changed (see the module docstring)."""
    if os.environ.get("NUMBA_CPU_FEATURES") or os.environ.get("REHAB_VECTOR_WIDTH", "").strip() == "256":
        return None
    from llvmlite import binding as llvm
    from numba.core import config
    from numba.core.registry import cpu_target

    # numba's config sets its settings (CPU_FEATURES among them) through globals() at import, so its
    # module has no attribute mypy can see: the ignores below are that typing gap.
    if config.CPU_FEATURES is not None or "_toplevel_target_context" in vars(cpu_target):  # type: ignore[attr-defined]
        return None
    host = llvm.get_host_cpu_features()
    if not host.get("avx512f"):
        return None
    config.CPU_FEATURES = f"{host.flatten()},{NO_256_PREFERENCE}"  # type: ignore[attr-defined]
    return config.CPU_FEATURES  # type: ignore[attr-defined]
