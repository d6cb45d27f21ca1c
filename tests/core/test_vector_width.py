"""core.vector_width: 512-bit vectors in the compiled kernels on AVX-512 hosts, and the opt-out.

Each case is a fresh interpreter (numba's code generator is fixed once built) that imports core,
compiles a loop LLVM vectorises and reports the widest registers in its machine code.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from llvmlite import binding as llvm

ROOT = Path(__file__).resolve().parents[2]
AVX512 = bool(llvm.get_host_cpu_features().get("avx512f"))

PROBE = """
import json, numpy as np
import core
from numba import njit
from numba.core import config

@njit(cache=False)
def axpy(a, x, y):
    for i in range(x.shape[0]):
        y[i] += a * x[i]

x = np.ones(64); axpy(2.0, x, x.copy())
asm = next(iter(axpy.inspect_asm().values()))
print(json.dumps({"features": config.CPU_FEATURES, "zmm": asm.count("zmm"), "ymm": asm.count("ymm")}))
"""


def probe(**env: str) -> dict:
    full = {k: v for k, v in os.environ.items() if k not in ("REHAB_VECTOR_WIDTH", "NUMBA_CPU_FEATURES")}
    full.update(env, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", PROBE], env=full, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not AVX512, reason="the host has no AVX-512: nothing to widen")
def test_avx512_hosts_get_512_bit_vectors_unless_opted_out():
    wide = probe()
    assert wide["features"].endswith(",-prefer-256-bit") and wide["zmm"] > 0, wide
    # the opt-out names the 256-bit preference: LLVM's own tuning has it on Intel's AVX-512 parts, not on
    # AMD's (Zen 5 gets 512-bit registers by default), so leaving the features alone would not narrow them
    narrow = probe(REHAB_VECTOR_WIDTH="256")
    assert narrow["features"].endswith(",+prefer-256-bit") and narrow["zmm"] == 0 and narrow["ymm"] > 0, narrow


def test_an_explicit_numba_setting_wins():
    # a setting that asks for 256-bit vectors, whatever LLVM's tuning of this CPU: neither the widening nor
    # the opt-out touches it
    mine = llvm.get_host_cpu_features().flatten() + ",+prefer-256-bit"
    for extra in ({}, {"REHAB_VECTOR_WIDTH": "256"}):
        got = probe(NUMBA_CPU_FEATURES=mine, **extra)
        assert got["features"] == mine
        assert got["zmm"] == 0, got
