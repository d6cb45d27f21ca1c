"""The GPU engine's detection: without a CUDA device it refuses cleanly and the CPU engines run."""

from __future__ import annotations

import numpy as np
import pytest

from core import gpu
from core.control import IDPD
from core.simulate import simulate_batch
from core.trajectory import Sine


def test_without_a_device_the_cuda_engine_refuses_and_auto_runs_on_the_cpu():
    ok, why = gpu.available()
    if ok:
        pytest.skip(f"a CUDA device is visible ({why}); this test covers the machine without one")
    assert why
    ctrls = [IDPD(Kp=156.25 * g * g, Kd=25.0 * g) for g in np.linspace(0.9, 1.1, 8)]
    with pytest.raises(RuntimeError, match="engine 'cuda'"):
        simulate_batch(ctrls, Sine(), 0.05, dt=1e-3, engine="cuda")
    a = simulate_batch(ctrls, Sine(), 0.05, dt=1e-3)  # auto: the SIMD engine
    b = simulate_batch(ctrls, Sine(), 0.05, dt=1e-3, engine="scalar")
    assert np.abs(a.q - b.q).max() <= 1e-12 and np.abs(b.q).max() > 0
