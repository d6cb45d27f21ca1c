"""The SIMD batch (core.lanes) against the bit-exact scalar path, on every law, plant part and control mode.

Each case runs the same rows through ``engine="simd"`` and ``engine="scalar"`` (the single run's
own compiled loop, itself bit-identical to simulate()). They must agree to 1e-12 rad over seconds
of motion, with the same record counts and the same trips; they need not agree bit for bit (vector
exp/sin/cos, docs/engine.md).
"""

from __future__ import annotations

import numpy as np
import pytest

from core.control import CGPD, AdaptiveFuzzy
from core.exercises import exercise
from core.params import FrictionParams, LegParams, LuGre
from core.plant import Plant, TorquePulse
from core.scenarios import scenario
from core.simulate import Limits, simulate, simulate_batch
from core.trajectory import Sine

REF = Sine(amplitude=(0.5, -0.4, 0.2), omega=(1.0, 1.0, 1.0), offset=(0.0, -0.2, 0.1))


def _both(ctrls, reference, duration, **kw):
    simd = simulate_batch(ctrls, reference, duration, engine="simd", **kw)
    scalar = simulate_batch(ctrls, reference, duration, engine="scalar", **kw)
    return simd, scalar


def _agree(simd, scalar, tol=1e-12):
    assert np.array_equal(simd.counts, scalar.counts)
    for a, b in zip(simd.results, scalar.results):
        assert (a.trip is None) == (b.trip is None)
        if a.trip is not None:
            assert (a.trip.cause, a.trip.joint, a.trip.t) == (b.trip.cause, b.trip.joint, b.trip.t)
        assert np.abs(a.q - b.q).max() <= tol
        assert np.abs(a.qd - b.qd).max() <= 1e3 * tol
        np.testing.assert_array_equal(a.q_ref, b.q_ref)
        assert a.theta.shape == b.theta.shape and a.bristle.shape == b.bristle.shape


def test_cgpd_ideal_continuous_with_a_partial_last_group():
    """11 rows: one full group of 8 and one padded with copies; the padding never shows."""
    rng = np.random.default_rng(1)
    ctrls = [CGPD(Kp=450.0 * f, Kd=50.0 * f) for f in rng.uniform(0.8, 1.1, 11)]
    plants = [Plant(body=LegParams().scaled(s)) for s in rng.uniform(0.8, 1.3, (11, 3))]
    simd, scalar = _both(ctrls, REF, 3.0, plants=plants)
    _agree(simd, scalar)
    assert len(simd.results) == 11
    # A row is the single run (bit-exact path) to the same tolerance.
    one = simulate(ctrls[10], REF, 3.0, plant=plants[10])
    assert np.abs(simd.results[10].q - one.q).max() <= 1e-12


def test_idpd_realistic_plant_sampled_with_encoder_noise():
    """Motors (current loop, voltage and current limits), Stribeck friction, a quantised noisy
    encoder and 1 kHz sampled control: the lanes' exp/tanh (friction) and floor (encoder) included."""
    sc = scenario("realistic")
    rng = np.random.default_rng(2)
    ctrls = [sc.controller("idpd", {"Kp": 156.25 * f * f, "Kd": 25.0 * f}) for f in rng.uniform(0.8, 1.2, 9)]
    simd, scalar = _both(ctrls, REF, 2.0, plants=sc.plant, dt=sc.dt, control_rate=sc.control_rate, seed=3)
    _agree(simd, scalar)
    for a, b in zip(simd.results, scalar.results):
        assert np.abs(a.tau_joint - b.tau_joint).max() <= 1e-8
        assert np.abs(a.voltage).max() > 0  # the drive is modelled


@pytest.mark.parametrize("approximator", ["joint", "coupled"])
def test_fuzzy_on_the_patient_scenario_sampled(approximator):
    """The adaptive law (its consequents theta included) with feed-forward, spasticity and friction."""
    sc = scenario("patient")
    ex = exercise("gait")
    ctrls = [
        AdaptiveFuzzy(
            feedforward=approximator == "coupled",
            approximator=approximator,
            model=sc.nominal,
            gamma=(4000.0 * f, 2000.0, 80.0),
        )
        for f in (1.0, 0.7, 0.5, 1.1, 0.9, 0.8, 0.6, 1.2, 0.95)
    ]
    simd, scalar = _both(ctrls, ex.reference, 2.0, plants=sc.plant, dt=sc.dt, control_rate=sc.control_rate, q0=ex.q0)
    _agree(simd, scalar)
    for a, b in zip(simd.results, scalar.results):
        assert np.abs(a.theta - b.theta).max() <= 1e-9 * max(1.0, np.abs(b.theta).max())
        assert np.abs(b.theta[-1]).max() > 0.1  # it adapted


def test_fuzzy_continuous_ideal():
    ctrls = [AdaptiveFuzzy(gamma=(4000.0 * f, 2000.0, 80.0)) for f in np.linspace(0.5, 1.2, 8)]
    simd, scalar = _both(ctrls, REF, 2.0)
    _agree(simd, scalar)


def test_lugre_stiction_disturbance_and_trips_at_different_steps():
    """Bristle states, an external pulse, and limits that stop some rows early: a stopped lane
    stays where it tripped while the others go on."""
    plant = Plant(friction=FrictionParams(), stiction=LuGre(), disturbances=(TorquePulse(1, 15.0, 0.5, 0.3),))
    kp = np.linspace(300.0, 600.0, 10)
    ctrls = [CGPD(Kp=k, Kd=50.0) for k in kp]
    lim = Limits(e_max=(np.inf, 0.055, np.inf))
    simd, scalar = _both(ctrls, REF, 2.0, plants=plant, limits=lim, q0=(0.0, -0.2, 0.1))
    _agree(simd, scalar)
    trips = [r.trip for r in scalar.results]
    assert any(t is not None for t in trips) and any(t is None for t in trips)
    assert len({t.t for t in trips if t is not None}) > 1
    for a, b in zip(simd.results, scalar.results):
        assert np.abs(a.bristle - b.bristle).max() <= 1e-12


def test_engine_is_validated_and_auto_picks_by_law_and_size(monkeypatch):
    with pytest.raises(ValueError, match="^engine:"):
        simulate_batch([CGPD()], REF, 0.01, engine="fast")
    from core import simulate as sim

    used = []
    for name in ("simd", "scalar"):
        real = sim._BATCH_ENGINES[name]
        monkeypatch.setitem(sim._BATCH_ENGINES, name, lambda real=real, name=name: used.append(name) or real())
    simulate_batch([CGPD()] * 8, REF, 0.01)
    simulate_batch([CGPD()] * 7, REF, 0.01)
    simulate_batch([AdaptiveFuzzy()] * 8, REF, 0.01)
    assert used == ["simd", "scalar", "scalar"]
