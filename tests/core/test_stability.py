"""core.stability: the linearised discrete closed loop, checked against what simulation does."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from core.comparison import diverged
from core.control import CGPD, IDPD, AdaptiveFuzzy
from core.scenarios import scenario
from core.simulate import simulate
from core.stability import MAX_GROWTH_RATE, StabilityReport, UnstableConfiguration, assert_stable, check_stability
from core.trajectory import Step

STEP = Step([1.0, 0.0, 0.0])


def run(c, dt, rate, T=1.0, plant=None, record_every=10):
    """Simulate without simulate()'s own check: these tests compare the check with what the run does."""
    return simulate(c, STEP, T, plant=plant, dt=dt, control_rate=rate, record_every=record_every, check=False)


# ------------------------------------------------------------------ the paper's CGPD gains


def test_rejects_paper_cgpd_at_1ms_continuous():
    r = check_stability(CGPD(), dt=1e-3)
    assert isinstance(r, StabilityReport)
    assert not r.stable and not bool(r)
    assert r.spectral_radius > 1.0
    assert r.growth_rate > MAX_GROWTH_RATE
    assert r.mode == "continuous"
    assert "dt = 1 ms" in r.message and "CGPD" in r.message


def test_rejects_paper_cgpd_sampled_at_1khz_on_ideal_plant():
    r = check_stability(CGPD(), dt=2.5e-4, control_rate=1000.0)
    assert not r.stable
    assert r.spectral_radius > 1.0
    assert "1000 Hz" in r.message and r.mode == "sampled at 1000 Hz"


def test_refusal_advises_what_helps_that_law():
    """The sampled-mode message names the remedy that works for the law it refuses. The fuzzy
    controller on the patient plant (hip ROM, 1 kHz) is refused with its hand-chosen gains (the
    defaults before they were tuned, core.tuning.START); halving gamma or Lambda passes, halving
    K_D (the PD laws' remedy) makes it worse. The tuned defaults are accepted."""
    from core.exercises import exercise
    from core.tuning import START

    sc, ref = scenario("patient"), exercise("hip-rom").reference

    def check(**gains):
        return check_stability(
            sc.controller("fuzzy", {**START, **gains}), sc.plant, dt=sc.dt, control_rate=sc.control_rate, reference=ref
        )

    assert check_stability(
        sc.controller("fuzzy"), sc.plant, dt=sc.dt, control_rate=sc.control_rate, reference=ref
    ).stable
    refused = check()
    assert not refused.stable
    assert "gamma" in refused.message and "Kd in particular" not in refused.message
    assert f"growth {refused.growth_rate:.3g}/s" in refused.message
    assert check(gamma=(1000.0, 500.0, 20.0)).stable
    assert check(Lambda=4.0).stable
    assert check(K_D=(10.0, 5.0, 1.0)).growth_rate > refused.growth_rate
    pd = check_stability(CGPD(), dt=2.5e-4, control_rate=1000.0)
    assert "Kd in particular" in pd.message and "gamma" not in pd.message


def test_accepts_paper_cgpd_at_quarter_ms_continuous():
    r = check_stability(CGPD(), dt=2.5e-4)
    assert r.stable and bool(r)
    assert r.spectral_radius <= 1.0
    assert r.message.startswith("stable")


def test_realistic_scenario_refuses_only_the_too_stiff_ankle():
    """Not blanket-conservative: on the motor-driven plant at 1 kHz the check refuses the paper's CGPD
    (ankle Kd = 50) but accepts the same gains with the ankle's Kd lowered to 10 — which the ideal plant,
    lacking the rotor inertia, still refuses at that rate (the plant is what differs)."""
    sc = scenario("realistic")
    assert sc.control_rate == 1000.0
    assert not check_stability(sc.controller("cgpd"), sc.plant, dt=sc.dt, control_rate=sc.control_rate).stable
    soft = {"Kp": 450.0, "Kd": [50.0, 50.0, 10.0]}
    r = check_stability(sc.controller("cgpd", soft), sc.plant, dt=sc.dt, control_rate=sc.control_rate)
    assert r.stable, r.message
    assert not check_stability(CGPD(**soft), dt=sc.dt, control_rate=sc.control_rate).stable


#: The one default combination the check refuses, for a physical reason (core/scenarios.py): the paper's
#: ankle Kd = 50 sampled at 1 kHz on the motor-driven ankle (Kd T / I ~ 2.8 > 2).
REFUSED_DEFAULTS = {("cgpd", "realistic")}


@pytest.mark.parametrize("sc_name", ["ideal", "realistic", "patient", "mismatch", "disturbance"])
@pytest.mark.parametrize("name", ["cgpd", "idpd", "fuzzy"])
def test_default_controllers_accepted_and_physical_on_every_scenario(request, name, sc_name):
    """docs/design.md: the defaults must be ones at which the default controllers are stable. Accepted by the check
    *and* well-behaved in simulation: no joint faster than 20 rad/s after 2 s of the paper's hip step."""
    sc = scenario(sc_name)
    c = sc.controller(name)
    r = check_stability(c, sc.plant, dt=sc.dt, control_rate=sc.control_rate, reference=STEP)
    res = simulate(c, STEP, 3.0, plant=sc.plant, dt=sc.dt, control_rate=sc.control_rate, record_every=4, check=False)
    late = res.t > 2.0
    if (name, sc_name) in REFUSED_DEFAULTS:
        # Refused, and rightly: the settled leg keeps chattering at the ankle with the drive at its voltage limit.
        assert not r.stable and "1000 Hz" in r.message
        assert np.abs(res.qd[late, 2]).max() > 1.0
        assert np.abs(res.voltage[late, 2]).max() == pytest.approx(sc.plant.motor.v_max[2])
        return
    physical = not diverged(res) and np.abs(res.qd[late]).max() < 20.0
    assert r.stable, f"{name} on {sc_name}: {r.message}"
    assert physical, f"{name} on {sc_name}: accepted but max |qd| = {np.abs(res.qd[res.t > 2.0]).max(axis=0)} rad/s"


def test_patient_plant_without_friction_rejects_paper_cgpd_at_1khz():
    """Without the friction's linearised damping the paper's gains (Kd = 50 at the ankle; the scenario's own
    CGPD has 10) are unstable even at rest: the same mode the at-speed points find with friction."""
    sc = scenario("patient")
    assert sc.plant.motor is None
    r = check_stability(
        CGPD(model=sc.nominal), replace(sc.plant, friction=None), dt=sc.dt, control_rate=sc.control_rate, reference=STEP
    )
    assert not r.stable and "1000 Hz" in r.message


# ------------------------------------------------------------------ verdict vs simulation

CONTINUOUS_GRID = [(kd, dt) for kd in (10.0, 30.0, 50.0, 80.0, 120.0) for dt in (2.5e-4, 5e-4, 1e-3)]
SAMPLED_GRID = [(kd, rate) for kd in (10.0, 30.0, 50.0, 80.0) for rate in (1000.0,)] + [
    (kd, rate) for kd in (10.0, 50.0, 80.0) for rate in (2000.0,)
]


def test_verdict_agrees_with_simulation_continuous_grid():
    verdicts = []
    for kd, dt in CONTINUOUS_GRID:
        c = CGPD(Kd=kd)
        stable = check_stability(c, dt=dt, reference=STEP).stable
        res = run(c, dt, None)
        assert stable == (not diverged(res)), (
            f"Kd={kd}, dt={dt}: check says stable={stable}, simulation diverged={diverged(res)}"
        )
        if stable:
            assert np.abs(res.error[-1]).max() < 0.05  # accepted ones settle (Kd = 10 is lightly damped)
        verdicts.append(stable)
    assert any(verdicts) and not all(verdicts)


def test_verdict_agrees_with_simulation_sampled_grid():
    verdicts = []
    for kd, rate in SAMPLED_GRID:
        c = CGPD(Kd=kd)
        stable = check_stability(c, dt=2.5e-4, control_rate=rate, reference=STEP).stable
        res = run(c, 2.5e-4, rate)
        assert stable == (not diverged(res)), (
            f"Kd={kd}, {rate} Hz: check says stable={stable}, simulation diverged={diverged(res)}"
        )
        if stable:
            assert np.abs(res.error[-1]).max() < 0.05
        verdicts.append(stable)
    assert any(verdicts) and not all(verdicts)


@pytest.mark.parametrize("kd, rate", [(30.0, 2000.0), (50.0, 4000.0)])
def test_rejected_near_the_boundary_never_settles(kd, rate):
    """Just past the boundary the linear instability saturates into a bounded ankle oscillation of hundreds of
    rad/s: diverged() (error > 2 pi) does not flag it, but the check's rejection is right — it never settles."""
    c = CGPD(Kd=kd)
    r = check_stability(c, dt=2.5e-4, control_rate=rate, reference=STEP)
    assert not r.stable and 1.0 < r.spectral_radius < 1.2
    res = run(c, 2.5e-4, rate, T=2.0, record_every=1)
    late = res.t > 1.5
    assert np.abs(res.qd[late, 2]).max() > 100.0
    assert np.abs(res.error[late]).max() > 0.1
    # whereas the accepted neighbour settles
    ok = CGPD(Kd=10.0)
    assert check_stability(ok, dt=2.5e-4, control_rate=rate, reference=STEP).stable
    res_ok = run(ok, 2.5e-4, rate, T=2.0, record_every=1)
    assert np.abs(res_ok.qd[res_ok.t > 1.5]).max() < 1.0


def test_realistic_scenario_high_kd_rejected():
    sc = scenario("realistic")
    r = check_stability(sc.controller("cgpd", {"Kd": 300.0}), sc.plant, dt=sc.dt, control_rate=sc.control_rate)
    assert not r.stable
    assert "1000 Hz" in r.message


def test_idpd_and_fuzzy_stable_where_paper_cgpd_is_not():
    """IDPD's error dynamics do not depend on the ankle inertia, so 1 ms is fine for it; the fuzzy K_D is small."""
    for c in (IDPD(), AdaptiveFuzzy()):
        r = check_stability(c, dt=1e-3, reference=STEP)
        assert r.stable, r.message
        assert not diverged(run(c, 1e-3, None))


# ------------------------------------------------------------------ assert_stable and inputs


def test_assert_stable_raises_naming_the_step():
    with pytest.raises(UnstableConfiguration) as err:
        assert_stable(CGPD(), dt=1e-3)
    assert isinstance(err.value, ValueError)
    msg = str(err.value)
    assert "dt = 1 ms" in msg and "\n" not in msg


def test_assert_stable_raises_naming_the_rate():
    with pytest.raises(UnstableConfiguration, match="1000 Hz"):
        assert_stable(CGPD(), dt=2.5e-4, control_rate=1000.0)


def test_assert_stable_returns_the_report_when_stable():
    r = assert_stable(CGPD(), dt=2.5e-4)
    assert r.stable and r.spectral_radius <= 1.0


def test_check_uses_given_poses_and_leaves_the_controller_alone():
    c = AdaptiveFuzzy()
    c.theta = np.linspace(-1.0, 1.0, 75)
    before = c.theta.copy()
    poses = [[0.0, 0.0, 0.0], [1.0, -0.5, 0.3], [1.5, 1.0, 1.2]]
    r = check_stability(c, dt=2.5e-4, poses=poses)
    assert len(r.radii) == 3
    assert any(np.array_equal(r.worst_pose, p) for p in np.asarray(poses))
    np.testing.assert_array_equal(c.theta, before)


def test_bad_step_or_rate():
    with pytest.raises(ValueError, match="^dt:"):
        check_stability(CGPD(), dt=0.0)
    with pytest.raises(ValueError, match="^control_rate:"):
        check_stability(CGPD(), dt=3e-4, control_rate=1000.0)  # 1 ms is not a whole number of 0.3 ms steps


# ------------------------------------------------------------------ simulate() checks first (issue 16, finding 3)


def test_simulate_refuses_point_mass_links_with_paper_gains():
    """Point-mass links make lambda_min(M) = 0.0025 kg m^2, so Kd dt / lambda_min = 5.0, past RK4's 2.785:
    before issue 16 simulate() returned NaN metrics from t = 1.7 s without a word (this test failed: no
    exception). Now it refuses, naming the step and how to run it anyway; check=False still shows the
    divergence the check predicted."""
    from core.metrics import evaluate
    from core.params import LegParams
    from core.plant import Plant

    body = LegParams(inertia="point")
    plant = Plant(body=body)
    with pytest.raises(UnstableConfiguration, match=r"dt = 0\.25 ms is too large.*check=False"):
        simulate(CGPD(model=body), STEP, 10.0, plant=plant)
    blown = simulate(CGPD(model=body), STEP, 10.0, plant=plant, check=False)
    assert blown.trip is not None and blown.trip.cause == "non_finite"
    assert 1.0 < blown.trip.t < 2.5
    with np.errstate(all="ignore"):
        assert np.isnan(evaluate(blown).ise).all()
    # The rod links of Table 1 pass the same check and run.
    assert simulate(CGPD(), STEP, 1.0).trip is None


def test_check_many_equals_single_checks():
    """check_stability_many linearises a population in one batch per operating point; every verdict and
    radius equals the single check of that configuration (same compiled map, bit for bit)."""
    from dataclasses import replace as _replace
    from core.exercises import exercise
    from core.plant import Patient
    from core.stability import check_stability_many

    ref = exercise("hip-rom").reference
    scs = [scenario("patient", Patient(m, h)) for m, h in ((50.0, 1.55), (75.0, 1.75), (120.0, 1.95))]
    for name in ("cgpd", "fuzzy"):
        ctrls = [sc.controller(name) for sc in scs]
        many = check_stability_many(ctrls, [sc.plant for sc in scs], dt=scs[0].dt, control_rate=1000.0, reference=ref)
        for c, sc, r in zip(ctrls, scs, many):
            one = check_stability(c, sc.plant, dt=sc.dt, control_rate=1000.0, reference=ref)
            assert r.radii == one.radii and r.stable == one.stable and r.message == one.message
    with pytest.raises(ValueError, match="^controllers/plants:"):
        check_stability_many([CGPD(), IDPD()], [scs[0].plant, scs[1].plant], control_rate=1000.0)
    with pytest.raises(ValueError, match="^controllers/plants:"):
        check_stability_many([CGPD()], [scs[0].plant, _replace(scs[0].plant, spasticity=None)], control_rate=1000.0)


# ------------------------------------------------------------------ at speed: along the steady motion


def test_at_speed_the_operating_point_is_a_steady_motion():
    """At speed the check holds the motion q + v t with a constant torque: on the ideal plant CGPD's law at
    zero error gives G(q) - Kd v, so the torque to add is what the motion needs beyond gravity, Kd v plus the
    Coriolis and centrifugal V(q, v) (Eq. 1), to V's change over one period; and the period ends at v."""
    from core import kernels
    from core.plant import Plant
    from core.stability import _balancing_torque, _one_period, _start, _steady_reference

    c, plant, dt = CGPD(), Plant(), 2.5e-4
    pose, vel = np.array([0.4, -0.6, 1.2]), np.array([0.5, -0.8, 1.0])
    z0, ref = _start(c, plant, 0, pose, vel), _steady_reference(pose, vel, dt, 0)
    d = _balancing_torque((c, plant), dt, 0, z0.copy(), ref, vel)
    M, V, G = np.empty((3, 3)), np.empty(3), np.empty(3)
    body = np.ascontiguousarray(plant.pack()[kernels.P_BODY : kernels.P_BODY + 16])
    kernels.body_terms(body, 0, *pose, *vel, M, V, G)
    assert np.allclose(d, 50.0 * vel + V, rtol=0, atol=2e-3 * np.abs(V).max()), (d, 50.0 * vel + V)
    out, _ = _one_period([(c, plant)], dt, 0, z0[None, :], np.zeros(1, dtype=np.int64), ref, d[None, :])
    assert np.allclose(out[0, 3:6], vel, atol=1e-9) and np.allclose(out[0, 0:3], pose + vel * dt, atol=1e-9)


def test_at_speed_the_verdict_agrees_with_the_margins_at_the_boundary():
    """CGPD's ankle on the patient plant sampled at 1 kHz: the paper's Kd = 50 is stable at rest but not along
    a motion. Linearised along the steady motion the check's boundary is the margins' (core.margins, a
    different linearisation: the plant's Jacobian, an exact ZOH, python-control): Kd = 45 has a gain margin
    above 1 and is accepted, 46 below 1 and refused. (Linearised on a frozen reference, the check accepted
    the paper's 50: the law's -Kd qd braked the state through the friction band within the period.)"""
    from core.margins import loop_margins

    sc = scenario("patient")
    for kd, stable in ((45.0, True), (46.0, False), (50.0, False)):
        c = sc.controller("cgpd", {"Kd": [50.0, 50.0, kd]})
        r = check_stability(c, sc.plant, dt=sc.dt, control_rate=sc.control_rate)
        assert r.stable is stable, (kd, r.message)
        m = loop_margins(c, sc.plant, dt=sc.dt, control_rate=sc.control_rate)
        assert (m.joints[2].gm > 1.0) is stable, (kd, m.joints[2])
    assert "1000 Hz" in r.message and r.growth_rate > 10 * MAX_GROWTH_RATE


def test_the_refused_ankle_gain_limit_cycles_and_the_patient_scenarios_does_not():
    """What the refusal means: tracking a slow ankle motion (peak 0.25 rad/s), the paper's Kd = 50 leaves the
    ankle's velocity oscillating about the plan's, while the patient scenario's Kd = 10
    (core.scenarios.PATIENT_CGPD_GAINS) tracks it; and that gain meets the usual design margins."""
    from core.margins import loop_margins
    from core.scenarios import PATIENT_CGPD_GAINS
    from core.trajectory import Sine

    sc = scenario("patient")
    ref = Sine(amplitude=(0.0, 0.0, 0.5), omega=(0.5, 0.5, 0.5), offset=(0.3, -0.3, 1.4))
    wobble = {}
    for kd in (50.0, 10.0):
        c = sc.controller("cgpd", {"Kd": [50.0, 50.0, kd]})
        res = simulate(c, ref, 4.0, plant=sc.plant, dt=sc.dt, control_rate=sc.control_rate, record_every=1, check=False)
        last = res.t > 2.0
        wobble[kd] = float(np.ptp((res.qd[:, 2] - res.qd_ref[:, 2])[last]))
    assert wobble[50.0] > 0.2 and wobble[10.0] < wobble[50.0] / 4, wobble  # (measured 0.30 and 0.05 rad/s)
    c = sc.controller("cgpd")
    assert np.allclose(np.diag(c.Kd), PATIENT_CGPD_GAINS["Kd"]) and np.allclose(np.diag(c.Kp), 450.0)
    assert check_stability(c, sc.plant, dt=sc.dt, control_rate=sc.control_rate).stable
    for j in loop_margins(c, sc.plant, dt=sc.dt, control_rate=sc.control_rate).joints:
        assert 20 * np.log10(j.gm) >= 6.0 and j.pm >= 45.0 and j.ms <= 2.0, j
