"""The viewer's numbers without a server: scene geometry, labels, the comparison engine."""

from __future__ import annotations

import numpy as np
import pytest

from app.viewer.comparison import CONTROLLERS, ComparisonEngine
from app.viewer.geometry import LegGeometry, chain_positions, clinical_label_texts, joint_wxyz, model_to_world
from app.viewer.plots import RollingHistory
from core.dynamics import LegDynamics
from core.metrics import evaluate
from core.params import LegParams
from core.plant import Patient
from core.scenarios import scenario
from core.simulate import simulate
from core.trajectory import Sine


@pytest.mark.parametrize("seed", range(5))
def test_chain_of_frames_puts_the_joints_where_the_model_has_them(seed: int) -> None:
    rng = np.random.default_rng(seed)
    q = rng.uniform(-2.5, 2.5, 3)
    params = LegParams()
    got = chain_positions(params.lengths, [joint_wxyz(a) for a in q], origin=(0.1, 0.7, -0.2))
    want = model_to_world(LegDynamics(params).joint_positions(q), (0.1, 0.7, -0.2))
    np.testing.assert_allclose(got, want, atol=1e-12)
    # gravity (model -y) is world -z, and the leg moves in the world x-z plane
    assert np.allclose(got[:, 1], 0.7)


def test_limb_radii_come_from_the_patient() -> None:
    small = LegGeometry.from_params(LegParams(), Patient(50.0, 1.55))
    big = LegGeometry.from_params(LegParams(), Patient(110.0, 1.90))
    assert small.lengths == big.lengths == tuple(LegParams().lengths)  # the device's kinematics
    assert all(0.02 < r < 0.12 for r in small.radii + big.radii)
    assert all(b > s for b, s in zip(big.radii, small.radii))
    assert small.radii[0] > small.radii[1] > small.radii[2]  # thigh > shank > foot
    g = LegGeometry.from_info({"patient": {"body_mass_kg": 110.0, "height_m": 1.9}})
    assert g.radii == big.radii
    assert LegGeometry.from_info({"patient": {"body_mass_kg": "junk"}}).radii == LegGeometry.from_params().radii


def test_clinical_labels_follow_the_conventions() -> None:
    hip, knee, ankle = clinical_label_texts(np.array([0.5, -0.8, np.pi / 2 + 0.2]))
    assert hip == f"Hip flexion {np.degrees(0.5):.1f}°"
    assert knee == f"Knee flexion {np.degrees(0.8):.1f}°"
    assert ankle == f"Ankle dorsiflexion {np.degrees(0.2):.1f}°"
    assert (
        clinical_label_texts(np.array([0.0, 0.0, np.pi / 2 - 0.3]))[2] == f"Ankle plantarflexion {np.degrees(0.3):.1f}°"
    )
    assert "--" in clinical_label_texts(np.array([np.nan, 0.0, 0.0]))[0]


def test_rolling_history_keeps_the_last_window() -> None:
    h = RollingHistory(2, capacity=50)
    for k in range(120):
        h.append(k * 0.1, [k, -k])
    t, v = h.window(2.0)
    assert t[-1] == pytest.approx(11.9) and 9.9 - 1e-9 <= t[0] <= 10.0 + 1e-9
    assert np.all(np.diff(t) > 0) and np.array_equal(v[:, 0], -v[:, 1])
    assert len(h) == 50


def test_engine_runs_three_controllers_in_lockstep_and_its_metrics_match_an_offline_run() -> None:
    e = ComparisonEngine("sine", "ideal")
    for _ in range(60):  # 3 s in 50 ms steps
        e.advance(0.05)
    ts = {n: e.sims[n].t for n in CONTROLLERS}
    assert len(set(ts.values())) == 1 and ts["cgpd"] == pytest.approx(3.0, abs=1e-9)
    sc = scenario("ideal")
    for n in CONTROLLERS:
        ref = simulate(
            sc.controller(n, None if n == "fuzzy" else {}),
            Sine(amplitude=(1.0, 0.0, 0.0), omega=1.0),
            3.0 + 2 * sc.dt,
            plant=sc.plant,
            dt=sc.dt,
        )
        # a live chunk's records are its steps' start states: the last one shown is at t - dt
        k = int(np.argmin(np.abs(ref.t - (3.0 - sc.dt))))
        m = evaluate(ref)
        ise, max_err, rms = e.snapshot()["metrics"][n]
        np.testing.assert_allclose(ise[0], m.ise[0], rtol=0.01)
        np.testing.assert_allclose(max_err[0], m.max_error[0], rtol=0.01)
        np.testing.assert_allclose(rms[0], m.rms_torque[0], rtol=0.01)
        np.testing.assert_allclose(e.snapshot()["q"][n], ref.q[k], atol=1e-9)  # chunked == one run


def test_engine_pulse_hits_all_three_at_the_same_instant() -> None:
    e = ComparisonEngine("step", "ideal")
    e.tick(0.0)
    for k in range(1, 61):  # 1 s of 60 Hz wall-clock ticks: real time kept exactly
        e.tick(k / 60)
    quiet = {n: e.snapshot()["q"][n].copy() for n in CONTROLLERS}
    e.disturb(1, 15.0, 0.2)
    for n in CONTROLLERS:
        pulses = e.sims[n].plant.disturbances
        assert pulses[-1].start == pytest.approx(1.0) and pulses[-1].joint == 1
    for _ in range(6):
        e.advance(0.02)
    for n in CONTROLLERS:
        assert abs(e.snapshot()["q"][n][1] - quiet[n][1]) > 1e-3  # the knee was pushed in every run
    assert "knee" in e.snapshot()["log"][-1]
    with pytest.raises(ValueError):
        e.disturb(3, 1.0)


def test_engine_refuses_unstable_gains_and_keeps_running_the_old_ones() -> None:
    e = ComparisonEngine("sine", "realistic")
    with pytest.raises(ValueError, match="stability check"):
        e.configure(gains={"cgpd": {"Kd": 500.0}})
    assert e.gains["cgpd"]["Kd"] == 50.0
    e.configure(gains={"idpd": {"Kp": 100.0, "Kd": 20.0}})
    assert e.sims["idpd"].controller.Kp[0, 0] == 100.0 and e.t == 0.0


def test_engine_pause_and_reset() -> None:
    e = ComparisonEngine("sine", "ideal")
    e.tick(0.0)
    assert e.tick(0.05) and e.t == pytest.approx(0.05)
    e.set_paused(True)
    assert not e.tick(0.5) and e.t == pytest.approx(0.05)
    e.set_paused(False)
    e.tick(0.6)
    assert e.tick(0.62) and e.t == pytest.approx(0.07)  # no jump over the paused time
    e.tick(10.0)
    assert e.t == pytest.approx(0.07 + 0.1)  # a stall: at most 0.1 s at once
    e.reset()
    assert e.t == 0.0 and len(e.history) == 1


def test_feeds_track_sessions_from_the_bus_and_forget_old_ones() -> None:
    import time

    from app.live.bus import StateBus
    from app.viewer import session as sess

    bus = StateBus()
    bus.publish(
        {"type": "state", "session_id": 1, "t": 3.0, "q": [0, 0, 0], "state": "running", "wall": time.time() - 100.0}
    )  # long over: its runner is gone
    feeds = sess.Feeds(bus)
    feeds.poll()
    assert feeds.get(1).ended  # not offered as live
    for sid in range(2, 2 + sess.KEEP_ENDED + 3):
        bus.publish({"type": "session", "action": "created", "session_id": sid, "patient": {"code": f"P{sid}"}})
        bus.publish(
            {"type": "state", "session_id": sid, "t": 0.1, "q": [0.1, 0, 0], "state": "running", "wall": time.time()}
        )
        feeds.poll()
        assert feeds.newest_live() == sid
        bus.publish({"type": "status", "session_id": sid, "state": "ended", "trip": None})
        feeds.poll()
        assert feeds.get(sid).ended and feeds.newest_live() is None
    feeds.poll()
    assert len(feeds.feeds) == sess.KEEP_ENDED  # the oldest ended ones are dropped ...
    assert feeds.get(2) is None  # ... and not resurrected by their last state
    assert "P3" not in " ".join(lab for _, lab in feeds.options())


@pytest.mark.parametrize("tau", [-150.0, -30.0, -1.0, 0.5, 12.0, 60.0, 119.0, 400.0])
def test_a_torque_arc_turns_the_way_the_torque_does_and_its_length_is_the_torque(tau: float) -> None:
    from app.viewer.geometry import TORQUE_MIN_SHARE, TORQUE_SWEEP, torque_arc

    center, full, radius, start = np.array([0.3, -0.2]), 120.0, 0.1, 0.7
    arc = torque_arc(center, tau, full, radius, start_angle=start)
    if abs(tau) / full < TORQUE_MIN_SHARE:
        assert arc is None
        return
    world_center = model_to_world(center)
    np.testing.assert_allclose(np.linalg.norm(arc - world_center, axis=1), radius, atol=1e-12)  # around the joint
    assert np.allclose(arc[:, 1], 0.0)  # in the leg's plane
    # the swept angle, measured back in the model plane from the points alone
    xy = arc[:, [0, 2]] - center
    phi = np.unwrap(np.arctan2(xy[:, 1], xy[:, 0]))
    assert phi[0] == pytest.approx(start)
    assert phi[-1] - phi[0] == pytest.approx(np.clip(tau / full, -1, 1) * TORQUE_SWEEP, rel=1e-9)
    # a positive joint torque turns the distal link counter-clockwise in the model (its joint angle grows)
    assert np.sign(phi[-1] - phi[0]) == np.sign(tau)
    assert torque_arc(center, float("nan"), full, radius) is None and torque_arc(center, "x", full, radius) is None


def test_mode_engine_runs_three_modes_in_lockstep_as_an_offline_run() -> None:
    from app.viewer.comparison import EXERCISES, MODE_LANES
    from core.active_patient import ActivePatient
    from core.interaction import mode_controller, simulate_interaction

    e = ComparisonEngine("rom", compare="modes", strength_pct=60.0)
    assert e.scenario_key == "patient" and tuple(e.snapshot()["lanes"]) == MODE_LANES
    for _ in range(40):  # 2 s in 50 ms steps
        e.advance(0.05)
    snap = e.snapshot()
    assert len({sim.t for sim in e.sims.values()}) == 1 and e.t == pytest.approx(2.0, abs=1e-9)
    sc, ex = scenario("patient"), EXERCISES["rom"]
    for mode in MODE_LANES:
        ref = simulate_interaction(
            mode_controller(mode, sc.plant, repetition=(0.0, ex.period)),
            ex.trajectory,
            2.0 + 2 * sc.dt,
            ActivePatient(strength_pct=60.0, seed=1),
            plant=sc.plant,
            dt=sc.dt,
            control_rate=sc.control_rate or 1000.0,
            q0=ex.q0,
            seed=1,
            check=False,
        )
        # a live chunk's records are its record instants' start states: the last one shown is one record early
        sim = e.sims[mode]
        k = int(np.argmin(np.abs(ref.t - (2.0 - sim.record_every * sim.dt))))
        np.testing.assert_allclose(snap["q"][mode], ref.q[k], atol=1e-9)  # chunked == one run
        np.testing.assert_allclose(snap["interaction"][mode], ref.tau_sensor[k], atol=1e-9)
        np.testing.assert_allclose(snap["patient"][mode], ref.tau_patient[k], atol=1e-9)
    im = snap["interaction_metrics"]
    # the robot helps in active assist (it does positive work), the patient does it all against a resistance
    assert im["active_assist"]["robot_work_j"] > 0 and im["resistive"]["robot_work_j"] < 0
    assert im["resistive"]["participation_pct"] > im["active_assist"]["participation_pct"]
    assert snap["guidance"]["resistive"] == 0.0 and snap["guidance"]["active_assist"] == 1.0


def test_mode_engine_refuses_a_scenario_without_a_patient_and_a_strength_out_of_range() -> None:
    e = ComparisonEngine("rom", compare="modes")
    with pytest.raises(ValueError, match="patient"):
        e.configure(scenario="ideal")
    for bad in (0.0, 150.0, float("nan"), "strong"):
        with pytest.raises(ValueError, match="strength_pct"):
            e.configure(strength_pct=bad)
    assert e.compare == "modes" and e.strength_pct == 60.0
    e.configure(strength_pct=30.0)
    assert e.sims["assist_as_needed"].patient.strength_pct == 30.0 and e.t == 0.0
    e.configure(compare="controllers")
    assert e.scenario_key == "ideal" and tuple(e.snapshot()["lanes"]) == CONTROLLERS
    with pytest.raises(ValueError, match="compare"):
        ComparisonEngine(compare="everything")
