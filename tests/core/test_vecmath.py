"""core.vecmath against the C library (numpy's exp/sin/cos/tanh call it), in ulp, on millions of points."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from core import vecmath


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _apply(kind, x, out, out2):
    for i in range(x.size):
        if kind == 0:
            out[i] = vecmath.exp(x[i])
        elif kind == 1:
            out[i], out2[i] = vecmath.sincos(x[i])
        else:
            out[i] = vecmath.tanh(x[i])


def _ulp(got, want):
    """Error in units of the last place of ``want`` (at least the smallest normal's spacing)."""
    return np.max(np.abs(got - want) / np.spacing(np.maximum(np.abs(want), np.finfo(float).tiny)))


@pytest.mark.parametrize("lo, hi", [(-700.0, 700.0), (-5.0, 5.0), (-1e-3, 1e-3), (-40.0, 0.0)])
def test_exp_within_one_ulp(lo, hi):
    x = np.random.default_rng(0).uniform(lo, hi, 1_000_000)
    out = np.empty_like(x)
    _apply(0, x, out, out)
    assert _ulp(out, np.exp(x)) <= 1.0


def test_exp_edges():
    x = np.array([-800.0, -708.0, 0.0, 709.7, 709.9, np.inf, -np.inf, np.nan])
    out = np.empty_like(x)
    _apply(0, x, out, out)
    assert out[0] == 0.0 and out[2] == 1.0 and out[4] == np.inf and out[5] == np.inf and out[6] == 0.0
    assert math.isnan(out[7])
    assert out[1] == pytest.approx(math.exp(-708.0), rel=1e-15) and out[3] == pytest.approx(math.exp(709.7), rel=1e-15)


@pytest.mark.parametrize("lo, hi", [(-10.0, 10.0), (-1e-4, 1e-4), (-1e5, 1e5)])
def test_sincos_within_two_ulp_of_one(lo, hi):
    """Absolute error <= 2 ulp of 1 (2.2e-16) for |x| up to 1e5 rad (exact Cody-Waite reduction)."""
    x = np.random.default_rng(1).uniform(lo, hi, 1_000_000)
    s, c = np.empty_like(x), np.empty_like(x)
    _apply(1, x, s, c)
    assert np.abs(s - np.sin(x)).max() <= 2.3e-16 and np.abs(c - np.cos(x)).max() <= 2.3e-16
    small = np.abs(x) < 0.5
    assert _ulp(s[small], np.sin(x[small])) <= 2.0


@pytest.mark.parametrize("lo, hi", [(-0.7, 0.7), (-30.0, 30.0), (-1e-6, 1e-6)])
def test_tanh_within_two_ulp(lo, hi):
    x = np.random.default_rng(2).uniform(lo, hi, 1_000_000)
    out = np.empty_like(x)
    _apply(2, x, out, out)
    assert _ulp(out, np.tanh(x)) <= 2.0
