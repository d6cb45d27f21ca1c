"""core.comparison: fair comparisons (same plant, reference, noise), rejected controllers not run,
sweeps == single runs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import core.comparison as comparison
from core.comparison import CONTROLLER_NAMES, DIVERGENCE_ERROR, compare, diverged, sweep_gains
from core.exercises import exercise
from core.metrics import evaluate
from core.scenarios import scenario
from core.simulate import simulate
from core.stability import check_stability


@pytest.fixture
def spy(monkeypatch):
    """Record every simulate() call compare() makes (and still run it)."""
    calls = []
    real = comparison.simulate

    def wrapper(controller, reference, duration, **kw):
        calls.append({"controller": controller, "reference": reference, "duration": duration, **kw})
        return real(controller, reference, duration, **kw)

    monkeypatch.setattr(comparison, "simulate", wrapper)
    return calls


# ------------------------------------------------------------------ same conditions for all


@pytest.mark.parametrize("sc_name", ["realistic", "disturbance"])
def test_all_controllers_see_same_plant_reference_and_noise(spy, sc_name):
    sc = scenario(sc_name)
    ex = exercise("sine")
    T = 2.5 if sc_name == "disturbance" else 1.0  # the first disturbance pulse is at 2 s
    cmp = compare(ex, sc, duration=T, seed=3)
    assert list(cmp.entries) == list(CONTROLLER_NAMES)
    # The paper's CGPD is refused on the motor-driven plant at 1 kHz (core/scenarios.py) and not run.
    refused = {"cgpd"} if sc_name == "realistic" else set()
    assert {n for n, e in cmp.entries.items() if not e.stability.stable} == refused
    assert all(cmp.entries[n].result is None for n in refused)
    assert len(spy) == 3 - len(refused)
    assert {type(c["controller"]).__name__ for c in spy} == {"CGPD", "IDPD", "AdaptiveFuzzy"} - (
        {"CGPD"} if refused else set()
    )
    for call in spy:
        assert call["plant"] is sc.plant
        assert call["reference"] is ex.reference
        assert call["duration"] == T
        assert call["seed"] == 3
        assert call["dt"] == sc.dt and call["control_rate"] == sc.control_rate
        np.testing.assert_array_equal(call["q0"], ex.q0)
        assert call["controller"].model == sc.nominal  # each holds the scenario's nominal model
    rows = [e for e in cmp.entries.values() if e.result is not None]
    for e in rows[1:]:
        np.testing.assert_array_equal(e.result.t, rows[0].result.t)
        np.testing.assert_array_equal(e.result.q_ref, rows[0].result.q_ref)
    # Each run equals a plain simulate() with the scenario's plant and the same seed, bit for bit.
    for name, e in cmp.entries.items():
        if name in refused:
            continue
        alone = simulate(
            sc.controller(name),
            ex.reference,
            T,
            plant=sc.plant,
            dt=sc.dt,
            control_rate=sc.control_rate,
            q0=ex.q0,
            seed=3,
            record_every=4,
        )
        for field in ("t", "q", "qd", "tau", "q_ref"):
            np.testing.assert_array_equal(getattr(e.result, field), getattr(alone, field))
        assert e.metrics is not None and not e.diverged
        np.testing.assert_array_equal(e.metrics.ise, evaluate(alone).ise)


def test_noise_seed_matters_on_a_noisy_scenario():
    """The shared seed is really the encoder noise: another seed changes the (noisy) run, not the ideal one."""
    ex = exercise("sine")
    a = compare(ex, scenario("realistic"), duration=0.5, seed=0, controllers=("idpd",))
    b = compare(ex, scenario("realistic"), duration=0.5, seed=1, controllers=("idpd",))
    assert not np.array_equal(a.entries["idpd"].result.q, b.entries["idpd"].result.q)
    c = compare(ex, scenario("ideal"), duration=0.5, seed=0, controllers=("idpd",))
    d = compare(ex, scenario("ideal"), duration=0.5, seed=1, controllers=("idpd",))
    np.testing.assert_array_equal(c.entries["idpd"].result.q, d.entries["idpd"].result.q)


def test_disturbance_reaches_every_controller():
    """The hip pulse at 2 s (20 N m, 0.2 s) shows in every controller's hip error, compared with the ideal scenario."""
    ex = exercise("step")
    dist = compare(ex, scenario("disturbance"), duration=3.0)
    ideal = compare(ex, scenario("ideal"), duration=3.0)
    for name in CONTROLLER_NAMES:
        rd, ri = dist.entries[name].result, ideal.entries[name].result
        before = rd.t < 2.0
        np.testing.assert_array_equal(rd.q[before], ri.q[before])
        window = (rd.t >= 2.0) & (rd.t < 2.5)
        assert np.abs(rd.q[window, 0] - ri.q[window, 0]).max() > 1e-3, name


# ------------------------------------------------------------------ rejected controllers


def test_unstable_controller_is_reported_and_not_run(spy):
    """At dt = 1 ms the paper's CGPD is rejected; IDPD and the fuzzy controller still run."""
    sc = replace(scenario("ideal"), dt=1e-3)
    cmp = compare(exercise("step"), sc, duration=1.0)
    cg = cmp.entries["cgpd"]
    assert not cg.stability.stable
    assert "dt = 1 ms" in cg.stability.message
    assert cg.result is None and cg.metrics is None and cg.diverged
    assert [type(c["controller"]).__name__ for c in spy] == ["IDPD", "AdaptiveFuzzy"]
    for name in ("idpd", "fuzzy"):
        e = cmp.entries[name]
        assert e.stability.stable and e.result is not None and e.metrics is not None and not e.diverged


def test_unstable_gains_rejected_through_gains_argument(spy):
    cmp = compare(
        exercise("step"), scenario("ideal"), duration=0.5, gains={"cgpd": {"Kd": 120.0}}, controllers=("cgpd", "idpd")
    )
    assert not cmp.entries["cgpd"].stability.stable and cmp.entries["cgpd"].result is None
    assert cmp.entries["idpd"].metrics is not None
    assert len(spy) == 1
    # The gains really reach the controller that is checked.
    ok = compare(exercise("step"), scenario("ideal"), duration=0.5, gains={"cgpd": {"Kd": 20.0}}, controllers=("cgpd",))
    assert ok.entries["cgpd"].stability.stable
    m20 = ok.entries["cgpd"].metrics
    m50 = compare(exercise("step"), scenario("ideal"), duration=0.5, controllers=("cgpd",)).entries["cgpd"].metrics
    assert m20.overshoot[0] > m50.overshoot[0] + 10.0


def test_compare_rejects_bad_duration():
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="^duration:"):
            compare(exercise("step"), scenario("ideal"), duration=bad)


# ------------------------------------------------------------------ diverged()


def test_diverged_definition():
    ex = exercise("step")
    ok = simulate(scenario("ideal").controller("idpd"), ex.reference, 0.2)
    assert not diverged(ok)
    far = replace(ok, q=ok.q.copy())
    far.q[-1, 1] = ok.q_ref[-1, 1] - 1.01 * DIVERGENCE_ERROR
    assert diverged(far)
    nan = replace(ok, q=ok.q.copy())
    nan.q[5, 2] = np.nan
    assert diverged(nan)
    # A simulation that blows up trips the non-finite guard and counts as diverged.
    blown = simulate(scenario("ideal").controller("cgpd"), ex.reference, 1.0, dt=1e-3, check=False)
    assert blown.trip is not None and blown.trip.cause == "non_finite"
    assert diverged(blown)


# ------------------------------------------------------------------ sweeps


def _single(sc, name, p, d, ex, T):
    c = sc.controller(name, {"Kp": p, "Kd": d})
    return simulate(
        c, ex.reference, T, plant=sc.plant, dt=sc.dt, control_rate=sc.control_rate, q0=ex.q0, record_every=4
    )


@pytest.mark.parametrize(
    "controller, sc_name, kp, kd, cells",
    [
        ("cgpd", "ideal", [100.0, 300.0, 500.0], [10.0, 40.0], [(0, 1), (2, 0), (1, 1)]),
        ("idpd", "realistic", [100.0, 250.0], [15.0, 30.0, 45.0], [(0, 2), (1, 0)]),
    ],
)
def test_sweep_cells_equal_single_runs(controller, sc_name, kp, kd, cells):
    """A non-square grid (so a transposed or mis-reshaped grid fails), bit-identical to single simulate() runs."""
    sc, ex, T = scenario(sc_name), exercise("step"), 0.8
    sw = sweep_gains(controller, np.array(kp), np.array(kd), ex, sc, duration=T)
    assert sw.ise.shape == (len(kp), len(kd), 3) and sw.unstable.shape == (len(kp), len(kd))
    np.testing.assert_array_equal(sw.kp, kp)
    np.testing.assert_array_equal(sw.kd, kd)
    for i, k in cells:
        res = _single(sc, controller, kp[i], kd[k], ex, T)
        m = evaluate(res)
        np.testing.assert_array_equal(sw.ise[i, k], m.ise)
        np.testing.assert_array_equal(sw.overshoot[i, k], m.overshoot)
        np.testing.assert_array_equal(sw.settling_time[i, k], m.settling_time)
    # The cells differ from each other (the gains really vary across the grid).
    assert len({float(sw.ise[i, k, 0]) for i, k in cells}) == len(cells)


def test_sweep_marks_unstable_cells_like_the_check_and_simulation():
    sc, ex = scenario("ideal"), exercise("step")
    kp, kd = np.array([200.0, 450.0]), np.array([20.0, 50.0, 80.0])
    sw = sweep_gains("cgpd", kp, kd, ex, sc, duration=0.5)
    for i, p in enumerate(kp):
        for k, d in enumerate(kd):
            c = sc.controller("cgpd", {"Kp": p, "Kd": d})
            expect = not check_stability(
                c, sc.plant, dt=sc.dt, control_rate=sc.control_rate, poses=[ex.q0, ex.reference(0.0)[0]]
            ).stable
            assert sw.unstable[i, k] == expect
    np.testing.assert_array_equal(sw.unstable[:, 2], [True, True])  # Kd = 80 at 0.25 ms
    np.testing.assert_array_equal(sw.unstable[:, :2], np.zeros((2, 2), dtype=bool))
    np.testing.assert_array_equal(sw.diverged, sw.unstable)
    assert np.all(np.isnan(sw.ise[:, 2])) and np.all(np.isfinite(sw.ise[:, :2]))


def test_sweep_needs_a_pd_controller():
    with pytest.raises(ValueError, match="^controller:"):
        sweep_gains(
            "fuzzy", np.array([1.0, 2.0]), np.array([1.0, 2.0]), exercise("step"), scenario("ideal"), duration=0.1
        )
