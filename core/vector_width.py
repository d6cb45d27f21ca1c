"""Full-width vectors for the compiled kernels on CPUs with AVX-512.

LLVM tunes Intel's AVX-512 CPUs (Skylake-X onwards) to *prefer* 256-bit vectors
(the ``prefer-256-bit`` tuning, chosen when early AVX-512 parts lowered their clock
under 512-bit code), so the SIMD batch (:mod:`core.lanes`, 8 runs of float64 per
group) compiled to two AVX2 registers per row instead of one AVX-512 register.
:func:`prefer_full_width` turns that tuning off for this process's numba by naming
the host's features with ``-prefer-256-bit`` (numba's ``CPU_FEATURES``), before
numba builds its code generator. Measured in ``make bench`` (docs/engine.md).

LLVM does not give AMD's AVX-512 CPUs that tuning (seen on Zen 5, ``znver5``: 512-bit
registers in numba's default code), so there the widening changes nothing.

Arithmetic is unchanged: the lanes are independent, so a wider register does the same
operations on each run; scalar code is not affected. ``REHAB_VECTOR_WIDTH=256`` keeps
256-bit vectors on every AVX-512 host, by naming ``+prefer-256-bit`` (on Intel that is
LLVM's own choice; on AMD it is not, so leaving the features alone would not do it).
An explicit ``NUMBA_CPU_FEATURES`` always wins. Nothing happens if numba already
compiled something in this process (its code generator, and the cache's key, are
fixed by then) or on CPUs without AVX-512.
"""

from __future__ import annotations

import os

#: The LLVM tuning that keeps AVX-512 CPUs on 256-bit vectors, switched off ...
NO_256_PREFERENCE = "-prefer-256-bit"
#: ... and switched on (``REHAB_VECTOR_WIDTH=256``).
PREFER_256 = "+prefer-256-bit"


def prefer_full_width() -> str | None:
    """Give numba the host's features with 512-bit vectors preferred (256-bit with
    ``REHAB_VECTOR_WIDTH=256``); returns the feature string, or None when nothing was changed (see the
    module docstring)."""
    if os.environ.get("NUMBA_CPU_FEATURES"):
        return None
    from llvmlite import binding as llvm
    from numba.core import config
    from numba.core.registry import cpu_target

    # numba's config sets its attributes from the environment at import (mypy cannot see them)
    if getattr(config, "CPU_FEATURES", None) is not None or "_toplevel_target_context" in vars(cpu_target):
        return None
    host = llvm.get_host_cpu_features()
    if not host.get("avx512f"):
        return None
    narrow = os.environ.get("REHAB_VECTOR_WIDTH", "").strip() == "256"
    features = f"{host.flatten()},{PREFER_256 if narrow else NO_256_PREFERENCE}"
    setattr(config, "CPU_FEATURES", features)
    return features
