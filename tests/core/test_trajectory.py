"""Trajectories: q_d, qd_d, qdd_d mutually consistent, and each shape does what it says."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.clinical import clinical_to_joint, joint_to_clinical
from core.trajectory import GAIT_KEYPOINTS, Gait, MinimumJerk, RomCycle, Sine, Step, Waypoints

H = 1e-5


def central(traj, t, h=H):
    """Central differences of q and qd at times t."""
    qp, qdp, _ = traj.evaluate(t + h)
    qm, qdm, _ = traj.evaluate(t - h)
    return (qp - qm) / (2 * h), (qdp - qdm) / (2 * h)


def assert_derivatives(traj, t, tol=1e-6):
    q, qd, qdd = traj.evaluate(t)
    assert q.shape == qd.shape == qdd.shape == (t.size, 3)
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(qdd))
    num_qd, num_qdd = central(traj, t)
    s1 = max(1.0, float(np.abs(qd).max()))
    s2 = max(1.0, float(np.abs(qdd).max()))
    assert np.abs(num_qd - qd).max() < tol * s1, f"qd vs dq/dt: {np.abs(num_qd - qd).max():.3e}"
    assert np.abs(num_qdd - qdd).max() < tol * s2, f"qdd vs dqd/dt: {np.abs(num_qdd - qdd).max():.3e}"


def away_from(t, knots, margin=1e-3):
    """The times in t farther than ``margin`` from every knot."""
    d = np.min(np.abs(t[:, None] - np.asarray(knots)[None, :]), axis=1)
    return t[d > margin]


# -------------------------------------------------------------------- Step


def test_step():
    traj = Step(target=(0.5, -0.3, 1.2), t0=0.2, initial=(0.1, 0.0, 1.5))
    t = np.array([0.0, 0.1, 0.2, 0.3, 5.0])
    q, qd, qdd = traj.evaluate(t)
    np.testing.assert_array_equal(q[:2], [[0.1, 0.0, 1.5]] * 2)
    np.testing.assert_array_equal(q[2:], [[0.5, -0.3, 1.2]] * 3)
    assert not qd.any() and not qdd.any()
    assert_derivatives(traj, away_from(np.linspace(0, 2, 101), [0.2]))
    # Default: unit hip step at t = 0 (Fig. 4a); scalar call.
    q0, qd0, qdd0 = Step()(0.0)
    np.testing.assert_array_equal(q0, [1.0, 0.0, 0.0])
    assert q0.shape == qd0.shape == qdd0.shape == (3,)


# -------------------------------------------------------------------- Sine


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        dict(amplitude=(0.4, -0.6, 0.2), omega=(1.0, 2.5, 4.0), offset=(0.3, -0.5, 1.57), phase=(0.0, 1.0, -2.0)),
        dict(amplitude=0.3, omega=3.0),
    ],
)
def test_sine_derivatives(kwargs):
    traj = Sine(**kwargs)
    t = np.linspace(0.0, 10.0, 1001)
    assert_derivatives(traj, t)


def test_sine_values():
    traj = Sine(amplitude=(0.4, 0.0, 0.2), omega=(2.0, 1.0, 0.5), offset=(0.1, 0.2, 0.3), phase=(0.0, 0.0, math.pi / 2))
    q, _, _ = traj.evaluate(np.array([0.0, math.pi / 4]))
    np.testing.assert_allclose(q[0], [0.1, 0.2, 0.5], atol=1e-15)
    np.testing.assert_allclose(q[1], [0.5, 0.2, 0.3 + 0.2 * math.cos(math.pi / 8)], atol=1e-15)
    # Default: Simulink's Sine Wave on the hip only.
    q, qd, _ = Sine().evaluate(np.array([math.pi / 2]))
    np.testing.assert_allclose(q[0], [1.0, 0.0, 0.0], atol=1e-15)


@pytest.mark.parametrize(
    "omega, phase",
    [(2.0, 0.3), ((1.0, 2.5, 4.0), (0.0, 1.0, -2.0)), ((1.5, 1.5, 1.5), (0.0, 0.0, 0.1))],
    ids=["shared", "distinct", "shared-omega-distinct-phase"],
)
def test_sine_sample_is_the_closed_form(omega, phase):
    """sample() (the simulator's grid; one sin and cos per instant when the joints share the
    argument, from core.vecmath) equals the closed form per joint to the last bits (vecmath's sin and
    cos are within 2 ulp of the C library's), and evaluate() its columns bit for bit."""
    A, off = np.array([0.4, -0.6, 0.2]), np.array([0.3, -0.5, 1.57])
    traj = Sine(amplitude=A, omega=omega, offset=off, phase=phase)
    t = np.linspace(0.0, 7.0, 501)
    w, ph = np.broadcast_to(omega, 3), np.broadcast_to(phase, 3)
    arg = w * t[:, None] + ph
    expected = np.hstack([off + A * np.sin(arg), A * w * np.cos(arg), -A * w**2 * np.sin(arg)])
    got = traj.sample(t)
    assert got.shape == (501, 9)
    scale = np.hstack([np.abs(A), np.abs(A * w), np.abs(A * w**2)])  # each column's amplitude
    # 2 ulp of sin/cos, plus the argument's rounding (w t + phase is one fused multiply-add here)
    bound = 4 * np.finfo(float).eps * (scale * (1.0 + np.abs(arg).max()) + np.hstack([np.abs(off), np.zeros(6)]))
    worst = np.abs(got - expected) / bound
    assert worst.max() <= 1.0, worst.max()
    q, qd, qdd = traj.evaluate(t)
    np.testing.assert_array_equal(np.hstack([q, qd, qdd]), got)


def test_sine_sample_past_the_vector_range_uses_the_c_library():
    """Arguments past kernels.VEC_TRIG_RANGE take the C library's sin and cos; checked at 1e7 rad. Without
    fused multiply-adds vecmath's reduction is off there by ~7e-10 rad (measured), which this bound catches;
    with them (this project's kernels on an FMA CPU) the reduction stays exact far beyond, so on such a CPU
    this checks the large-argument result, not which path gave it."""
    from core.kernels import VEC_TRIG_RANGE

    traj = Sine(amplitude=(0.4, -0.6, 0.2), omega=2.0)
    centre = 50.0 * VEC_TRIG_RANGE  # 2 rad/s x 5e6 s = 1e7 rad
    t = np.linspace(centre - 5.0, centre + 5.0, 201)
    got = traj.sample(t)
    np.testing.assert_allclose(got[:, 0:3], np.array([0.4, -0.6, 0.2]) * np.sin(2.0 * t)[:, None], rtol=0, atol=1e-15)
    np.testing.assert_allclose(got[:, 3:6], np.array([0.8, -1.2, 0.4]) * np.cos(2.0 * t)[:, None], rtol=0, atol=1e-15)


def test_default_sample_stacks_evaluate():
    """The base-class sample() is [q, qd, qdd] of evaluate() side by side."""
    traj = MinimumJerk((0.0, 0.1, 0.2), (1.0, -0.5, 0.3), 2.0)
    t = np.linspace(-0.5, 2.5, 77)
    np.testing.assert_array_equal(traj.sample(t), np.hstack(traj.evaluate(t)))


# ----------------------------------------------------------- MinimumJerk


def test_minimum_jerk():
    a, b, T, t0 = np.array([0.0, -0.2, 1.5]), np.array([1.0, -1.2, 1.3]), 2.0, 0.5
    traj = MinimumJerk(a, b, T, t0=t0)
    t = np.linspace(-0.5, 3.5, 801)
    assert_derivatives(traj, away_from(t, [t0, t0 + T]))
    q, qd, qdd = traj.evaluate(np.array([-0.5, 0.0, t0, t0 + T / 2, t0 + T, 4.0]))
    np.testing.assert_allclose(q[0], a, atol=1e-15)
    np.testing.assert_allclose(q[1], a, atol=1e-15)
    np.testing.assert_allclose(q[2], a, atol=1e-15)
    np.testing.assert_allclose(q[3], (a + b) / 2, atol=1e-14)
    np.testing.assert_allclose(q[4], b, atol=1e-15)
    np.testing.assert_allclose(q[5], b, atol=1e-15)
    # Rest to rest; the classic peak velocity 15/8 (b - a)/T at mid-move, zero mid-move acceleration.
    assert not qd[[0, 1, 2, 4, 5]].any() and not qdd[[0, 1, 2, 4, 5]].any()
    np.testing.assert_allclose(qd[3], 1.875 * (b - a) / T, atol=1e-14)
    np.testing.assert_allclose(qdd[3], 0.0, atol=1e-13)
    assert traj.duration == pytest.approx(t0 + T)


def test_minimum_jerk_continuous_at_ends():
    """Velocity and acceleration are continuous (zero) where the move starts and stops."""
    traj = MinimumJerk([0, 0, 0], [1, 1, 1], 1.0)
    eps = 1e-7
    _, qd, qdd = traj.evaluate(np.array([eps, 1 - eps]))
    assert np.abs(qd).max() < 1e-11 and np.abs(qdd).max() < 1e-5


def test_minimum_jerk_bad_inputs():
    with pytest.raises(ValueError, match="duration"):
        MinimumJerk([0, 0, 0], [1, 1, 1], 0.0)
    with pytest.raises(ValueError, match="duration"):
        MinimumJerk([0, 0, 0], [1, 1, 1], -1.0)
    with pytest.raises(ValueError, match="duration"):
        MinimumJerk([0, 0, 0], [1, 1, 1], float("nan"))
    with pytest.raises(ValueError, match="start"):
        MinimumJerk([0, 0], [1, 1, 1], 1.0)
    with pytest.raises(ValueError, match="end"):
        MinimumJerk([0, 0, 0], [1, np.nan, 1], 1.0)


# -------------------------------------------------------------- Waypoints


def test_waypoints():
    times = np.array([0.0, 0.7, 1.0, 2.2, 3.0])
    pos = np.array([[0, 0, 0], [0.5, -0.4, 1.0], [0.5, -0.4, 1.0], [-0.2, 0.3, 1.8], [0.1, 0.0, 1.57]], float)
    traj = Waypoints(times, pos)
    t = np.linspace(-0.5, 3.5, 2001)
    assert_derivatives(traj, away_from(t, times))
    q, qd, qdd = traj.evaluate(times)
    np.testing.assert_allclose(q, pos, atol=1e-15)
    assert not qd.any() and not qdd.any()
    # Continuity of position across every knot; held outside the knots.
    eps = 1e-9
    q_lo, _, _ = traj.evaluate(times - eps)
    q_hi, _, _ = traj.evaluate(times + eps)
    assert np.abs(q_lo - pos).max() < 1e-8 and np.abs(q_hi - pos).max() < 1e-8
    q_out, qd_out, _ = traj.evaluate(np.array([-1.0, 10.0]))
    np.testing.assert_allclose(q_out, pos[[0, -1]], atol=1e-15)
    assert not qd_out.any()
    # The hold between 0.7 and 1.0 stays put.
    q_h, qd_h, _ = traj.evaluate(np.linspace(0.7, 1.0, 11))
    np.testing.assert_allclose(q_h, np.repeat(pos[1:2], 11, axis=0), atol=1e-15)
    assert not qd_h.any()
    assert traj.duration == 3.0


def test_waypoints_single_knot():
    traj = Waypoints(np.array([0.0]), np.array([[0.1, 0.2, 0.3]]))
    q, qd, qdd = traj.evaluate(np.array([-1.0, 0.0, 5.0]))
    np.testing.assert_array_equal(q, [[0.1, 0.2, 0.3]] * 3)
    assert not qd.any() and not qdd.any()


@pytest.mark.parametrize(
    "times, positions, field",
    [
        ([0.0, 1.0], np.zeros((3, 3)), "positions"),
        ([0.0, 1.0], np.zeros((2, 2)), "positions"),
        ([], np.zeros((0, 3)), "positions"),
        ([0.0, np.nan], np.zeros((2, 3)), "finite"),
        ([0.0, 1.0], [[0, 0, 0], [0, np.inf, 0]], "finite"),
        ([0.0, 1.0, 0.5], np.zeros((3, 3)), "times"),
    ],
)
def test_waypoints_bad_inputs(times, positions, field):
    with pytest.raises(ValueError, match=field):
        Waypoints(np.asarray(times, float), np.asarray(positions, float))


# --------------------------------------------------------------- RomCycle

LOW = np.array([0.0, -0.1, 1.4])
HIGH = np.array([0.9, -1.2, 1.8])


def test_rom_cycle_reaches_and_holds():
    period, hold, cycles = 4.0, 0.5, 3
    traj = RomCycle(LOW, HIGH, period, cycles=cycles, hold=hold)
    assert traj.duration == pytest.approx(cycles * period)
    move = period / 2 - hold
    for k in range(cycles):
        t0 = k * period
        # high is reached at the end of the first move and held for `hold` s,
        t_hi = np.linspace(t0 + move, t0 + move + hold, 9)
        q, qd, _ = traj.evaluate(t_hi)
        np.testing.assert_allclose(q, np.repeat(HIGH[None], 9, 0), atol=1e-14)
        assert not qd.any()
        # then low at the end of the return move, held likewise.
        t_lo = np.linspace(t0 + 2 * move + hold, t0 + period, 9)
        q, qd, _ = traj.evaluate(t_lo)
        np.testing.assert_allclose(q, np.repeat(LOW[None], 9, 0), atol=1e-14)
        assert not qd.any()
    # Between the holds the leg stays within [low, high] and passes mid-range.
    q, _, _ = traj.evaluate(np.linspace(0, traj.duration, 4001))
    lo, hi = np.minimum(LOW, HIGH), np.maximum(LOW, HIGH)
    assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)
    np.testing.assert_allclose(q.min(0), lo, atol=1e-12)
    np.testing.assert_allclose(q.max(0), hi, atol=1e-12)
    q_mid, _, _ = traj.evaluate(np.array([move / 2]))
    np.testing.assert_allclose(q_mid[0], (LOW + HIGH) / 2, atol=1e-14)


def test_rom_cycle_separate_holds_at_each_end():
    period, hi_hold, lo_hold = 5.0, 1.5, 0.5
    traj = RomCycle(LOW, HIGH, period, cycles=2, hold_high=hi_hold, hold_low=lo_hold)
    move = (period - hi_hold - lo_hold) / 2
    assert traj.duration == pytest.approx(2 * period)
    t = np.linspace(0, traj.duration, 20001)
    q, qd, _ = traj.evaluate(t)
    dt = t[1] - t[0]
    at_high = (np.abs(q - HIGH).max(axis=1) < 1e-12).sum() * dt
    at_low = (np.abs(q - LOW).max(axis=1) < 1e-12).sum() * dt
    assert at_high == pytest.approx(2 * hi_hold, abs=4 * dt) and at_low == pytest.approx(2 * lo_hold, abs=4 * dt)
    q_hi, _, _ = traj.evaluate(np.array([move, move + hi_hold]))
    np.testing.assert_allclose(q_hi, np.stack([HIGH, HIGH]), atol=1e-14)
    with pytest.raises(ValueError, match="^hold_high, hold_low"):
        RomCycle(LOW, HIGH, 2.0, cycles=1, hold_high=1.5, hold_low=0.5)


def test_rom_cycle_derivatives():
    traj = RomCycle(LOW, HIGH, 3.0, cycles=3, hold=0.4, warmup_cycles=2, start=[0.2, 0.0, 1.57], lead_in=1.0)
    t = np.linspace(0, traj.duration, 3001)
    assert_derivatives(traj, away_from(t, traj.times))


def test_rom_cycle_warmup_grows():
    period, warm, cycles = 2.0, 3, 6
    traj = RomCycle(LOW, HIGH, period, cycles=cycles, hold=0.2, warmup_cycles=warm)
    peaks = []
    for k in range(cycles):
        t = np.linspace(k * period, (k + 1) * period, 801)
        q, _, _ = traj.evaluate(t)
        peaks.append(np.abs(q - LOW).max(0))
    peaks = np.array(peaks)
    rng = np.abs(HIGH - LOW)
    for k in range(cycles):
        expected = min(1.0, (k + 1) / (warm + 1)) * rng
        np.testing.assert_allclose(peaks[k], expected, atol=1e-12)
    assert np.all(np.diff(peaks[: warm + 1, 0]) > 0)  # grows during the warm-up
    np.testing.assert_allclose(peaks[warm:], np.repeat(rng[None], cycles - warm, 0), atol=1e-12)


def test_rom_cycle_lead_in():
    start = np.array([0.3, 0.0, 1.57])
    traj = RomCycle(LOW, HIGH, 2.0, cycles=1, start=start, lead_in=1.5)
    q, qd, _ = traj.evaluate(np.array([0.0, 1.5]))
    np.testing.assert_allclose(q[0], start, atol=1e-15)
    np.testing.assert_allclose(q[1], LOW, atol=1e-15)
    assert not qd.any()
    assert traj.duration == pytest.approx(1.5 + 2.0)
    # Default lead-in is half a period; no lead-in when already at low.
    assert RomCycle(LOW, HIGH, 2.0, cycles=1, start=start).duration == pytest.approx(3.0)
    assert RomCycle(LOW, HIGH, 2.0, cycles=1, start=LOW).duration == pytest.approx(2.0)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(period=0.0), "period"),
        (dict(period=-2.0), "period"),
        (dict(period=float("nan")), "period"),
        (dict(hold=-0.1), "hold"),
        (dict(hold=1.0), "hold"),  # 2 hold == period
        (dict(hold=1.5), "hold"),
        (dict(cycles=0), "cycles"),
        (dict(warmup_cycles=-1), "warmup_cycles"),
        (dict(low=[0.0, 0.0]), "low"),
        (dict(high=[0.0, np.nan, 0.0]), "high"),
        (dict(start=[0.0, np.inf, 0.0]), "start"),
    ],
)
def test_rom_cycle_bad_inputs(kwargs, field):
    args = dict(low=LOW, high=HIGH, period=2.0, cycles=2)
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        RomCycle(args.pop("low"), args.pop("high"), args.pop("period"), **args)


# ------------------------------------------------------------------- Gait


def gait_knots(period, t_end):
    pct = np.unique(np.concatenate([GAIT_KEYPOINTS[n][0] for n in GAIT_KEYPOINTS] + [[100]]))
    base = pct / 100.0 * period
    return np.concatenate([base + k * period for k in range(-1, int(t_end / period) + 2)])


def test_gait_derivatives():
    # A cubic spline's third derivative jumps at its knots, so central differences
    # of qdd are O(h) there: check away from the knots.
    for traj in (Gait(), Gait(period=6.0, scale=0.6)):
        t = np.linspace(-1.0, 2.5 * traj.period, 3001)
        assert_derivatives(traj, away_from(t, gait_knots(traj.period, t[-1])))


def test_gait_periodic():
    traj = Gait(period=5.0)
    t = np.linspace(0.0, 5.0, 401)
    for k in (1, 2, -1):
        a = traj.evaluate(t)
        b = traj.evaluate(t + k * traj.period)
        for x, y in zip(a, b):
            np.testing.assert_allclose(x, y, atol=1e-9)
    # Smooth across the period boundary (periodic spline: C2).
    eps = 1e-7
    lo = traj.evaluate(np.array([traj.period - eps]))
    hi = traj.evaluate(np.array([traj.period + eps]))
    for x, y, tol in zip(lo, hi, (1e-6, 1e-5, 1e-3)):
        assert np.abs(x - y).max() < tol


def test_gait_keypoints():
    period = 4.0
    traj = Gait(period=period)
    for j, name in enumerate(("hip", "knee", "ankle")):
        pct, deg = GAIT_KEYPOINTS[name]
        t = np.asarray(pct, float) / 100.0 * period
        q, _, _ = traj.evaluate(t)
        clin = np.zeros((len(pct), 3))
        clin[:, j] = np.radians(deg)
        expected_q = clinical_to_joint(clin)[:, j]
        np.testing.assert_allclose(q[:, j], expected_q, atol=1e-12)
        np.testing.assert_allclose(np.degrees(joint_to_clinical(q)[:, j]), deg, atol=1e-9)


def test_gait_clinical_signs():
    """Knee flexion is -theta2 and ankle dorsiflexion theta3 - pi/2 (docs/design.md)."""
    q, qd, qdd = Gait().evaluate(np.linspace(0, 4, 201))
    clin_deg = np.degrees(joint_to_clinical(q))
    assert clin_deg[:, 1].max() > 55 and np.all(q[:, 1] < 0.2)  # knee flexes up to ~60 deg, theta2 <= ~0
    assert np.all(np.abs(q[:, 2] - np.pi / 2) < np.radians(25))  # ankle near 90 deg to the shank


def test_gait_scale_shrinks_excursion():
    full_, half = Gait(period=4.0), Gait(period=4.0, scale=0.5)
    for j, name in enumerate(("hip", "knee", "ankle")):
        pct, _ = GAIT_KEYPOINTS[name]
        t = np.asarray(pct, float) / 100.0 * 4.0
        qf, _, _ = full_.evaluate(t)
        qh, _, _ = half.evaluate(t)
        np.testing.assert_allclose(np.diff(qh[:, j]), 0.5 * np.diff(qf[:, j]), atol=1e-12)
    t = np.linspace(0, 4, 801)
    qf, _, _ = full_.evaluate(t)
    qh, _, _ = half.evaluate(t)
    np.testing.assert_allclose(np.ptp(qh, 0), 0.5 * np.ptp(qf, 0), rtol=1e-9)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(period=0.0), "period"),
        (dict(period=-1.0), "period"),
        (dict(period=float("nan")), "period"),
        (dict(scale=0.0), "scale"),
        (dict(scale=1.5), "scale"),
        (dict(scale=float("nan")), "scale"),
    ],
)
def test_gait_bad_inputs(kwargs, field):
    with pytest.raises(ValueError, match=field):
        Gait(**kwargs)


# ------------------------------------------------------- Step/Sine inputs


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: Step(target=(1.0, 2.0)), "target"),
        (lambda: Step(target=(1.0, np.nan, 0.0)), "target"),
        (lambda: Step(initial=(np.inf, 0.0, 0.0)), "initial"),
        (lambda: Sine(amplitude=(1.0, 0.0)), "amplitude"),
        (lambda: Sine(omega=np.nan), "omega"),
        (lambda: Sine(offset=(0, 0, 0, 0)), "offset"),
        (lambda: Sine(phase=(0.0, np.inf, 0.0)), "phase"),
    ],
)
def test_step_sine_bad_inputs(make, field):
    """Bad vectors raise ValueError naming the field (at construction or, at the latest, first use)."""
    with pytest.raises(ValueError, match=field):
        make().evaluate(np.array([0.0, 1.0]))
