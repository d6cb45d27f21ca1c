"""core.metrics on synthetic records with known answers (no simulation involved)."""

from __future__ import annotations

import numpy as np
import pytest

from core.metrics import evaluate, per_repetition
from core.simulate import SimulationResult

DT = 1e-3


def make_result(t, q, q_ref, *, qd=None, tau=None, tau_joint=None, voltage=None, current=None) -> SimulationResult:
    """A SimulationResult from per-joint curves (1-D inputs go on the hip, the other joints hold 0)."""
    t = np.asarray(t, dtype=float)

    def cols(a):
        if a is None:
            return np.zeros((t.size, 3))
        a = np.asarray(a, dtype=float)
        if a.ndim == 1:
            a = np.column_stack([a, np.zeros_like(a), np.zeros_like(a)])
        return a

    q, q_ref = cols(q), cols(q_ref)
    qd = cols(qd) if qd is not None else np.gradient(q, t, axis=0)
    return SimulationResult(
        t=t,
        q=q,
        qd=qd,
        q_ref=q_ref,
        qd_ref=np.gradient(q_ref, t, axis=0),
        qdd_ref=np.zeros_like(q),
        tau=cols(tau),
        tau_joint=cols(tau_joint),
        current=cols(current),
        voltage=cols(voltage),
        theta=np.zeros((t.size, 0)),
        dt=DT,
    )


def grid(T: float, dt: float = DT) -> np.ndarray:
    return np.arange(int(round(T / dt)) + 1) * dt


def second_order_step(t, zeta: float, wn: float) -> np.ndarray:
    """Unit-step response of wn^2 / (s^2 + 2 zeta wn s + wn^2)."""
    wd = wn * np.sqrt(1 - zeta**2)
    return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * t))


# ------------------------------------------------------------------ integrals


def test_ise_iae_itae_of_exponential_error():
    """e = e^{-t}: ISE = 1/2, IAE = 1, ITAE = 1 (over a long window)."""
    t = grid(30.0)
    m = evaluate(make_result(t, 1.0 - np.exp(-t), np.ones_like(t)))
    assert m.ise[0] == pytest.approx(0.5, rel=1e-6)
    assert m.iae[0] == pytest.approx(1.0, rel=1e-6)
    assert m.itae[0] == pytest.approx(1.0, rel=1e-6)
    assert m.ise[1] == 0.0 and m.ise[2] == 0.0
    assert m.max_error[0] == pytest.approx(1.0)
    assert m.rms_error[0] == pytest.approx(np.sqrt(np.mean(np.exp(-2 * t))), rel=1e-12)


def test_ise_finite_window_and_sign_independent():
    """Over [0, T] ISE = (1 - e^{-2T}) / 2; the sign of e does not matter, the window does (t_start)."""
    t = grid(1.0)
    up = evaluate(make_result(t, 1.0 - np.exp(-t), np.ones_like(t)))
    down = evaluate(make_result(t, -1.0 + np.exp(-t), -np.ones_like(t)))
    assert up.ise[0] == pytest.approx((1 - np.exp(-2.0)) / 2, rel=1e-6)
    assert down.ise[0] == pytest.approx(up.ise[0], rel=1e-12)
    late = evaluate(make_result(t, 1.0 - np.exp(-t), np.ones_like(t)), t_start=0.5)
    assert late.ise[0] == pytest.approx((np.exp(-1.0) - np.exp(-2.0)) / 2, rel=1e-5)
    # ITAE counts time from t_start.
    s = t[t >= 0.5]
    assert late.itae[0] == pytest.approx(np.trapezoid((s - 0.5) * np.exp(-s), s), rel=1e-12)
    assert late.itae[0] == pytest.approx(np.exp(-0.5) - 1.5 * np.exp(-1.0), rel=1e-5)  # ∫_0.5^1 (t-0.5) e^-t dt


# ------------------------------------------------------------------ set-point metrics


def test_first_order_step_rise_settling_and_no_overshoot():
    """q = 1 - e^{-t}: rise 10-90 % = ln 9, 2 % settling = ln 50, no overshoot."""
    t = grid(10.0)
    m = evaluate(make_result(t, 1.0 - np.exp(-t), np.ones_like(t)))
    assert m.overshoot[0] == 0.0
    assert m.rise_time[0] == pytest.approx(np.log(9.0), abs=2 * DT)
    assert m.settling_time[0] == pytest.approx(np.log(50.0), abs=2 * DT)


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
@pytest.mark.parametrize("amplitude", [1.0, -0.6, 2.5])
def test_underdamped_step_overshoot_percent(zeta, amplitude):
    """Overshoot of a 2nd-order step = 100 exp(-pi zeta / sqrt(1 - zeta^2)) %, either direction and scale."""
    t = grid(12.0, 2e-4)
    y = amplitude * second_order_step(t, zeta, 5.0)
    m = evaluate(make_result(t, y, np.full_like(t, amplitude)))
    expected = 100 * np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2))
    assert m.overshoot[0] == pytest.approx(expected, rel=1e-4)


def test_overshoot_and_rise_from_non_zero_start():
    """Delta = q_d(end) - q(0): a move from 0.5 to 1.5 that peaks at 1.7 overshoots 20 %."""
    t = grid(5.0)
    y = 0.5 + 1.0 * second_order_step(t, 0.456, 4.0)
    m = evaluate(make_result(t, y, np.full_like(t, 1.5)))
    peak = (y.max() - 1.5) / 1.0 * 100
    assert peak == pytest.approx(20.0, abs=0.2)
    assert m.overshoot[0] == pytest.approx(peak, rel=1e-9)
    i10 = np.argmax(y - 0.5 >= 0.1)
    i90 = np.argmax(y - 0.5 >= 0.9)
    assert m.rise_time[0] == pytest.approx(t[i90] - t[i10], abs=1e-12)


def test_settling_time_two_percent_band_of_damped_oscillation():
    """Settling = the last time |e| leaves 2 % of the step, found independently on a fine grid."""
    t = grid(8.0, 1e-4)
    y = second_order_step(t, 0.3, 6.0)
    m = evaluate(make_result(t, y, np.ones_like(t)))
    outside = np.nonzero(np.abs(1 - y) > 0.02)[0]
    assert m.settling_time[0] == pytest.approx(t[outside[-1]], abs=2e-4)
    # Classic estimate 4 / (zeta wn) brackets it.
    assert 0.5 * 4 / (0.3 * 6) < m.settling_time[0] < 1.5 * 4 / (0.3 * 6)
    # A 5 % band settles earlier.
    assert evaluate(make_result(t, y, np.ones_like(t)), band=0.05).settling_time[0] < m.settling_time[0]


def test_no_rise_when_the_response_never_gets_there():
    """Rise and settling time are NaN ("not settled") when the response is still outside the band at the
    end of the window. Before issue 16 settling was reported as the window's length (3 s here; CGPD's
    sine "transient" as 10.000 s), which reads like a measured time: this test failed."""
    t = grid(3.0)
    y = 0.5 * (1 - np.exp(-3 * t))
    m = evaluate(make_result(t, y, np.ones_like(t)))
    assert np.isnan(m.rise_time[0])
    assert np.isnan(m.settling_time[0])
    assert m.steady_state_error[0] == pytest.approx(0.5, rel=1e-3)
    # A lagging tracker (CGPD on the sine: e = 0.111 rad for ever) never settles either.
    lag = make_result(t, np.sin(t - 0.111), np.sin(t))
    assert np.isnan(evaluate(lag).settling_time[0])
    # Entering the band for good one sample before the end is settled, at that sample.
    z = np.where(t < t[-2], 0.5, 1.0)
    assert evaluate(make_result(t, z, np.ones_like(t))).settling_time[0] == pytest.approx(t[-2])


# ------------------------------------------------------------------ against python-control's step_info


def _lti_step(num, den, T):
    import control

    resp = control.step_response(control.tf(num, den), T)
    return resp.time, np.squeeze(resp.outputs)


@pytest.mark.parametrize(
    "num, den",
    [
        ([25.0], [1.0, 3.0, 25.0]),  # zeta = 0.3
        ([25.0], [1.0, 6.0, 25.0]),  # zeta = 0.6
        ([25.0], [1.0, 9.0, 25.0]),  # zeta = 0.9
        ([4.0], [1.0, 4.0]),  # first order
        ([2.0, 25.0], [1.0, 5.0, 25.0]),  # with a zero
    ],
    ids=["z0.3", "z0.6", "z0.9", "first-order", "zero"],
)
@pytest.mark.parametrize("final_value", [False, True])
def test_step_metrics_agree_with_python_control_without_steady_state_error(num, den, final_value):
    """python-control simulates the response and computes step_info independently; with no steady-state
    error, reference and final value coincide and so do the metrics (to one sample)."""
    import control

    T = np.linspace(0.0, 8.0, 16001)
    t, y = _lti_step(num, den, T)
    info = control.step_info(y, t)
    for fv in (final_value,):
        m = evaluate(make_result(t, y, np.ones_like(t)), final_value=fv)
        assert m.overshoot[0] == pytest.approx(info["Overshoot"], abs=1e-3)
        assert m.rise_time[0] == pytest.approx(info["RiseTime"], abs=2 * (t[1] - t[0]))
        assert m.settling_time[0] == pytest.approx(info["SettlingTime"], abs=2 * (t[1] - t[0]))


def test_step_metrics_with_an_offset_state_the_defined_difference():
    """A response resting 5 % short of its reference (0.95 x a zeta = 0.515 second-order step). Against the
    reference (our default) the overshoot is (peak - 1) / 1 = 9.4 % and the response never enters the 2 %
    band around 1: not settled. Against its final value, like python-control's step_info, it overshoots
    (peak - 0.95) / 0.95 = 15.2 % and settles in 1.36 s; final_value=True reproduces step_info exactly."""
    import control

    T = np.linspace(0.0, 10.0, 20001)
    t, y = _lti_step([0.95 * 36.0], [1.0, 2 * 0.515 * 6.0, 36.0], T)
    info = control.step_info(y, t)
    peak = y.max()
    ref = evaluate(make_result(t, y, np.ones_like(t)))
    fin = evaluate(make_result(t, y, np.ones_like(t)), final_value=True)
    assert info["Overshoot"] == pytest.approx(15.2, abs=0.1)
    assert info["SettlingTime"] == pytest.approx(1.36, abs=0.05)
    assert ref.overshoot[0] == pytest.approx(100 * (peak - 1.0), rel=1e-9)
    assert ref.overshoot[0] == pytest.approx(9.4, abs=0.1)
    assert np.isnan(ref.settling_time[0]) and np.isnan(ref.rise_time[0])
    assert fin.overshoot[0] == pytest.approx(info["Overshoot"], abs=1e-3)
    assert fin.settling_time[0] == pytest.approx(info["SettlingTime"], abs=2 * (t[1] - t[0]))
    assert fin.rise_time[0] == pytest.approx(info["RiseTime"], abs=2 * (t[1] - t[0]))
    # The defined relation between the two: same peak, different targets.
    assert 1 + ref.overshoot[0] / 100 == pytest.approx(0.95 * (1 + fin.overshoot[0] / 100), rel=1e-3)


def test_steady_state_error_is_mean_abs_error_of_last_tenth():
    t = grid(10.0)
    y = 0.95 - 0.95 * np.exp(-5 * t)  # settles 0.05 short
    wobble = 0.01 * np.sin(40 * t)  # zero mean, but |.| counts
    drift = -0.02 * t  # error growing linearly: the window matters
    q = np.column_stack([y, -0.2 + wobble, drift])
    q_ref = np.column_stack([np.ones_like(t), np.full_like(t, -0.2), np.zeros_like(t)])
    m = evaluate(make_result(t, q, q_ref))
    assert m.steady_state_error[2] == pytest.approx(0.02 * 9.5, rel=1e-9)  # mean over [9, 10] s
    tail = t >= 9.0
    assert m.steady_state_error[0] == pytest.approx(np.mean(np.abs(1.0 - y[tail])), rel=1e-12)
    assert m.steady_state_error[0] == pytest.approx(0.05, rel=1e-6)
    assert m.steady_state_error[1] == pytest.approx(0.01 * 2 / np.pi, rel=2e-2)


def test_joint_without_a_step_has_zero_overshoot_and_nan_rise():
    t = grid(2.0)
    q = np.column_stack([1 - np.exp(-3 * t), 0.3 + 0.01 * np.exp(-t), np.zeros_like(t)])
    q_ref = np.column_stack([np.ones_like(t), np.full_like(t, 0.3), np.zeros_like(t)])
    m = evaluate(make_result(t, q, q_ref))
    assert m.overshoot[1] == 0.0 and m.overshoot[2] == 0.0
    assert np.isnan(m.rise_time[1])


# ------------------------------------------------------------------ moving reference


def test_moving_reference_overshoot_and_rise_are_nan_settling_uses_range():
    """A sine: overshoot/rise have no meaning (NaN); settling uses 2 % of the peak-to-peak range."""
    t = grid(10.0)
    ref = np.sin(t)
    err = 0.5 * np.exp(-t)
    m = evaluate(make_result(t, ref - err, ref))
    assert np.isnan(m.overshoot[0]) and np.isnan(m.rise_time[0])
    band = 0.02 * np.ptp(ref)  # = 0.04 rad
    assert m.settling_time[0] == pytest.approx(np.log(0.5 / band), abs=2 * DT)
    assert m.ise[0] == pytest.approx(0.25 * 0.5 * (1 - np.exp(-20.0)), rel=1e-6)
    d = m.as_dict()
    assert d["overshoot"][0] is None and d["rise_time"][0] is None
    assert d["ise"][0] == pytest.approx(m.ise[0])
    assert isinstance(d["settling_time"][0], float)


def test_step_reference_in_the_middle_of_the_record_is_moving():
    """A reference that changes during the record is not a set-point (overshoot NaN)."""
    t = grid(4.0)
    ref = np.where(t >= 1.0, 1.0, 0.0)
    m = evaluate(make_result(t, ref * (1 - np.exp(-5 * (t - 1).clip(0))), ref))
    assert np.isnan(m.overshoot[0])
    # ... but evaluated from the change on, it is one.
    m2 = evaluate(make_result(t, ref * (1 - np.exp(-5 * (t - 1).clip(0))), ref), t_start=1.0)
    assert m2.overshoot[0] == 0.0
    assert m2.rise_time[0] == pytest.approx(np.log(9.0) / 5, abs=2 * DT)


# ------------------------------------------------------------------ torque and energy


def test_torque_and_energy():
    """tau_joint = 2 N m, qd = sin t over one period: mechanical energy ∫|tau qd| = 8 J; electrical ∫|u i|."""
    t = grid(2 * np.pi, 1e-4)
    t[-1] = 2 * np.pi
    qd = np.sin(t)
    tau_cmd = np.column_stack([3 * np.cos(t), np.full_like(t, -4.0), np.zeros_like(t)])
    tau_joint = np.column_stack([np.full_like(t, 2.0), np.full_like(t, -4.0), np.zeros_like(t)])
    volts = np.column_stack([np.full_like(t, 12.0), 24 * np.sin(t), np.zeros_like(t)])
    amps = np.column_stack([np.full_like(t, 1.5), np.sin(t), np.zeros_like(t)])
    qd3 = np.column_stack([qd, qd, np.zeros_like(t)])
    r = make_result(
        t, 1 - np.cos(t), np.zeros_like(t), qd=qd3, tau=tau_cmd, tau_joint=tau_joint, voltage=volts, current=amps
    )
    m = evaluate(r)
    assert m.energy[0] == pytest.approx(8.0, rel=1e-6)
    assert m.energy[1] == pytest.approx(16.0, rel=1e-6)
    assert m.energy[2] == 0.0
    assert m.electrical_energy[0] == pytest.approx(18.0 * 2 * np.pi, rel=1e-6)
    assert m.electrical_energy[1] == pytest.approx(24 * np.pi, rel=1e-6)  # ∫ 24 sin^2
    assert m.peak_torque[0] == pytest.approx(3.0, rel=1e-6)  # commanded, not delivered
    assert m.peak_torque[1] == 4.0
    assert m.rms_torque[0] == pytest.approx(3 / np.sqrt(2), rel=1e-3)
    assert m.rms_torque[1] == pytest.approx(4.0)


def test_energy_counts_both_directions():
    """Motoring and braking both cost: ∫|tau qd|, not ∫ tau qd (which would be 0 here)."""
    t = grid(2 * np.pi, 1e-4)
    t[-1] = 2 * np.pi
    qd = np.column_stack([np.sin(t), np.zeros_like(t), np.zeros_like(t)])
    tj = np.column_stack([np.full_like(t, 5.0), np.zeros_like(t), np.zeros_like(t)])
    m = evaluate(make_result(t, 1 - np.cos(t), np.zeros_like(t), qd=qd, tau_joint=tj))
    assert m.energy[0] == pytest.approx(20.0, rel=1e-6)


# ------------------------------------------------------------------ validation


def test_bad_arguments():
    t = grid(1.0)
    r = make_result(t, t, np.ones_like(t))
    for band in (0.0, 1.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="^band:"):
            evaluate(r, band=band)
    with pytest.raises(ValueError, match="^t_start:"):
        evaluate(r, t_start=2.0)


# ------------------------------------------------------------------ per repetition


def test_per_repetition_statistics():
    """Repetition k has a constant error (k + 1) cm and amplitude (k + 1) / 10 rad; incomplete ones are dropped."""
    P = 2.0
    t = grid(3.5 * P)
    k = np.minimum((t // P).astype(int), 3)
    amp = (k + 1) / 10.0
    ref = amp * np.sin(2 * np.pi * t / P)
    err = 0.01 * (k + 1)
    q = np.column_stack([ref - err, 0.5 * ref, np.zeros_like(t)])
    q_ref = np.column_stack([ref, 0.5 * ref, np.zeros_like(t)])
    tau = np.column_stack([(k + 1) * 3.0 * np.cos(t), np.zeros_like(t), np.zeros_like(t)])
    reps = per_repetition(make_result(t, q, q_ref, tau=tau), P)
    assert len(reps) == 3
    for i, rep in enumerate(reps):
        assert rep["max_error"][0] == pytest.approx(0.01 * (i + 1), rel=1e-9)
        assert rep["rms_error"][0] == pytest.approx(0.01 * (i + 1), rel=1e-9)
        assert rep["max_error"][1] == 0.0
        assert rep["rom"][0] == pytest.approx(2 * (i + 1) / 10.0, rel=1e-5)
        assert rep["rom"][1] == pytest.approx((i + 1) / 10.0, rel=1e-5)
        m = (t >= i * P) & (t < (i + 1) * P)
        assert rep["peak_torque"][0] == pytest.approx(np.abs(tau[m, 0]).max(), rel=1e-12)
    # With a start offset the windows shift: [1, 3), [3, 5), [5, 7).
    shifted = per_repetition(make_result(t, q, q_ref, tau=tau), P, start=1.0)
    assert len(shifted) == 3
    assert shifted[0]["max_error"][0] == pytest.approx(0.02)
    assert shifted[2]["max_error"][0] == pytest.approx(0.04)
    with pytest.raises(ValueError, match="^period:"):
        per_repetition(make_result(t, q, q_ref), 0.0)


def test_streaming_metrics_skip_non_finite_and_survive_a_state_round_trip():
    from core.metrics import StreamingMetrics

    t = np.arange(6) * 0.01
    e = np.full((6, 3), 0.1)
    tau = np.ones((6, 3))
    e[2, 1] = np.nan  # a non-finite sample is skipped, not counted as zero
    a = StreamingMetrics()
    a.update(t[:3], e[:3], tau[:3])
    b = StreamingMetrics.from_state(a.state())
    b.update(t[3:], e[3:], tau[3:])
    assert b.n == 5
    np.testing.assert_allclose(b.rms_error, 0.1)
    # the skipped row's spacing is carried by the next sample: weights 0.01 0.01 0.02 0.01 0.01
    np.testing.assert_allclose(b.ise, 0.1**2 * 0.06)
