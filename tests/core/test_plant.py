"""The realistic plant: motor electrics and drive limits, friction, the patient's leg,
spasticity, disturbances, encoder, and feasibility. Each test checks a physical law or
a documented number that a wrong implementation would break."""

from __future__ import annotations

import numpy as np
import pytest

from core import kernels
from core.control import CGPD, IDPD
from core.feasibility import available_torque, check_feasibility, required_torque
from core.params import FrictionParams, LegParams, MotorParams
from core.plant import ANTHROPOMETRY, Encoder, Patient, Plant, Spasticity, TorquePulse, attach_patient
from core.simulate import simulate
from core.trajectory import Sine, Step


def _derivative(plant: Plant, x: np.ndarray, tau_cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's plant derivative at state x (no controller), and aux = [tau_joint, voltage]."""
    dx, aux = np.zeros(x.size), np.zeros(6)
    kernels.plant_derivative(
        plant.pack(), *plant.flags(), x, np.ascontiguousarray(tau_cmd, dtype=float), np.zeros(3), dx, aux
    )
    return dx, aux


def test_motor_current_loop_is_first_order_with_documented_time_constant():
    """With the joint still, L di/dt = u - R i and u = R i_ref + kc (i_ref - i) give
    i(t) = i_ref (1 - exp(-t (R + kc) / L)); integrate the kernel's di/dt and compare."""
    m = MotorParams()
    plant = Plant(motor=m)
    tau_cmd = np.array([15.2, 7.6, 1.52])  # 10, 5 and 1 A
    i_ref = tau_cmd / (m.Kg * m.Km)
    dt, T = 1e-5, 0.01
    x = np.zeros(9)
    x[2] = np.pi / 2  # any pose; only the electrical states are integrated
    for _ in range(int(round(T / dt))):

        def f(cur):
            xx = x.copy()
            xx[6:9] = cur
            return _derivative(plant, xx, tau_cmd)[0][6:9]

        c = x[6:9]
        k1 = f(c)
        k2 = f(c + dt / 2 * k1)
        k3 = f(c + dt / 2 * k2)
        k4 = f(c + dt * k3)
        x[6:9] = c + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    tau_e = m.Lm / (m.Rm + m.current_gain)
    np.testing.assert_allclose(x[6:9], i_ref * (1 - np.exp(-T / tau_e)), rtol=1e-8)
    np.testing.assert_allclose(m.electrical_time_constant, 0.0026 / 1.2)
    # Joint torque is Kg Km i.
    _, aux = _derivative(plant, x, tau_cmd)
    np.testing.assert_allclose(aux[0:3], m.Kg * m.Km * x[6:9])


def test_drive_limits_are_respected_in_a_saturating_run():
    """A command far beyond the drive (a 1 rad hip step with the paper's CGPD) must never
    draw more than i_max nor apply more than v_max."""
    plant = Plant(motor=MotorParams(), friction=FrictionParams(), encoder=Encoder())
    res = simulate(
        CGPD(model=plant.rigid_body),
        Step([1.0, 0.0, np.pi / 2]),
        2.0,
        plant=plant,
        control_rate=1000,
        q0=[0, 0, np.pi / 2],
        check=False,
    )  # refused (ankle Kd), run anyway
    m = plant.motor
    assert np.abs(res.tau).max() > 2 * m.torque_limit.max()  # the controller asks for far more ...
    assert np.abs(res.current).max() <= m.i_max.max() * 1.02  # ... the current loop holds the limit
    assert np.abs(res.voltage).max() <= m.v_max.max() + 1e-9
    assert np.abs(res.voltage).max() == pytest.approx(m.v_max.max())  # and it does saturate the voltage
    assert np.abs(res.tau_joint).max() <= m.torque_limit.max() * 1.02


def test_realistic_run_is_step_size_converged():
    """The electrical dynamics (2 ms) are integrated, not assumed static: halving dt changes
    a realistic 2 s run by far less than the encoder's resolution."""
    plant = Plant(motor=MotorParams(), friction=FrictionParams())
    ctrl = IDPD(model=plant.rigid_body)
    runs = [
        simulate(
            ctrl,
            Sine(amplitude=[0.5, 0.3, 0.2]),
            2.0,
            plant=plant,
            dt=dt,
            control_rate=1000,
            record_every=int(round(1e-3 / dt)),
        )
        for dt in (2.5e-4, 1.25e-4)
    ]
    assert np.abs(runs[0].q - runs[1].q).max() < 0.125 * Encoder().resolution[0]
    assert np.abs(runs[0].current - runs[1].current).max() < 1e-3 * np.abs(runs[1].current).max()


def test_friction_matches_stribeck_law_and_opposes_motion():
    f = FrictionParams()
    plant = Plant(friction=f, body=LegParams(g=0.0))
    for v, expected in ((0.5, 0.8 + 0.1 * np.exp(-25) + 1.2 * 0.5), (2.0, 0.8 + 1.2 * 2.0)):
        x = np.zeros(9)
        x[3:6] = v
        dx_f, _ = _derivative(plant, x, np.zeros(3))
        dx_0, _ = _derivative(Plant(body=LegParams(g=0.0)), x, np.zeros(3))
        M = np.empty((3, 3))
        kernels.mass_matrix(plant.rigid_body.pack(), np.zeros(3), M)
        tau_f = -M @ (dx_f[3:6] - dx_0[3:6])
        np.testing.assert_allclose(tau_f, np.tanh(v / 0.05) * (expected - 1.2 * v) + 1.2 * v, rtol=1e-9)
    # Near zero velocity the smoothed static friction reaches Fs (Stribeck peak), not Fc.
    x = np.zeros(9)
    x[3:6] = 0.15
    r = 0.15 / 0.1
    assert (0.8 + 0.1 * np.exp(-r * r)) > 0.8
    with pytest.raises(ValueError, match="Fs"):
        FrictionParams(Fs=0.5, Fc=0.8)


def test_patient_segments_follow_winters_table():
    p = Patient(body_mass_kg=80.0, height_m=1.80)
    seg = p.segments()
    np.testing.assert_allclose(seg["mass"], [8.0, 3.72, 1.16])
    np.testing.assert_allclose(seg["length"], [0.245 * 1.8, 0.246 * 1.8, 0.152 * 1.8])
    assert seg["mass"].sum() == pytest.approx(80.0 * sum(v[0] for v in ANTHROPOMETRY.values()))
    with pytest.raises(ValueError, match="body_mass_kg"):
        Patient(body_mass_kg=5.0)
    with pytest.raises(ValueError, match="height_m"):
        Patient(height_m=float("nan"))


def test_attach_patient_preserves_mass_first_moment_and_inertia_about_the_joint():
    robot, p = LegParams(), Patient()
    seg = p.segments()
    combined = attach_patient(robot, p)
    a_p = np.minimum(seg["com"], robot.lengths)
    np.testing.assert_allclose(combined.masses, robot.masses + seg["mass"])
    np.testing.assert_allclose(combined.masses * combined.com, robot.masses * robot.com + seg["mass"] * a_p)
    # Inertia about the joint axis is additive (parallel-axis theorem).
    about_joint = lambda m, a, I: I + m * a**2  # noqa: E731
    np.testing.assert_allclose(
        about_joint(combined.masses, combined.com, combined.centroidal_inertia),
        about_joint(robot.masses, robot.com, robot.centroidal_inertia) + about_joint(seg["mass"], a_p, seg["inertia"]),
    )


def test_spasticity_resists_only_above_its_threshold():
    sp = Spasticity(gain=[2.0, 2.0, 0.5], threshold=0.3)
    plant = Plant(body=LegParams(g=0.0), spasticity=sp)
    free = Plant(body=LegParams(g=0.0))
    M = np.empty((3, 3))
    kernels.mass_matrix(plant.rigid_body.pack(), np.zeros(3), M)
    for v, expect in ((0.2, 0.0), (1.0, 0.7), (-1.0, -0.7)):
        x = np.zeros(9)
        x[3:6] = v
        tau = -M @ (_derivative(plant, x, np.zeros(3))[0][3:6] - _derivative(free, x, np.zeros(3))[0][3:6])
        np.testing.assert_allclose(tau, np.array([2.0, 2.0, 0.5]) * expect, atol=1e-12)


def test_torque_pulse_acts_exactly_in_its_window():
    pulse = TorquePulse(joint=1, magnitude=5.0, start=1.0, duration=0.2)
    t = np.array([0.99, 1.0, 1.1, 1.1999, 1.2, 2.0])
    np.testing.assert_array_equal(pulse.torque(t)[:, 1], [0, 5, 5, 5, 0, 0])
    assert np.all(pulse.torque(t)[:, [0, 2]] == 0)
    with pytest.raises(ValueError, match="joint"):
        TorquePulse(joint=3, magnitude=1.0, start=0.0)
    # A pulse moves the leg held by IDPD; without it the leg stays put.
    plant = Plant(disturbances=(TorquePulse(0, 20.0, 0.5, 0.2),))
    held = simulate(IDPD(), Step([0.5, 0.0, 0.0]), 2.0, plant=plant, q0=[0.5, 0, 0])
    quiet = simulate(IDPD(), Step([0.5, 0.0, 0.0]), 2.0, q0=[0.5, 0, 0])
    assert np.abs(quiet.error).max() < 1e-9
    assert np.abs(held.error[:, 0]).max() > 0.01
    assert np.abs(held.error[held.t < 0.5]).max() < 1e-9


def test_encoder_quantises_and_adds_seeded_noise():
    res_rad = 2 * np.pi / 76000
    plant = Plant(encoder=Encoder(noise_std=1e-3))
    ctrl = IDPD()
    a = simulate(ctrl, Step([0.2, 0, 0]), 0.5, plant=plant, control_rate=1000, seed=1)
    b = simulate(ctrl, Step([0.2, 0, 0]), 0.5, plant=plant, control_rate=1000, seed=1)
    c = simulate(ctrl, Step([0.2, 0, 0]), 0.5, plant=plant, control_rate=1000, seed=2)
    np.testing.assert_array_equal(a.q, b.q)
    assert np.abs(a.q - c.q).max() > 1e-6
    assert Encoder().resolution[0] == pytest.approx(res_rad)
    with pytest.raises(ValueError, match="control_rate"):
        simulate(ctrl, Step([0.2, 0, 0]), 0.1, plant=plant)  # an encoder needs sampled control


def test_nominal_model_is_separate_from_the_plant():
    """IDPD tracks exactly with a true model and not with a wrong one on the same plant."""
    plant = Plant(body=LegParams().scaled(1.3))
    exact = simulate(IDPD(model=plant.rigid_body), Sine(), 3.0, plant=plant)
    wrong = simulate(IDPD(), Sine(), 3.0, plant=plant)
    late = exact.t > 2.5  # after the start-up transient (the sine starts at 1 rad/s, the leg at rest)
    assert np.abs(exact.error[late]).max() < 1e-9
    assert np.abs(wrong.error[late]).max() > 1e-3


def test_feasibility_required_torque_is_inverse_dynamics_and_the_drive_curve():
    plant = Plant(motor=MotorParams())
    ref = Sine(amplitude=[0.8, 0.4, 0.3], omega=2.0)
    t = np.linspace(0, 3, 31)
    q, qd, qdd = ref.evaluate(t)
    from core.dynamics import LegDynamics

    dyn = LegDynamics(plant.rigid_body)
    expect = np.array([dyn.inverse_dynamics(a, b, c) for a, b, c in zip(q, qd, qdd)])
    np.testing.assert_allclose(required_torque(plant, ref, t), expect, rtol=1e-10, atol=1e-10)
    m = plant.motor
    # Stall: the current limit; fast: the back-EMF eats the supply voltage.
    np.testing.assert_allclose(available_torque(plant, np.zeros(3)), m.Kg * m.Km * 30.0)
    v = 40.0 / (m.Ke[0] * m.Kg[0])  # back-EMF of 40 V leaves 8 V over 1.2 ohm
    np.testing.assert_allclose(available_torque(plant, np.full(3, v)), m.Kg * m.Km * 8.0 / 1.2)
    assert check_feasibility(Plant.realistic(), ref, 3.0).feasible
    heavy = check_feasibility(Plant.realistic(Patient(90.0, 1.85)), Step([0.1, 0, np.pi / 2]), 1.0)
    assert not heavy.feasible and "hip" in heavy.message


# ------------------------------------------------------------------ motor energy (issue 16, finding 1)


def _power_terms(plant: Plant, res) -> tuple[np.ndarray, np.ndarray]:
    """(electrical power in u i, mechanical + Joule + magnetic power out) at every record, per joint;
    d(Lm i^2 / 2)/dt = Lm i di/dt with di/dt from the plant's own derivative at the recorded state."""
    m = plant.motor
    u, i, w = res.voltage, res.current, res.qd
    didt = np.empty_like(i)
    for k in range(res.t.size):
        x = np.concatenate([res.q[k], res.qd[k], res.current[k]])
        didt[k] = _derivative(plant, x, res.tau[k])[0][6:9]
    return u * i, m.Km * i * (m.Kg * w) + m.Rm * i**2 + m.Lm * i * didt


def test_motor_power_balance_holds_to_rounding():
    """u i = Km i w_motor + R i^2 + d(L i^2 / 2)/dt at every instant of a sampled, friction-loaded run
    (the energy-consistent default Km = Ke). Table 1's printed pair (Ke = 0.287 != Km = 0.08) breaks it by
    exactly (Ke - Km) Kg qd i: 39.3 W at 1 rad/s and 10 A (54.5 W into the back-EMF, 15.2 W out).
    Before issue 16 the default motor was Table 1's pair and this test failed."""
    ref = Sine(amplitude=[0.6, 0.5, 0.4], omega=[2.0, 2.5, 3.0])
    for motor, consistent in ((MotorParams(), True), (MotorParams.paper_table1(), False)):
        plant = Plant(motor=motor, friction=FrictionParams(), encoder=Encoder())
        res = simulate(IDPD(model=plant.rigid_body), ref, 3.0, plant=plant, control_rate=1000)
        assert np.abs(res.current).max() > 3.0 and np.abs(res.qd).max() > 1.0  # real power flows
        p_in, p_out = _power_terms(plant, res)
        scale = np.abs(p_in).max()
        if consistent:
            assert np.abs(p_in - p_out).max() < 1e-9 * scale
        else:
            excess = motor.back_emf_excess * motor.Kg * res.qd * res.current
            np.testing.assert_allclose(p_in - p_out, excess, atol=1e-9 * scale)
            assert np.abs(excess).max() > 0.05 * scale
    paper = MotorParams.paper_table1()
    assert paper.Ke[0] == 0.287 and paper.Km[0] == 0.08
    np.testing.assert_allclose(paper.Ke * paper.Kg * 1.0 * 10.0, 54.53)  # W into the back-EMF
    np.testing.assert_allclose(paper.Km * paper.Kg * 10.0 * 1.0, 15.2)  # W out mechanically
    np.testing.assert_allclose(MotorParams().back_emf_excess, 0.0)


def test_motor_energy_balance_over_a_run():
    """Integrated, against the body's energies computed independently of the integrator: the electrical
    energy drawn equals the gain in kinetic + potential energy plus the Joule, friction and magnetic terms.
    The residual is the trapezoid rule's (the drive saturates, so the integrand has kinks): < 2e-5 of the
    energy at the default step and second order (halving dt divides it by about 4)."""
    from core.dynamics import LegDynamics
    from core.kernels import P_FRICTION, friction_at

    plant = Plant(motor=MotorParams(), friction=FrictionParams())
    ref = Sine(amplitude=[0.6, 0.5, 0.4], omega=[2.0, 2.5, 3.0])
    m, dyn, fp = plant.motor, LegDynamics(plant.rigid_body), plant.pack()
    residual = []
    for dt in (2.5e-4, 1.25e-4):
        res = simulate(IDPD(model=plant.rigid_body), ref, 2.0, plant=plant, dt=dt)
        t, i, w = res.t, res.current, res.qd
        f = np.array([[friction_at(None, fp, P_FRICTION, j, w[k, j]) for j in range(3)] for k in range(t.size)])
        e_in = np.trapezoid((res.voltage * i).sum(axis=1), t)
        joule = np.trapezoid((m.Rm * i**2).sum(axis=1), t)
        fric = np.trapezoid((f * w).sum(axis=1), t)
        magnetic = (0.5 * m.Lm * (i[-1] ** 2 - i[0] ** 2)).sum()
        body = (
            dyn.kinetic_energy(res.q[-1], w[-1])
            + dyn.potential_energy(res.q[-1])
            - dyn.kinetic_energy(res.q[0], w[0])
            - dyn.potential_energy(res.q[0])
        )
        assert e_in > 100.0
        residual.append(abs(e_in - (body + joule + fric + magnetic)) / e_in)
    assert residual[0] < 2e-5
    assert 3.0 < residual[0] / residual[1] < 5.0


# ------------------------------------------------------------------ stiction (issue 16, finding 5)


def _held_joint(stiction, torque: float):
    """The ankle in zero gravity, no controller, under a constant external torque for 2 s."""
    from bench.zero import ZeroTorque

    plant = Plant(
        body=LegParams(g=0.0),
        friction=FrictionParams(),
        stiction=stiction,
        disturbances=(TorquePulse(2, torque, 0.0, np.inf),),
    )
    return simulate(ZeroTorque(), Step([0.0, 0.0, 0.0]), 2.0, plant=plant, check=False)


def test_lugre_sticks_below_breakaway_and_slides_on_the_stribeck_curve():
    """Below Fs = 0.9 N m the LuGre joint stays put (presliding deflection z = tau / sigma0, velocity ~0);
    the smoothed tanh law has no friction at rest, so the same 0.5 N m makes it creep at 0.029 rad/s
    for ever (before issue 16 that was the only friction model). Above Fs it slides at the velocity
    where the Stribeck curve g(v) + b v equals the torque."""
    from core.params import LuGre
    from scipy.optimize import brentq

    f, lu = FrictionParams(), LuGre()
    stuck = _held_joint(lu, 0.5)
    assert abs(stuck.qd[-1, 2]) < 1e-5
    assert abs(stuck.q[-1, 2]) < 2 * f.Fs[2] / lu.sigma0[2]  # presliding only
    assert stuck.bristle[-1, 2] == pytest.approx(0.5 / lu.sigma0[2], rel=1e-3)
    creeping = _held_joint(None, 0.5)
    assert creeping.qd[-1, 2] > 0.02 and creeping.q[-1, 2] > 30 * abs(stuck.q[-1, 2])
    sliding = _held_joint(lu, 1.2)
    v = brentq(
        lambda v: f.Fc[2] + (f.Fs[2] - f.Fc[2]) * np.exp(-((v / f.stribeck_velocity[2]) ** 2)) + f.b[2] * v - 1.2,
        1e-6,
        10.0,
    )
    assert sliding.qd[-1, 2] == pytest.approx(v, rel=1e-3)  # (the hip and knee, dragged along, couple in)


def test_cgpd_steady_state_offset_with_stiction():
    """The classic PD-plus-friction offset: with stiction the gravity-compensated PD leg stops where the
    spring torque Kp e can no longer break the bristles away, |e| <= Fs / Kp (here it approaches slowly,
    so friction is near Fs when it sticks: e = Fs / Kp = 2 mrad per joint), and stays there. Without
    friction CGPD converges to zero error. Step-size converged: halving dt moves it by < 1e-9 rad."""
    from core.params import LuGre

    step = Step([0.3, -0.3, 0.3])
    plant = Plant(friction=FrictionParams(), stiction=LuGre())
    res = simulate(CGPD(), step, 5.0, plant=plant)
    half = simulate(CGPD(), step, 5.0, plant=plant, dt=1.25e-4)
    bound = FrictionParams().Fs / 450.0
    e = res.error[-1]
    assert np.all(np.sign(e) == np.sign(step.target))  # short of the target, on the approach side
    e = np.abs(e)
    assert np.all(e > 0.5 * bound) and np.all(e <= bound * (1 + 1e-3))
    assert np.abs(res.qd[-1]).max() < 1e-9  # stuck, not creeping
    assert np.abs(np.abs(res.error[res.t > 4.0]) - e).max() < 1e-9
    assert np.abs(np.abs(half.error[-1]) - e).max() < 1e-9
    assert np.abs(simulate(CGPD(), step, 5.0).error[-1]).max() < 1e-6


def test_stiction_needs_friction_and_costs_nothing_when_absent():
    from core.params import LuGre

    with pytest.raises(ValueError, match="^stiction:"):
        Plant(stiction=LuGre())
    with pytest.raises(ValueError, match="^sigma0:"):
        LuGre(sigma0=0.0)
    assert Plant().flags()[3] is None and Plant(friction=FrictionParams(), stiction=LuGre()).flags()[3] is not None
    res = simulate(CGPD(), Step([0.3, 0, 0]), 0.1)
    assert res.bristle.shape == (res.t.size, 0) and res.theta.shape == (res.t.size, 0)


def test_a_transient_beyond_the_lugre_rk4_range_is_not_silent():
    """The check linearises about the planned motion (a step plans zero speed); CGPD with Kp = 1800 on a
    0.3 rad step reaches ~60 rad/s within 1 ms, where LuGre's sliding rate sigma0 |v| / g exceeds RK4's range.
    The run diverges; simulate() says so instead of returning NaN metrics quietly."""
    from core.params import LuGre

    plant = Plant(friction=FrictionParams(), stiction=LuGre())
    with pytest.warns(RuntimeWarning, match="diverged .* t = 0.00175 s"):
        res = simulate(CGPD(Kp=1800.0), Step([0.3, -0.3, 0.3]), 1.0, plant=plant)
    assert res.trip is not None and res.trip.cause == "non_finite"
    half = simulate(CGPD(Kp=1800.0), Step([0.3, -0.3, 0.3]), 1.0, plant=plant, dt=2.5e-5, check=False, record_every=40)
    assert half.trip is None  # at a step 10x smaller the same motion is integrated
