"""The three controllers against their formulas, and their closed-loop behaviour.

Torques are recomputed independently in numpy from ``LegDynamics`` (M, C, G of the
controller's *nominal* model) and, for the adaptive fuzzy law, from the rule base
written in the module docstring of ``core.control.fuzzy`` (not from its constants).
Closed-loop checks use analytic answers: the IDPD error ODE and its ISE, the CGPD
Lyapunov function of Eq. (10) and its equilibrium under a wrong gravity model.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from core.comparison import diverged
from core.control import CGPD, CONTROLLERS, IDPD, AdaptiveFuzzy, gain_matrix, make_controller
from core.dynamics import LegDynamics
from core.exercises import exercise
from core.metrics import evaluate
from core.params import LegParams
from core.plant import Patient, Plant, attach_patient
from core.scenarios import MISMATCH_FACTOR, scenario
from core.simulate import LiveSimulation, simulate
from core.trajectory import Sine, Step

N_STATES = 60


# ------------------------------------------------------------------ helpers


def random_spd(rng: np.random.Generator, lo: float, hi: float) -> np.ndarray:
    """A symmetric positive-definite, clearly non-diagonal 3x3 matrix with eigenvalues in [lo, hi]."""
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    A = Q @ np.diag(rng.uniform(lo, hi, 3)) @ Q.T
    A = 0.5 * (A + A.T)
    assert np.abs(A - np.diag(np.diag(A))).max() > 0.05 * lo
    return A


def random_states(seed: int, n: int = N_STATES):
    """n random (q, qd, q_ref, qd_ref, qdd_ref) tuples over a wide range."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield (
            rng.uniform(-np.pi, np.pi, 3),
            rng.uniform(-3, 3, 3),
            rng.uniform(-np.pi, np.pi, 3),
            rng.uniform(-3, 3, 3),
            rng.uniform(-10, 10, 3),
        )


def cgpd_formula(model: LegParams, Kp, Kd, q, qd, qr, qdr, qddr) -> np.ndarray:
    """Eq. (11): tau = G^(q) + Kp e - Kd qd."""
    return LegDynamics(model).gravity_vector(q) + Kp @ (qr - q) - Kd @ qd


def idpd_formula(model: LegParams, Kp, Kd, q, qd, qr, qdr, qddr) -> np.ndarray:
    """Eqs. (12), (14): tau = M^(q)(qdd_d + Kp e + Kd de) + C^(q, qd) qd + G^(q)."""
    dyn = LegDynamics(model)
    U = qddr + Kp @ (qr - q) + Kd @ (qdr - qd)
    return dyn.mass_matrix(q) @ U + dyn.coriolis_matrix(q, qd) @ qd + dyn.gravity_vector(q)


# The rule base as written in the docstring of core.control.fuzzy: 5 Gaussian sets on q_i
# (centres -pi/2 .. pi/2, spacing = width = pi/4) times 5 on qd_i (centres -2 .. 2 rad/s,
# width 1 rad/s), product inference, centre-average defuzzification, rule (a, b) -> index 5a + b.
DOC_Q_CENTRES = np.array([-np.pi / 2, -np.pi / 4, 0.0, np.pi / 4, np.pi / 2])
DOC_Q_WIDTH = np.pi / 4
DOC_V_CENTRES = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
DOC_V_WIDTH = 1.0


def fuzzy_basis(q_i: float, qd_i: float) -> np.ndarray:
    """Normalised firing strengths xi(x_i) of the 25 rules (Gaussian mu = exp(-(x - c)^2 / (2 w^2)))."""
    mq = np.exp(-0.5 * ((q_i - DOC_Q_CENTRES) / DOC_Q_WIDTH) ** 2)
    mv = np.exp(-0.5 * ((qd_i - DOC_V_CENTRES) / DOC_V_WIDTH) ** 2)
    w = np.outer(mq, mv).ravel()
    return w / w.sum()


def fuzzy_formula(c: AdaptiveFuzzy, theta, q, qd, qr, qdr, qddr) -> tuple[np.ndarray, np.ndarray]:
    """tau and dtheta/dt of the documented law, with leakage and projection."""
    e, de = qr - q, qdr - qd
    s = de + c.Lambda * e
    tau = np.zeros(3)
    if c.feedforward:
        dyn = LegDynamics(c.model)
        tau = (
            dyn.mass_matrix(q) @ (qddr + c.Lambda * de)
            + dyn.coriolis_matrix(q, qd) @ (qdr + c.Lambda * e)
            + dyn.gravity_vector(q)
        )
    dth = np.zeros(75)
    for i in range(3):
        xi = fuzzy_basis(q[i], qd[i])
        th = theta[25 * i : 25 * (i + 1)]
        tau[i] += th @ xi + c.K_D[i] * s[i] + c.W[i] * np.tanh(s[i] / c.phi[i])
        d = c.gamma[i] * (s[i] * xi - c.sigma[i] * th)
        d[(th >= c.theta_max[i]) & (d > 0)] = 0.0
        d[(th <= -c.theta_max[i]) & (d < 0)] = 0.0
        dth[25 * i : 25 * (i + 1)] = d
    return tau, dth


# A nominal model that differs from Table 1, so a controller that silently uses the
# default (or the plant's) model instead of its own fails the formula checks.
ODD_MODEL = attach_patient(LegParams(), Patient(body_mass_kg=62.0, height_m=1.64))


# ------------------------------------------------------------------ torque = formula


@pytest.mark.parametrize("model", [None, ODD_MODEL], ids=["table1", "patient-model"])
def test_cgpd_torque_equals_eq11_default_gains(model):
    c = CGPD(model=model)
    np.testing.assert_array_equal(c.Kp, 450.0 * np.eye(3))
    np.testing.assert_array_equal(c.Kd, 50.0 * np.eye(3))
    m = model if model is not None else LegParams()
    for state in random_states(1):
        np.testing.assert_allclose(c.torque(*state), cgpd_formula(m, c.Kp, c.Kd, *state), rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("model", [None, ODD_MODEL], ids=["table1", "patient-model"])
def test_idpd_torque_equals_eq12_14_default_gains(model):
    c = IDPD(model=model)
    np.testing.assert_array_equal(c.Kp, 156.25 * np.eye(3))
    np.testing.assert_array_equal(c.Kd, 25.0 * np.eye(3))
    m = model if model is not None else LegParams()
    for state in random_states(2):
        np.testing.assert_allclose(c.torque(*state), idpd_formula(m, c.Kp, c.Kd, *state), rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize(
    "cls, formula, scale",
    [(CGPD, cgpd_formula, (200, 600, 20, 80)), (IDPD, idpd_formula, (50, 300, 10, 40))],
    ids=["cgpd", "idpd"],
)
def test_pd_laws_with_full_spd_gain_matrices(cls, formula, scale):
    """Non-diagonal gains: a law that uses only diag(K) or K transposed wrongly fails."""
    rng = np.random.default_rng(3)
    Kp, Kd = random_spd(rng, *scale[:2]), random_spd(rng, *scale[2:])
    c = cls(Kp=Kp, Kd=Kd, model=ODD_MODEL)
    np.testing.assert_array_equal(c.Kp, Kp)
    np.testing.assert_array_equal(c.Kd, Kd)
    for state in random_states(4):
        np.testing.assert_allclose(c.torque(*state), formula(ODD_MODEL, Kp, Kd, *state), rtol=1e-12, atol=1e-9)


def test_fuzzy_module_constants_match_its_docstring():
    from core.control import fuzzy

    np.testing.assert_allclose(fuzzy.Q_CENTRES, DOC_Q_CENTRES, atol=1e-15)
    np.testing.assert_allclose(fuzzy.V_CENTRES, DOC_V_CENTRES, atol=1e-15)
    assert fuzzy.N_RULES == 25
    c = AdaptiveFuzzy()
    # The documented defaults (Lambda, K_D, gamma: tuned on the gait exercise, core.tuning).
    np.testing.assert_array_equal(c.Lambda, [16.0] * 3)
    np.testing.assert_array_equal(c.K_D, [40.0, 20.0, 4.0])
    np.testing.assert_array_equal(c.W, [2.0, 1.0, 0.1])
    np.testing.assert_array_equal(c.phi, [0.05] * 3)
    np.testing.assert_array_equal(c.gamma, [4000.0, 2000.0, 80.0])
    np.testing.assert_array_equal(c.sigma, [1e-4] * 3)
    np.testing.assert_allclose(c.theta_max, [45.6, 45.6, 5.0])
    assert c.feedforward is False and c.approximator == "joint"
    np.testing.assert_array_equal(c.theta, np.zeros(75))
    assert AdaptiveFuzzy(approximator="coupled").theta.size == 300


def test_fuzzy_projection_bound_is_within_the_drive():
    """Issue 16: Theta_max was 100 N m on the hip, above the 45.6 N m Table 1's drive delivers (Kg Km i_max),
    so the approximator could ask for torque the actuator does not have. This failed before."""
    from core.params import MotorParams

    assert np.all(AdaptiveFuzzy().theta_max <= MotorParams().torque_limit + 1e-12)
    assert np.all(AdaptiveFuzzy(approximator="coupled").theta_max <= MotorParams().torque_limit + 1e-12)


@pytest.mark.slow
def test_fuzzy_defaults_are_what_the_documented_tuning_gives():
    """The defaults are the result of core.tuning.tune_fuzzy on the gait exercise (patient scenario), re-run
    here; refused grid points get no cost. Before issue 16 they had been chosen on the paper's sine."""
    from core.control.fuzzy import TUNED
    from core.tuning import tune_fuzzy

    tuning = tune_fuzzy("joint")
    best = tuning.best.gains
    assert tuning.exercise == "gait" and tuning.scenario == "patient"
    np.testing.assert_allclose(best["Lambda"], TUNED["Lambda"])
    np.testing.assert_allclose(best["K_D"], TUNED["K_D"])
    np.testing.assert_allclose(best["gamma"], TUNED["gamma"])
    assert sum(not c.stable for c in tuning.candidates) >= 5  # the check does refuse part of the grid
    assert all(np.isnan(c.cost) for c in tuning.candidates if not c.stable)


def _fuzzy_theta(rng: np.random.Generator, c: AdaptiveFuzzy) -> np.ndarray:
    """Random consequents; about a third sit on or beyond +-theta_max so the projection acts."""
    tm = np.repeat(c.theta_max, 25)
    th = rng.uniform(-0.9, 0.9, 75) * tm
    edge = rng.random(75) < 0.35
    th[edge] = np.sign(rng.standard_normal(edge.sum())) * tm[edge] * rng.uniform(1.0, 1.05, edge.sum())
    return th


@pytest.mark.parametrize("feedforward", [False, True], ids=["no-ff", "ff"])
@pytest.mark.parametrize(
    "params",
    [
        {},
        {
            "Lambda": (5.0, 9.0, 12.0),
            "K_D": (30.0, 7.0, 1.5),
            "W": (3.0, 0.5, 0.2),
            "phi": (0.1, 0.02, 0.3),
            "gamma": (500.0, 80.0, 9.0),
            "sigma": (0.3, 1.0, 2.5),
            "theta_max": (40.0, 20.0, 3.0),
        },
    ],
    ids=["defaults", "custom"],
)
def test_fuzzy_torque_and_adaptation_equal_documented_law(feedforward, params):
    c = AdaptiveFuzzy(feedforward=feedforward, model=ODD_MODEL, **params)
    rng = np.random.default_rng(5)
    projected = 0
    for state in random_states(6):
        c.theta = _fuzzy_theta(rng, c)
        tau, dth = c.torque_and_adaptation(*state)
        tau_ref, dth_ref = fuzzy_formula(c, c.theta, *state)
        np.testing.assert_allclose(tau, tau_ref, rtol=1e-11, atol=1e-9)
        np.testing.assert_allclose(dth, dth_ref, rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(c.torque(*state), tau, rtol=0, atol=0)
        # Count components the projection actually stopped (outward rate without it).
        q, qd, qr, qdr, _ = state
        s = (qdr - qd) + c.Lambda * (qr - q)
        for i in range(3):
            th = c.theta[25 * i : 25 * (i + 1)]
            raw = c.gamma[i] * (s[i] * fuzzy_basis(q[i], qd[i]) - c.sigma[i] * th)
            stopped = ((th >= c.theta_max[i]) & (raw > 0)) | ((th <= -c.theta_max[i]) & (raw < 0))
            assert np.all(dth[25 * i : 25 * (i + 1)][stopped] == 0.0)
            projected += int(stopped.sum())
    assert projected >= 10, "the test set must exercise the projection"


def test_fuzzy_leakage_alone_when_sliding_variable_is_zero():
    """On the sliding surface (e = de = 0) only the sigma-modification acts: dtheta = -Gamma sigma theta."""
    c = AdaptiveFuzzy(sigma=(0.5, 0.2, 0.1))
    rng = np.random.default_rng(7)
    c.theta = rng.uniform(-0.5, 0.5, 75) * np.repeat(c.theta_max, 25)
    q, qd = np.array([0.3, -0.7, 1.1]), np.array([0.4, -1.2, 0.2])
    tau, dth = c.torque_and_adaptation(q, qd, q, qd, np.zeros(3))
    np.testing.assert_allclose(dth, -np.repeat(c.gamma * c.sigma, 25) * c.theta, rtol=1e-13)
    # tau = F^ only (s = 0 kills the K_D and tanh terms).
    expected = [c.theta[25 * i : 25 * (i + 1)] @ fuzzy_basis(q[i], qd[i]) for i in range(3)]
    np.testing.assert_allclose(tau, expected, rtol=1e-12)


def test_fuzzy_basis_is_normalised_and_peaks_at_rule_centres():
    """xi sums to 1 and a state on a rule's centres fires that rule most (index 5a + b)."""
    c = AdaptiveFuzzy()
    for a in range(5):
        for b in range(5):
            c.theta = np.zeros(75)
            c.theta[5 * a + b] = 1.0
            q = np.array([DOC_Q_CENTRES[a], 0.0, 0.0])
            qd = np.array([DOC_V_CENTRES[b], 0.0, 0.0])
            # theta = unit vector on rule (a, b): the hip torque's F^ part is xi_ab.
            c0 = AdaptiveFuzzy()
            f_with = c.torque(q, qd, q, qd, np.zeros(3))[0] - c0.torque(q, qd, q, qd, np.zeros(3))[0]
            xi = fuzzy_basis(q[0], qd[0])
            assert np.argmax(xi) == 5 * a + b
            assert f_with == pytest.approx(xi[5 * a + b], rel=1e-12)
    c.theta = np.ones(75) * 7.0
    z = np.zeros(3)
    assert c.torque(z, z, z, z, z)[0] == pytest.approx(7.0, rel=1e-12)  # sum(xi) = 1


def test_fuzzy_without_feedforward_ignores_its_model():
    """'Needs no model': with feedforward=False a badly wrong nominal model changes nothing."""
    wrong = LegParams(masses=[40.0, 1.0, 3.0], lengths=[0.2, 0.9, 0.4], com=[0.1, 0.5, 0.1], g=3.0)
    a, b = AdaptiveFuzzy(), AdaptiveFuzzy(model=wrong)
    rng = np.random.default_rng(8)
    for state in random_states(9, 20):
        th = rng.uniform(-50, 50, 75)
        a.theta, b.theta = th, th.copy()
        ta, da = a.torque_and_adaptation(*state)
        tb, db = b.torque_and_adaptation(*state)
        np.testing.assert_array_equal(ta, tb)
        np.testing.assert_array_equal(da, db)
    # ... while with feed-forward the model is used.
    fa, fb = AdaptiveFuzzy(feedforward=True), AdaptiveFuzzy(feedforward=True, model=wrong)
    state = next(random_states(10, 1))
    assert np.abs(fa.torque(*state) - fb.torque(*state)).max() > 1.0


def test_simulator_applies_the_controller_law_at_recorded_states():
    """Continuous mode: the recorded torque is the law at the recorded state, for all three laws."""
    ref = Sine(amplitude=(0.6, -0.4, 0.3), omega=(1.0, 1.5, 2.0), offset=(0.1, -0.2, 0.3))
    for c in (
        CGPD(Kp=random_spd(np.random.default_rng(11), 200, 500), Kd=random_spd(np.random.default_rng(12), 20, 40)),
        IDPD(model=ODD_MODEL),
        AdaptiveFuzzy(),
    ):
        res = simulate(c, ref, 0.5, q0=(0.05, 0.0, -0.1), record_every=97)
        for k in range(0, len(res), 3):
            c.theta = res.theta[k]
            tau = c.torque(res.q[k], res.qd[k], res.q_ref[k], res.qd_ref[k], res.qdd_ref[k])
            np.testing.assert_allclose(res.tau[k], tau, rtol=1e-12, atol=1e-9)


def test_simulated_adaptation_follows_dtheta_and_simulate_is_pure():
    """The integrated theta has the rate the law gives (central differences), and simulate() leaves
    controller.theta alone."""
    c = AdaptiveFuzzy()
    res = simulate(c, exercise("sine").reference, 1.0, dt=2.5e-4)
    np.testing.assert_array_equal(c.theta, np.zeros(75))
    assert np.abs(res.theta[-1]).max() > 1.0  # it did adapt
    probe = AdaptiveFuzzy()
    for k in (400, 1500, 3000):
        probe.theta = res.theta[k]
        _, dth = probe.torque_and_adaptation(res.q[k], res.qd[k], res.q_ref[k], res.qd_ref[k], res.qdd_ref[k])
        fd = (res.theta[k + 1] - res.theta[k - 1]) / (2 * res.dt)
        np.testing.assert_allclose(fd, dth, rtol=2e-3, atol=1e-3 * np.abs(dth).max())


# ------------------------------------------------------------------ gains, construction, reset

BAD_GAINS = {
    "non-spd": [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]],  # symmetric, eigenvalue -1
    "asymmetric": [[10.0, 1.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]],
    "negative-diag": [100.0, -1.0, 100.0],
    "zero": 0.0,
    "shape-2x2": [[1.0, 0.0], [0.0, 1.0]],
    "shape-4": [1.0, 2.0, 3.0, 4.0],
    "shape-3x3x1": np.ones((3, 3, 1)),
    "nan": float("nan"),
    "nan-in-matrix": [[1.0, 0.0, 0.0], [0.0, float("nan"), 0.0], [0.0, 0.0, 1.0]],
    "inf": [1.0, float("inf"), 1.0],
}


@pytest.mark.parametrize("bad", list(BAD_GAINS), ids=list(BAD_GAINS))
@pytest.mark.parametrize("field", ["Kp", "Kd"])
@pytest.mark.parametrize("cls", [CGPD, IDPD], ids=["cgpd", "idpd"])
def test_gain_validation_names_the_field(cls, field, bad):
    with pytest.raises(ValueError) as err:
        cls(**{field: BAD_GAINS[bad]})
    assert str(err.value).startswith(field + ":"), str(err.value)
    # Through make_controller as well (what the CLI/API use).
    with pytest.raises(ValueError, match=f"^{field}:"):
        make_controller(cls.__name__.lower(), {field: BAD_GAINS[bad]})


@pytest.mark.parametrize(
    "field, bad",
    [
        ("Lambda", 0.0),
        ("Lambda", -1.0),
        ("K_D", (1.0, -2.0, 1.0)),
        ("phi", 0.0),
        ("gamma", -5.0),
        ("sigma", float("nan")),
        ("theta_max", (1.0, 2.0)),
        ("W", float("inf")),
        ("theta_max", 0.0),
    ],
)
def test_fuzzy_parameter_validation_names_the_field(field, bad):
    with pytest.raises(ValueError, match=f"^{field}:"):
        AdaptiveFuzzy(**{field: bad})


def test_gain_matrix_forms():
    np.testing.assert_array_equal(gain_matrix(3.0, "K"), 3.0 * np.eye(3))
    np.testing.assert_array_equal(gain_matrix([1.0, 2.0, 3.0], "K"), np.diag([1.0, 2.0, 3.0]))
    A = random_spd(np.random.default_rng(13), 1, 5)
    np.testing.assert_array_equal(gain_matrix(A, "K"), A)
    # A zero gain (gamma = 0, W = 0, sigma = 0) is allowed where documented.
    c = AdaptiveFuzzy(gamma=0.0, W=0.0, sigma=0.0)
    np.testing.assert_array_equal(c.gamma, np.zeros(3))


def test_make_controller():
    assert set(CONTROLLERS) == {"cgpd", "idpd", "fuzzy"}
    c = make_controller("CGPD", {"Kp": 100.0, "Kd": [10.0, 20.0, 30.0]}, model=ODD_MODEL)
    assert isinstance(c, CGPD) and c.model is ODD_MODEL
    np.testing.assert_array_equal(c.Kd, np.diag([10.0, 20.0, 30.0]))
    assert isinstance(make_controller("idpd"), IDPD)
    f = make_controller("fuzzy", {"gamma": 5.0})
    assert isinstance(f, AdaptiveFuzzy)
    np.testing.assert_array_equal(f.gamma, [5.0] * 3)
    with pytest.raises(ValueError, match="^controller:"):
        make_controller("pid")


def test_reset_clears_theta():
    c = AdaptiveFuzzy()
    live = LiveSimulation(c, exercise("sine").reference)
    live.advance(0.5)
    assert np.abs(c.theta).max() > 0.1, "a live run adapts the controller's theta"
    c.reset()
    np.testing.assert_array_equal(c.theta, np.zeros(75))
    # A reset controller behaves like a fresh one.
    state = next(random_states(14, 1))
    np.testing.assert_array_equal(c.torque(*state), AdaptiveFuzzy().torque(*state))
    for pd in (CGPD(), IDPD()):
        pd.reset()
        assert pd.theta.size == 0


# ------------------------------------------------------------------ IDPD closed loop


def test_idpd_hip_step_ise_is_analytic_and_no_overshoot():
    """e(t) = (1 + 12.5 t) e^{-12.5 t}: ISE = 5 / (4 * 12.5) = 0.1 rad^2 s, no overshoot."""
    res = simulate(IDPD(), Step([1.0, 0.0, 0.0]), 3.0)
    m = evaluate(res)
    assert m.ise[0] == pytest.approx(5.0 / (4.0 * 12.5), rel=1e-3)
    assert m.overshoot[0] == 0.0
    assert np.all(res.q[:, 0] <= 1.0 + 1e-12)
    assert m.ise[1] < 1e-20 and m.ise[2] < 1e-20  # the other joints are not disturbed at all


def test_idpd_ise_no_longer_analytic_with_model_mismatch():
    """The same check fails when the nominal model is wrong (so the test above can fail)."""
    sc = scenario("mismatch")
    res = simulate(sc.controller("idpd"), Step([1.0, 0.0, 0.0]), 3.0, plant=sc.plant)
    m = evaluate(res)
    assert abs(m.ise[0] / 0.1 - 1.0) > 0.05
    assert m.ise[1] > 1e-4  # coupling no longer cancelled


def test_idpd_full_gains_error_follows_matrix_ode():
    """With non-diagonal Kp, Kd the ideal-plant error obeys e'' + Kd e' + Kp e = 0 as a coupled system."""
    rng = np.random.default_rng(15)
    Kp, Kd = random_spd(rng, 60, 200), random_spd(rng, 15, 35)
    ref = Sine(amplitude=(0.5, -0.4, 0.2), omega=(1.0, 2.0, 0.5), offset=(0.0, -0.2, 0.1))
    q0 = np.array([0.1, -0.3, 0.2])
    res = simulate(IDPD(Kp=Kp, Kd=Kd), ref, 1.0, q0=q0, record_every=40)
    qr, qdr, _ = ref(0.0)
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [-Kp, -Kd]])
    x0 = np.concatenate([qr - q0, qdr])
    expected = np.array([(expm(A * t) @ x0)[:3] for t in res.t])
    assert np.abs(res.error - expected).max() < 1e-7
    # A diagonal-only law would follow a visibly different error.
    A_diag = np.block([[np.zeros((3, 3)), np.eye(3)], [-np.diag(np.diag(Kp)), -np.diag(np.diag(Kd))]])
    other = np.array([(expm(A_diag * t) @ x0)[:3] for t in res.t])
    assert np.abs(other - expected).max() > 1e-3


# ------------------------------------------------------------------ CGPD: Lyapunov, Eq. (10)


@pytest.mark.parametrize("target", [[1.0, 0.0, 0.0], [1.5, 1.0, 1.2], [-0.4, 0.6, -0.8], [2.5, -1.5, 0.3]])
def test_cgpd_zero_steady_state_error_on_constant_reference(target):
    res = simulate(CGPD(), Step(target), 5.0, record_every=20)
    assert np.abs(res.error[-1]).max() < 1e-8
    assert np.abs(res.qd[-1]).max() < 1e-7
    assert evaluate(res).steady_state_error.max() < 1e-8


def test_cgpd_lyapunov_function_never_increases():
    """V = qd^T M qd / 2 + e^T Kp e / 2 has dV/dt = -qd^T Kd qd (Eq. 10), also with full gains."""
    rng = np.random.default_rng(16)
    Kp, Kd = random_spd(rng, 150, 500), random_spd(rng, 10, 30)
    target = np.array([1.2, -0.8, 0.9])
    res = simulate(CGPD(Kp=Kp, Kd=Kd), Step(target), 3.0, q0=(0.2, 0.3, -0.5), qd0=(1.0, -2.0, 3.0), record_every=1)
    dyn = LegDynamics()
    e = res.error
    V = np.array([0.5 * v @ dyn.mass_matrix(q) @ v for q, v in zip(res.q, res.qd)]) + 0.5 * np.einsum(
        "ti,ij,tj->t", e, Kp, e
    )
    assert np.all(np.diff(V) <= 1e-9 * V[0])
    dissipated = np.einsum("ti,ij,tj->t", res.qd, Kd, res.qd)
    np.testing.assert_allclose(
        V[0] - V,
        np.concatenate([[0.0], np.cumsum(0.5 * (dissipated[1:] + dissipated[:-1]) * np.diff(res.t))]),
        rtol=0,
        atol=1e-3 * V[0],
    )
    assert V[-1] < 1e-6 * V[0]


def _cgpd_equilibrium(Kp: np.ndarray, G_error, target: np.ndarray) -> np.ndarray:
    """Fixed point e = Kp^-1 (G_true(q) - G^(q)), q = q_d - e."""
    e = np.zeros(3)
    for _ in range(200):
        e = np.linalg.solve(Kp, G_error(target - e))
    return e


@pytest.mark.parametrize("target", [[0.5, 0.0, 0.0], [1.5, 1.0, 1.2], [-0.3, 0.4, 0.2]])
def test_cgpd_steady_state_error_with_wrong_gravity_model(target):
    """Mismatch (plant 30 % heavier): the error settles at the predicted non-zero equilibrium."""
    target = np.asarray(target)
    sc = scenario("mismatch")
    c = sc.controller("cgpd")
    res = simulate(c, Step(target), 5.0, plant=sc.plant, record_every=20)
    G = LegDynamics(sc.nominal).gravity_vector
    expected = _cgpd_equilibrium(c.Kp, lambda q: (MISMATCH_FACTOR - 1.0) * G(q), target)
    assert np.abs(expected).max() > 1e-3
    np.testing.assert_allclose(res.error[-1], expected, rtol=1e-5, atol=1e-9)
    # ... and the same without any gravity model (a plain PD law) in the opposite sense.
    c0 = CGPD(model=LegParams(g=0.0))
    res0 = simulate(c0, Step(target), 5.0, record_every=20)
    G_true = LegDynamics().gravity_vector
    np.testing.assert_allclose(res0.error[-1], _cgpd_equilibrium(c0.Kp, G_true, target), rtol=1e-5, atol=1e-9)


# ------------------------------------------------------------------ adaptive fuzzy


def _hip_error_after(res, t0: float = 2.0) -> float:
    return float(np.abs(res.error[res.t >= t0, 0]).max())


def test_fuzzy_converges_on_paper_hip_sine():
    ex = exercise("sine")
    res = simulate(AdaptiveFuzzy(), ex.reference, 6.0, q0=ex.q0, record_every=8)
    assert _hip_error_after(res) < 0.04
    assert np.abs(res.error[res.t >= 2.0]).max(axis=0)[1:].max() < 0.04


def test_fuzzy_is_genuinely_adaptive():
    """Without adaptation (gamma = 0) the same robust terms leave a much larger error."""
    ex = exercise("sine")
    adaptive = simulate(AdaptiveFuzzy(), ex.reference, 6.0, record_every=8)
    frozen = simulate(AdaptiveFuzzy(gamma=0.0), ex.reference, 6.0, record_every=8)
    assert np.all(frozen.theta == 0.0)
    assert _hip_error_after(frozen) > 5.0 * _hip_error_after(adaptive)
    assert _hip_error_after(frozen) > 0.04
    # And later in the run the adaptive one keeps improving (it learns), the frozen one does not.
    assert _hip_error_after(adaptive, 4.0) <= _hip_error_after(adaptive, 2.0)


@pytest.mark.parametrize("factor", [1.3, 1.8])
def test_fuzzy_needs_no_model_on_a_heavier_plant(factor):
    """No model, plant 30 % / 80 % heavier than Table 1: still converges on the hip sine."""
    ex = exercise("sine")
    plant = Plant(body=LegParams().scaled(factor))
    res = simulate(
        AdaptiveFuzzy(feedforward=False, model=LegParams(masses=[50.0, 0.5, 0.1])),
        ex.reference,
        6.0,
        plant=plant,
        record_every=8,
    )
    assert not diverged(res)
    assert _hip_error_after(res) < 0.04


def test_fuzzy_theta_bounded_over_60s_realistic():
    """Encoder noise, 1 kHz sampling, motors and friction: |theta| <= theta_max and no drift of |theta|."""
    sc = scenario("realistic")
    ex = exercise("sine")
    c = sc.controller("fuzzy")
    res = simulate(
        c, ex.reference, 60.0, plant=sc.plant, dt=sc.dt, control_rate=sc.control_rate, q0=ex.q0, record_every=100
    )
    assert res.trip is None and not diverged(res)
    assert res.t[-1] == pytest.approx(60.0)
    th = res.theta.reshape(len(res), 3, 25)
    assert np.all(np.abs(th) <= c.theta_max[None, :, None])
    norm = np.linalg.norm(res.theta, axis=1)
    assert np.all(np.isfinite(norm))
    first, second = norm[res.t <= 30.0].max(), norm[res.t > 30.0].max()
    assert second <= 1.1 * first, (first, second)
    assert _hip_error_after(res) < 0.04


def _projection_run(theta_max):
    sc = scenario("realistic")
    c = sc.controller("fuzzy", {"theta_max": theta_max})
    res = simulate(
        c, exercise("sine").reference, 20.0, plant=sc.plant, dt=sc.dt, control_rate=sc.control_rate, record_every=1
    )
    return c, res.theta.reshape(len(res), 3, 25)


def test_fuzzy_projection_keeps_documented_bound_exactly():
    """The docstring's box |Theta_ij| <= Theta_max,i holds exactly, in sampled and continuous mode.

    The bounds are below what the hip needs (~28 N m of gravity), so they are reached: the projection acts.
    """
    c, th = _projection_run((5.0, 2.0, 0.5))
    assert np.all(np.abs(th).max(axis=(0, 2)) >= 0.99 * c.theta_max)
    assert np.all(np.abs(th) <= c.theta_max[None, :, None] * (1 + 1e-12))
    c = AdaptiveFuzzy(theta_max=(5.0, 2.0, 0.5))
    res = simulate(c, exercise("sine").reference, 5.0)
    th = res.theta.reshape(len(res), 3, 25)
    assert np.all(np.abs(th).max(axis=(0, 2)) >= 0.99 * c.theta_max)
    assert np.all(np.abs(th) <= c.theta_max[None, :, None] * (1 + 1e-12))


# ------------------------------------------------------------------ the coupled approximator (issue 16)


def coupled_formula(c: AdaptiveFuzzy, theta, q, qd, qr, qdr, qddr) -> tuple[np.ndarray, np.ndarray]:
    """The docstring's coupled approximator: rule r of joint i has the consequent
    theta_ir0 + sum_k theta_irk qdd_r,k / A, qdd_r = qdd_d + Lambda de; index (i, r, k) -> 100 i + 4 r + k."""
    e, de = qr - q, qdr - qd
    s = de + c.Lambda * e
    reg = np.concatenate([[1.0], (qddr + c.Lambda * de) / c.accel_scale])
    tau, dth = np.zeros(3), np.zeros(300)
    for i in range(3):
        xi = fuzzy_basis(q[i], qd[i])
        th = theta[100 * i : 100 * (i + 1)].reshape(25, 4)
        phi_ = np.outer(xi, reg)
        tau[i] = (th * phi_).sum() + c.K_D[i] * s[i] + c.W[i] * np.tanh(s[i] / c.phi[i])
        d = c.gamma[i] * (s[i] * phi_ - c.sigma[i] * th)
        d[(th >= c.theta_max[i]) & (d > 0)] = 0.0
        d[(th <= -c.theta_max[i]) & (d < 0)] = 0.0
        dth[100 * i : 100 * (i + 1)] = d.ravel()
    return tau, dth


def test_coupled_fuzzy_torque_and_adaptation_equal_documented_law():
    c = AdaptiveFuzzy(approximator="coupled", accel_scale=7.0, theta_max=(30.0, 20.0, 3.0))
    rng = np.random.default_rng(11)
    for state in random_states(8, 20):
        c.theta = rng.uniform(-1.05, 1.05, 300) * np.repeat(c.theta_max, 100)
        tau, dth = c.torque_and_adaptation(*state)
        tau_ref, dth_ref = coupled_formula(c, c.theta, *state)
        np.testing.assert_allclose(tau, tau_ref, rtol=1e-11, atol=1e-9)
        np.testing.assert_allclose(dth, dth_ref, rtol=1e-11, atol=1e-12)
    with pytest.raises(ValueError, match="^approximator:"):
        AdaptiveFuzzy(approximator="global")
    with pytest.raises(ValueError, match="^accel_scale:"):
        AdaptiveFuzzy(accel_scale=0.0)


def test_coupled_approximator_and_tuned_defaults_on_held_out_exercises():
    """Measured on exercises the tuning never saw (it used only gait on the patient plant) and on gait itself:
    the tuned defaults track the paper's step and sine better than the hand-chosen ones; without adaptation
    (gamma = 0) the error is several times larger (high gamma does the work); the coupled approximator,
    which can represent the inertial coupling M_ik qdd_r,k, improves on the decentralised one on gait, where
    all joints accelerate (by ~10 %; on single-joint motions the two are within 3 %)."""
    from core.tuning import START, held_out

    h = held_out(
        {"start": dict(START), "joint": {}, "coupled": {"approximator": "coupled"}, "frozen": {"gamma": 0.0}},
        cases=(("step", "ideal"), ("sine", "ideal"), ("gait", "patient")),
    )
    for case in (("step", "ideal"), ("sine", "ideal")):
        c = h.cost[case]
        assert c["joint"] < 0.6 * c["start"], (case, c)
        assert c["frozen"] > 5.0 * c["joint"], (case, c)
        assert abs(c["coupled"] - c["joint"]) < 0.03 * c["joint"], (case, c)
    gait = h.cost[("gait", "patient")]
    assert gait["coupled"] < 0.95 * gait["joint"] < gait["start"]
    assert gait["frozen"] > 3.0 * gait["joint"]
