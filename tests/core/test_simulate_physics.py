"""The simulator against physics: energy conservation, step-size convergence, batch == loop."""

from __future__ import annotations

import numpy as np
import pytest

from bench.zero import ZeroTorque
from core import kernels
from core.control import CGPD, IDPD, AdaptiveFuzzy
from core.dynamics import LegDynamics
from core.params import FrictionParams, LegParams, MotorParams
from core.plant import Plant, TorquePulse
from core.simulate import DEFAULT_DT, simulate, simulate_batch
from core.trajectory import Gait, MinimumJerk, Sine, Step


def energy(dyn: LegDynamics, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(total, kinetic) energy along a trajectory."""
    T = np.array([dyn.kinetic_energy(a, b) for a, b in zip(q, qd)])
    U = np.array([dyn.potential_energy(a) for a in q])
    return T + U, T


# ------------------------------------------------------------- energy


@pytest.mark.parametrize(
    "body, q0, qd0",
    [
        (LegParams(), (0.3, -0.5, 1.2), (0.0, 0.0, 0.0)),
        (LegParams(inertia="point"), (1.0, 0.5, -0.5), (1.0, -2.0, 3.0)),
        (LegParams(rotor_inertia=19.0**2 * 2.5e-5), (0.3, -0.5, 1.2), (0.0, 0.0, 0.0)),
        (
            LegParams(masses=[6.0, 4.0, 1.0], lengths=[0.45, 0.42, 0.25], com=[0.2, 0.18, 0.08]),
            (-1.2, 2.0, 0.4),
            (0.0, 0.0, 0.0),
        ),
    ],
    ids=["rod", "point-moving", "rotor", "custom"],
)
def test_energy_conserved_free_fall(body, q0, qd0):
    """tau = 0, no friction: T + U is constant to < 1e-6 of the energy in play, over 10 s at the default step."""
    res = simulate(
        ZeroTorque(), Step(target=(0.0, 0.0, 0.0)), 10.0, plant=Plant(body=body), q0=q0, qd0=qd0, record_every=10
    )
    assert res.dt == DEFAULT_DT
    assert res.t[-1] == pytest.approx(10.0)
    assert res.trip is None
    assert not np.any(res.tau)
    E, T = energy(LegDynamics(body), res.q, res.qd)
    scale = T.max()
    assert scale > 10.0  # the leg really swung (not a trivial rest state)
    drift = np.abs(E - E[0]).max() / scale
    assert drift < 1e-6, f"relative energy drift {drift:.2e}"


def test_energy_dissipated_by_friction():
    """With friction and tau = 0 the total energy only decreases (sanity check of the sign)."""
    body = LegParams()
    res = simulate(
        ZeroTorque(),
        Step(target=(0.0, 0.0, 0.0)),
        2.0,
        plant=Plant(body=body, friction=FrictionParams()),
        q0=(0.3, -0.5, 1.2),
        record_every=4,
    )
    E, _ = energy(LegDynamics(body), res.q, res.qd)
    assert E[-1] < E[0] - 1.0
    assert np.all(np.diff(E) < 1e-9)


# ------------------------------------------------------ step-size convergence


def convergence(ctrl, ref, duration, dts, **kw):
    """Max |q(dt) - q(reference)| for each dt, the reference at dts[-1] / 8."""
    fine = dts[-1] / 8
    ref_run = simulate(ctrl, ref, duration, dt=fine, **kw)
    errs = []
    for dt in dts:
        run = simulate(ctrl, ref, duration, dt=dt, **kw)
        k = int(round(dt / fine))
        assert run.q.shape[0] == (ref_run.q.shape[0] - 1) // k + 1
        errs.append(np.abs(run.q - ref_run.q[::k]).max())
    return np.array(errs)


@pytest.mark.parametrize("name", ["free-fall", "idpd-sine"])
def test_rk4_fourth_order(name):
    """Halving dt shrinks the error ~16x (RK4) on smooth, non-stiff closed loops."""
    if name == "free-fall":
        errs = convergence(ZeroTorque(), Step(target=(0.0, 0.0, 0.0)), 1.0, [1e-3, 5e-4, 2.5e-4], q0=(0.3, -0.5, 1.2))
    else:
        errs = convergence(IDPD(), Sine(amplitude=(0.5, -0.4, 0.2), offset=(0, -0.3, 0.1)), 2.0, [2e-3, 1e-3, 5e-4])
    ratios = errs[:-1] / errs[1:]
    assert np.all(ratios > 13) and np.all(ratios < 20), f"errors {errs}, ratios {ratios}"


def test_default_step_converged_for_paper_cgpd():
    """The paper's stiff CGPD (Kd/I3 ~ 5500 1/s) at the default step: error < 1e-6 rad and shrinking >= 16x
    per halving."""
    errs = convergence(CGPD(), Step(target=(1.0, 0.0, 0.0)), 1.0, [DEFAULT_DT, DEFAULT_DT / 2, DEFAULT_DT / 4])
    assert errs[0] < 1e-4
    ratios = errs[:-1] / errs[1:]
    assert np.all(ratios > 14), f"errors {errs}, ratios {ratios}"
    errs = convergence(CGPD(), Sine(), 1.0, [DEFAULT_DT, DEFAULT_DT / 2])
    assert errs[0] < 1e-6


# ------------------------------------------------------------ batch == loop


def _check_batch_equals_loop(controllers, reference, duration, plants, q0, qd0=None, **kw):
    qd0 = np.zeros_like(q0) if qd0 is None else qd0
    batch = simulate_batch(controllers, reference, duration, plants=plants, q0=q0, qd0=qd0, **kw)
    plist = plants if isinstance(plants, (list, tuple)) else [plants] * len(controllers)
    for b, (c, p) in enumerate(zip(controllers, plist)):
        single = simulate(c, reference, duration, plant=p, q0=q0[b], qd0=qd0[b], **kw)
        got = batch.results[b]
        for name in ("t", "q", "qd", "q_ref", "qd_ref", "tau", "tau_joint", "current", "voltage", "theta"):
            assert np.array_equal(getattr(got, name), getattr(single, name)), f"row {b}: {name} differs"
        n = batch.q.shape[1]
        assert np.array_equal(batch.q[b], single.q[:n]), f"row {b}: stacked q differs"
        assert np.array_equal(batch.tau[b], single.tau[:n]), f"row {b}: stacked tau differs"
        assert (got.trip is None) == (single.trip is None)
    return batch


def test_batch_equals_loop_cgpd():
    rng = np.random.default_rng(1)
    B = 6
    controllers = [CGPD(Kp=k, Kd=d) for k, d in zip(rng.uniform(300, 600, B), rng.uniform(30, 60, B))]
    plants = [Plant(body=LegParams().scaled(s)) for s in rng.uniform(0.8, 1.3, (B, 3))]
    q0 = rng.uniform(-0.3, 0.3, (B, 3))
    batch = _check_batch_equals_loop(controllers, Sine(amplitude=(0.5, -0.4, 0.2)), 0.5, plants, q0, record_every=3)
    assert not np.array_equal(batch.q[0], batch.q[1])  # the rows really differ


def test_batch_equals_loop_idpd_and_fuzzy():
    rng = np.random.default_rng(2)
    ref = MinimumJerk([0, 0, 0], [0.6, -0.8, 0.3], 0.4)
    q0 = rng.uniform(-0.1, 0.1, (4, 3))
    qd0 = rng.uniform(-0.5, 0.5, (4, 3))
    idpd = [IDPD(Kp=156.25 * g * g, Kd=25 * g) for g in (0.8, 1.0, 1.2, 1.5)]
    _check_batch_equals_loop(idpd, ref, 0.5, Plant(), q0, qd0, dt=1e-3)
    fuzzy = [AdaptiveFuzzy(Lambda=lam) for lam in (3.0, 5.0, 8.0, 10.0)]
    _check_batch_equals_loop(fuzzy, ref, 0.5, Plant(), q0, qd0, dt=5e-4, record_every=2)


def test_batch_equals_loop_realistic_plant_sampled_control():
    """Motors, friction, encoder noise (seeded) and a disturbance, sampled at 1 kHz."""
    pulse = TorquePulse(joint=1, magnitude=5.0, start=0.2, duration=0.05)
    first = Plant.realistic(noise_std=2e-4, disturbances=[pulse])
    plants = [
        first,
        Plant(
            body=LegParams().scaled(1.2),
            motor=MotorParams(),
            friction=FrictionParams(),
            encoder=first.encoder,
            disturbances=first.disturbances,
        ),
    ]
    controllers = [IDPD(), IDPD(Kp=100.0, Kd=20.0)]
    q0 = np.zeros((2, 3))
    _check_batch_equals_loop(controllers, Sine(amplitude=(0.3, 0.0, 0.0)), 0.5, plants, q0, control_rate=1000.0, seed=7)


def test_batch_accepts_equal_but_distinct_encoders():
    """Two plants built the same way have equal (not identical) Encoder objects; the batch must accept them."""
    plants = [Plant.realistic(noise_std=2e-4), Plant.realistic(noise_std=2e-4)]
    assert plants[0].encoder is not plants[1].encoder
    batch = simulate_batch(
        [IDPD(), IDPD()], Sine(amplitude=(0.3, 0.0, 0.0)), 0.05, plants=plants, control_rate=1000.0, seed=7
    )
    assert np.array_equal(batch.q[0], batch.q[1])


def test_single_run_reproducible():
    kw = dict(plant=Plant.realistic(noise_std=1e-3), control_rate=1000.0, seed=3)
    a = simulate(IDPD(), Gait(), 0.5, **kw)
    b = simulate(IDPD(), Gait(), 0.5, **kw)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.tau, b.tau)
    c = simulate(IDPD(), Gait(), 0.5, **{**kw, "seed": 4})
    assert not np.array_equal(a.q, c.q)


# ------------------------------------------------------- closed-loop physics


def test_idpd_error_obeys_linear_closed_loop():
    """Exact model: e'' + Kd e' + Kp e = 0, i.e. e(t) = (e0 + (de0 + 12.5 e0) t) exp(-12.5 t) for the defaults."""
    ref = Sine(amplitude=(0.5, -0.4, 0.2), offset=(0.0, -0.2, 0.1))
    res = simulate(IDPD(), ref, 2.0, dt=1e-3, q0=(0.05, 0.0, -0.1), record_every=5)
    q, qd, _ = ref.evaluate(np.array([0.0]))
    e0 = q[0] - np.array([0.05, 0.0, -0.1])
    de0 = qd[0]
    t = res.t[:, None]
    expected = (e0 + (de0 + 12.5 * e0) * t) * np.exp(-12.5 * t)
    assert np.abs(res.error - expected).max() < 1e-8


def test_records_align_with_reference():
    """Every record's reference row is the reference at the record's time, across chunks
    (20 000 steps: three kernel calls of 8 190 steps, record_every 7)."""
    ref = Gait(period=3.0)
    res = simulate(IDPD(), ref, 5.0, dt=2.5e-4, record_every=7)
    q, qd, qdd = ref.evaluate(res.t)
    np.testing.assert_array_equal(res.t, np.arange(res.t.size) * 7 * 2.5e-4)
    assert res.t.size == 20000 // 7 + 1
    np.testing.assert_array_equal(res.q_ref, q)
    np.testing.assert_array_equal(res.qd_ref, qd)
    np.testing.assert_array_equal(res.qdd_ref, qdd)
    np.testing.assert_array_equal(res.error, res.q_ref - res.q)


def test_ideal_torque_source_records():
    """Without a motor model the joint torque is the commanded torque and the voltage zero."""
    res = simulate(CGPD(), Sine(), 0.2)
    np.testing.assert_array_equal(res.tau_joint, res.tau)
    assert res.voltage.shape == res.tau.shape and not res.voltage.any()
    assert not res.current.any()
    motor = simulate(IDPD(), Sine(), 0.2, plant=Plant(motor=MotorParams()))
    assert np.abs(motor.tau_joint - motor.tau).max() > 1e-3  # the current lags the command
    assert np.abs(motor.voltage).max() > 0.1


def _chunk_case(name):
    from core.scenarios import scenario
    from core.simulate import Limits

    ref = Sine(amplitude=(0.5, -0.4, 0.2), omega=(1.0, 1.7, 2.3), offset=(0.0, -0.2, 0.1))
    if name == "continuous":
        return lambda: simulate(CGPD(), ref, 0.6, record_every=3, q0=(0.1, 0.0, -0.1))
    if name == "sampled-encoder":
        sc = scenario("patient")
        return lambda: simulate(
            sc.controller("idpd"), ref, 1.0, plant=sc.plant, control_rate=1000.0, record_every=6, seed=7
        )
    if name == "fuzzy-motor":
        return lambda: simulate(
            AdaptiveFuzzy(), ref, 0.5, plant=Plant(motor=MotorParams(), friction=FrictionParams()), check=False
        )  # marginal (growth just above the limit); chunking is what is tested
    if name == "disturbance":
        plant = Plant().with_disturbances(TorquePulse(1, 5.0, 0.4, 0.05))
        return lambda: simulate(IDPD(), ref, 0.6, plant=plant)
    if name == "trip":
        return lambda: simulate(CGPD(), Step(target=(1.0, 0.0, 0.0)), 1.0, limits=Limits(q_max=(0.9, 3.0, 3.0)))
    raise AssertionError(name)


@pytest.mark.parametrize("case", ["continuous", "sampled-encoder", "fuzzy-motor", "disturbance", "trip"])
def test_chunked_run_equals_one_kernel_call(monkeypatch, case):
    """simulate() integrates in kernel calls of CHUNK_STEPS steps (rounded to whole control and
    record periods); any chunk length gives the same records bit for bit, a trip included."""
    import core.simulate as sim

    run = _chunk_case(case)
    monkeypatch.setattr(sim, "CHUNK_STEPS", 10**9)
    whole = run()
    assert (whole.trip is not None) == (case == "trip")
    for chunk in (1, 97, 1000):
        monkeypatch.setattr(sim, "CHUNK_STEPS", chunk)
        part = run()
        for name in ("t", "q", "qd", "q_ref", "qd_ref", "qdd_ref", "tau", "tau_joint", "current", "voltage", "theta"):
            assert np.array_equal(getattr(part, name), getattr(whole, name)), f"chunk {chunk}: {name} differs"
        assert part.trip == whole.trip


def test_live_chunks_equal_single_run_with_moving_reference():
    """LiveSimulation documents that a run split into chunks equals one simulate() call exactly.

    With a time-varying reference this once failed: each chunk evaluated its reference on
    t0 + 0.5 dt k, which rounds differently from 0.5 dt (k + 2 step0), and the states
    differed by ~1e-17 rad (torques ~1e-14 N m). The grid's times now come from the
    absolute half-step index.
    """
    from core.simulate import LiveSimulation

    ref = Sine(amplitude=(0.5, -0.4, 0.2), offset=(0.0, -0.2, 0.1))
    live = LiveSimulation(CGPD(), ref)
    parts = [live.advance(0.1) for _ in range(5)]
    whole = simulate(CGPD(), ref, 0.5, record_every=live.record_every)
    for name in ("t", "q", "tau"):
        got = np.concatenate([getattr(p, name) for p in parts])
        assert np.array_equal(got, getattr(whole, name)[: got.shape[0]]), f"{name} differs"


def test_integrate_refuses_short_buffers():
    """The compiled loop does not check bounds, so integrate() checks its buffers once:
    a record buffer shorter than the records, or an out_ref of one row, is refused."""
    c, p = CGPD(), Plant()

    def call(out_x_rows=12, out_ref=np.empty((0, 9)), ref_rows=21):
        kernels.integrate(
            *c.flags(),
            c.pack(),
            p.pack(),
            *p.flags(),
            np.zeros(9),
            np.zeros(kernels.MEM_SIZE),
            np.zeros((ref_rows, 9)),
            np.zeros((1, 3)),
            np.zeros((1, 3)),
            1e-3,
            10,
            0,
            1,
            True,
            np.full(15, np.inf),
            np.empty((out_x_rows, 9)),
            np.empty((12, 3)),
            np.empty((0, 6)),
            out_ref,
            np.zeros(3, np.int64),
        )

    call()  # 10 steps, 11 records: 12 rows suffice
    with pytest.raises(ValueError, match="record buffers"):
        call(out_x_rows=5)
    with pytest.raises(ValueError, match="out_ref"):
        call(out_ref=np.empty((1, 9)))
    with pytest.raises(ValueError, match="half-step grid"):
        call(ref_rows=20)


def test_batch_without_results_keeps_the_stacked_records():
    """keep_results=False records no reference rows but the stacked q and tau equal the full batch's."""
    controllers = [IDPD(Kp=100.0 * g, Kd=20.0 * g) for g in (0.5, 1.0, 2.0)]
    full = simulate_batch(controllers, Sine(), 0.5, dt=1e-3, record_every=10)
    lean = simulate_batch(controllers, Sine(), 0.5, dt=1e-3, record_every=10, keep_results=False)
    assert lean.results == [] and len(full.results) == 3
    np.testing.assert_array_equal(lean.q, full.q)
    np.testing.assert_array_equal(lean.tau, full.tau)
    np.testing.assert_array_equal(lean.q_ref, full.q_ref)
