"""The fast fuzzy law (issue 17: five memberships from one exp, two per joint) against the law it replaced.

``data/fuzzy_law_c6186a7.npz`` holds what the direct law of commit c6186a7 (one exp per Gaussian, a
division per rule) computed: torque and dtheta at 24 random states (half of them at |qd| up to 24 rad/s,
far beyond the outermost centre) and consequents (about a fifth beyond +-theta_max, so the projection
acts), for both approximators with and without feed-forward; and 2 s of the hip-knee-ankle sine,
continuous and sampled. The fast law must reproduce it to 1e-12.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.control import AdaptiveFuzzy
from core.params import LegParams
from core.simulate import simulate
from core.trajectory import Sine

BEFORE = np.load(Path(__file__).parent / "data" / "fuzzy_law_c6186a7.npz")
ODD = LegParams(masses=[4.0, 2.5, 0.4], lengths=[0.45, 0.5, 0.3], com=[0.2, 0.25, 0.12])


@pytest.mark.parametrize("feedforward", [False, True], ids=["noff", "ff"])
@pytest.mark.parametrize("approximator", ["joint", "coupled"])
def test_torque_and_adaptation_equal_the_direct_law(feedforward, approximator):
    key = f"{'ff' if feedforward else 'noff'}_{approximator}"
    c = AdaptiveFuzzy(feedforward=feedforward, approximator=approximator, model=ODD)
    for k, state in enumerate(BEFORE["states"]):
        c.theta = BEFORE[key + "_theta"][k]
        tau, dth = c.torque_and_adaptation(*np.split(state, 5))
        np.testing.assert_allclose(tau, BEFORE[key + "_tau"][k], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            dth, BEFORE[key + "_dth"][k], rtol=1e-12, atol=1e-12 * np.abs(BEFORE[key + "_dth"][k]).max()
        )


@pytest.mark.parametrize("approximator", ["joint", "coupled"])
@pytest.mark.parametrize("rate", [None, 1000.0], ids=["continuous", "sampled"])
def test_simulation_equals_the_direct_law(approximator, rate):
    ref = Sine(amplitude=(0.5, -0.4, 0.2), omega=(1.0, 1.0, 1.0), offset=(0.0, -0.2, 0.1))
    r = simulate(
        AdaptiveFuzzy(approximator=approximator, feedforward=approximator == "coupled"),
        ref,
        2.0,
        control_rate=rate,
        record_every=20,
    )
    key = f"sim_{approximator}_{'cont' if rate is None else 'sampled'}"
    assert np.abs(r.q - BEFORE[key + "_q"]).max() <= 1e-12
    np.testing.assert_allclose(r.theta[-1], BEFORE[key + "_theta_end"], rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("qd", [60.0, 400.0, 1e6], ids=["60", "past-the-clamp", "1e6"])
def test_far_from_every_centre_the_law_stays_finite(qd):
    """At qd = 60 rad/s every velocity Gaussian of the direct form is exp(-0.5 * 58^2) = 0 in double
    precision, and its rule weights were 0 / 0. As ratios to the middle set, the outermost set fires
    alone: xi = 1 on the rules of the last velocity set, weighted by the q memberships. So it does past
    the exponent's clamp (+-150, core.kernels.memberships: 400 and 1e6 rad/s)."""
    c = AdaptiveFuzzy()
    c.theta = np.zeros(75)
    c.theta[4:25:5] = 1.0  # consequent 1 on every rule of the last velocity set (b = 4) of the hip
    z = np.zeros(3)
    tau, dth = c.torque_and_adaptation(np.array([0.2, 0.0, 0.0]), np.array([qd, 0.0, 0.0]), z, z, z)
    assert np.all(np.isfinite(tau)) and np.all(np.isfinite(dth))
    s = (0.0 - qd) + c.Lambda[0] * (0.0 - 0.2)  # s = de + Lambda e
    expected = 1.0 + c.K_D[0] * s + c.W[0] * np.tanh(s / c.phi[0])  # F^ = sum over a of xi_a4 = 1
    assert tau[0] == pytest.approx(expected, rel=1e-12)
