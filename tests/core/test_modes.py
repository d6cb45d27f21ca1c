"""The therapy modes with a simulated patient who takes part (issue 13, item 8): behaviour, not just running.

Every check compares with something the code under test does not compute: the passive mode, a
leg moving without the robot, the leg's energy from its own kinematics, the simulation against the
linear analysis, or one run against another that differs in one respect.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from core.active_patient import NORMATIVE_EFFORT_GAIN, ActivePatient, TorqueSensor
from core.clinical import clinical_deg_to_joint
from core.coupled_stability import check_coupled_stability, refuse_coupled_unstable
from core.interaction import LiveInteraction, concatenate, mode_controller, simulate_interaction
from core.metrics import interaction_metrics
from core.plant import Plant, leg_segments
from core.scenarios import scenario
from core.simulate import simulate
from core.stability import UnstableConfiguration
from core.trajectory import RomCycle, Step

SC = scenario("patient")
NEUTRAL = clinical_deg_to_joint([0.0, 0.0, 0.0])
PERIOD = 6.0
LEAD = 2.0


def hip_cycles(n: int):
    """Hip flexion 0-50 deg, n repetitions of 6 s after a 2 s lead-in (repetitions start at 2 s)."""
    return RomCycle(
        clinical_deg_to_joint([0, 0, 0]),
        clinical_deg_to_joint([50, 0, 0]),
        PERIOD,
        cycles=n,
        hold=0.5,
        start=NEUTRAL,
        lead_in=LEAD,
    )


@lru_cache(maxsize=None)
def run(mode: str, strength: float, reps: int = 10, fatigue: bool = False, dt: float = 2.5e-4, **kw) -> object:
    ref = hip_cycles(reps)
    patient = ActivePatient(
        strength_pct=strength,
        fatigue=fatigue,
        fatigue_work_j=(150.0, 150.0, 50.0),
        recovery_s=600.0,
        **dict(kw.get("patient", ())),
    )
    c = mode_controller(mode, SC.plant, repetition=(LEAD, PERIOD), **dict(kw.get("law", ())))
    return simulate_interaction(c, ref, ref.duration, patient, plant=SC.plant, q0=NEUTRAL, dt=dt)


def per_rep(res) -> np.ndarray:
    return np.array(interaction_metrics(res)["guidance_pct"])


def test_passive_leg_under_full_guidance_tracks_like_passive_mode():
    ref = hip_cycles(3)
    res = run("active_assist", 0.0, 3)
    passive = simulate(
        SC.controller("idpd"), ref, ref.duration, plant=SC.plant, control_rate=SC.control_rate, q0=NEUTRAL
    )
    rms = np.sqrt(np.mean((res.q_ref - res.q) ** 2, axis=0))
    rms_passive = np.sqrt(np.mean((passive.q_ref - passive.q) ** 2, axis=0))
    assert np.all(np.abs(res.tau_patient) == 0.0)
    # as close to the plan as the passive mode, to within 1.5 x and 1 mrad, on every joint
    assert np.all(rms <= 1.5 * rms_passive + 1e-3), (rms, rms_passive)
    assert np.rad2deg(np.ptp(res.q[:, 0])) == pytest.approx(50.0, abs=1.0)
    assert interaction_metrics(res)["participation_pct"] == 0.0


def test_assist_as_needed_steps_back_for_an_able_patient_not_for_a_weak_one():
    able = per_rep(run("assist_as_needed", 80.0))
    weak = per_rep(run("assist_as_needed", 10.0))
    assert len(able) >= 10 and len(weak) >= 10
    assert able[0] == 100.0 and able[9] < 40.0, able  # falls over 10 repetitions
    assert np.all(np.diff(able[:6]) < 0), able  # and falls steadily at first
    assert weak[9] > 60.0 and weak[9] > able[9] + 20.0, weak  # the weak patient keeps it high
    m_able = interaction_metrics(run("assist_as_needed", 80.0))
    m_weak = interaction_metrics(run("assist_as_needed", 10.0))
    assert m_able["participation_pct"] > m_weak["participation_pct"] + 15.0
    assert m_able["reps_guidance_below_50"] >= 5 and m_weak["reps_guidance_below_50"] == 0


def test_fatigue_makes_the_guidance_rise_again_late_in_a_long_session():
    fresh = per_rep(run("assist_as_needed", 60.0, 40))
    tired = per_rep(run("assist_as_needed", 60.0, 40, fatigue=True))
    res = run("assist_as_needed", 60.0, 40, fatigue=True)
    assert res.fatigue[-1, 0] < 0.7  # strength has gone down
    low = tired[:15].min()
    assert tired[-5:].mean() > low + 15.0, tired  # guidance rose again
    assert tired[-5:].mean() > fresh[-5:].mean() + 15.0, (tired, fresh)  # and not without fatigue


LEARNS = (("learning", True),)


def test_resistive_mode_raises_the_patients_work_at_the_same_rom():
    """Four repetitions, his trial-to-trial memory on in both modes (the same patient; core.motor_learning).
    The free run is not checked: the frozen-pose check refuses the learner in transparent mode for this plan
    (radius 1.9 at 50 deg flexion, full strength, 0.5 Hz; docs/modes.md) while the simulation converges
    (test_after_adaptation_...)."""
    ref = hip_cycles(4)
    patient = ActivePatient(strength_pct=80.0, learning=True)
    free_run = simulate_interaction(
        mode_controller("transparent", SC.plant, repetition=(LEAD, PERIOD)),
        ref,
        ref.duration,
        patient,
        plant=SC.plant,
        q0=NEUTRAL,
        check=False,
    )
    load_run = run("resistive", 80.0, 4, patient=LEARNS)
    free, load = interaction_metrics(free_run), interaction_metrics(load_run)
    # over the whole run, the first repetition's adaptation included (measured 157.8 vs 140.1 J, 50.6 vs 52.7 deg)
    assert load["active_rom_deg"][0] == pytest.approx(free["active_rom_deg"][0], rel=0.15)
    assert load["patient_positive_work_j"] > 1.05 * free["patient_positive_work_j"]
    assert load["robot_work_j"] < 0 < load["patient_work_j"]  # the load takes energy out
    # after the first repetition, over 1.15x at the same range (measured 1.213x and 1.229x, ROM 49.4 vs 52.0 and
    # 50.4 vs 51.2 deg); the first (with the lead-in) is below 1 (0.96x): he meets the damper with no memory of it
    w_free, w_load = _positive_work_per_repetition(free_run), _positive_work_per_repetition(load_run)
    for k in (1, 2):
        rom_free = np.rad2deg(np.ptp(free_run.q[free_run.repetition == k, 0]))
        rom_load = np.rad2deg(np.ptp(load_run.q[load_run.repetition == k, 0]))
        assert rom_load == pytest.approx(rom_free, rel=0.1), (k, rom_load, rom_free)
        assert w_load[k] > 1.15 * w_free[k], (k, w_load, w_free)
    assert w_load[0] < w_free[0], (w_load, w_free)


def test_after_adaptation_resistive_mode_raises_the_patients_work_at_the_same_rom():
    """The same claim once he has adapted to the load: repetitions 31-35 of 36, his trial-to-trial memory on
    in both modes (the same patient; core.motor_learning). The free run is not checked (the frozen-pose check
    refuses the learner in transparent mode, docs/modes.md), while the simulation converges (its error falls
    from repetition to repetition, asserted below)."""
    ref = hip_cycles(36)
    patient = ActivePatient(strength_pct=80.0, learning=True)
    free = simulate_interaction(
        mode_controller("transparent", SC.plant, repetition=(LEAD, PERIOD)),
        ref,
        ref.duration,
        patient,
        plant=SC.plant,
        q0=NEUTRAL,
        check=False,
    )
    load = simulate_interaction(
        mode_controller("resistive", SC.plant, repetition=(LEAD, PERIOD)),
        ref,
        ref.duration,
        patient,
        plant=SC.plant,
        q0=NEUTRAL,
    )
    late = slice(30, 35)
    w_free, w_load = _positive_work_per_repetition(free)[late], _positive_work_per_repetition(load)[late]
    e_free = _error_per_repetition(free)
    assert e_free[34] < e_free[5] < e_free[1], e_free  # the free learner settles, it does not grow
    for k in range(30, 35):
        rom_free = np.rad2deg(np.ptp(free.q[free.repetition == k, 0]))
        rom_load = np.rad2deg(np.ptp(load.q[load.repetition == k, 0]))
        assert rom_load == pytest.approx(rom_free, rel=0.15), (k, rom_load, rom_free)
    # measured 1.23x (41.2 vs 33.5 J per repetition); full compensation of the damper would give more (the free
    # run's own torque plus B_res q-dot along its motion, an estimate independent of the loaded run; docs/modes.md)
    assert w_load.mean() > 1.2 * w_free.mean(), (w_load, w_free)
    sel = (load.repetition >= 30) & (load.repetition < 35)
    robot = np.trapezoid(np.sum(load.tau_interaction[sel] * load.qd[sel], axis=1), load.t[sel])
    assert robot < 0.0  # the load takes energy out


def _error_per_repetition(res, joint: int = 0) -> np.ndarray:
    """RMS tracking error [deg] of each completed repetition (the record's repetition counter)."""
    done = int(res.repetition.max())
    return np.array(
        [
            np.rad2deg(
                np.sqrt(np.mean((res.q_ref[res.repetition == k, joint] - res.q[res.repetition == k, joint]) ** 2))
            )
            for k in range(done)
        ]
    )


def _positive_work_per_repetition(res) -> np.ndarray:
    done = int(res.repetition.max())
    p = np.maximum(np.sum(res.tau_patient * res.qd, axis=1), 0.0)
    return np.array([np.trapezoid(p[res.repetition == k], res.t[res.repetition == k]) for k in range(done)])


def test_the_trial_to_trial_learner_makes_him_push_harder_under_the_load_as_the_check_predicts():
    """One respect differs: his trial-to-trial memory (core.motor_learning) on or off, under the damper."""
    plain = run("resistive", 80.0, 10)
    learnt = run("resistive", 80.0, 10, patient=LEARNS)
    e0, e1 = _error_per_repetition(plain), _error_per_repetition(learnt)
    w0, w1 = _positive_work_per_repetition(plain), _positive_work_per_repetition(learnt)
    # without it he lags the same every repetition (measured 11.5 deg RMS, 37.5 J); with it the lag falls
    # repetition after repetition (9.9 -> 7.4 deg by the 9th) and he does more work (40.5 J)
    assert np.ptp(e0[1:9]) < 0.2, e0
    assert np.all(np.diff(e1[1:9]) < 0) and e1[8] < 0.7 * e0[8], (e1, e0)
    assert w1[8] > 1.05 * w0[8], (w1, w0)
    # the check sees a convergent repetition-to-repetition map (slow: the slow process retains 0.992)
    c = mode_controller("resistive", SC.plant, repetition=(LEAD, PERIOD))
    ok = check_coupled_stability(
        c, SC.plant, ActivePatient(strength_pct=80.0, learning=True), q0=NEUTRAL, reference=hip_cycles(10)
    )
    assert ok and 0.98 < ok.learning_radius < 1.0, ok
    # a fast process that over-corrects (B_f 1.9: |A_f - B_f| > 1 with a perfect model) is refused, and the
    # simulation agrees: the lag grows from repetition to repetition
    wild = ActivePatient(strength_pct=80.0, learning=True, learning_rate=(1.9, 0.02))
    with pytest.raises(UnstableConfiguration, match="learning would not settle"):
        refuse_coupled_unstable(c, SC.plant, wild, q0=NEUTRAL, reference=hip_cycles(10))
    grown = _error_per_repetition(
        simulate_interaction(c, hip_cycles(10), hip_cycles(10).duration, wild, plant=SC.plant, q0=NEUTRAL, check=False)
    )
    assert grown[-1] > 2.0 * grown.min(), grown


def test_the_learnt_feed_forward_survives_chunks_and_stays_within_his_strength():
    from core.motor_learning import learned_profile

    ref = hip_cycles(2)
    c = mode_controller("resistive", SC.plant, repetition=(LEAD, PERIOD))
    p = ActivePatient(strength_pct=80.0, variability=0.3, seed=4, learning=True)
    one = LiveInteraction(c, ref, p, plant=SC.plant, q0=NEUTRAL)
    whole = one.advance(14.0)
    live = LiveInteraction(c, ref, p, plant=SC.plant, q0=NEUTRAL)
    split = concatenate([live.advance(0.1) for _ in range(140)])
    assert np.array_equal(split.q, whole.q) and np.array_equal(live.lrn, one.lrn)
    u = learned_profile(one.lrn)
    assert np.abs(u[0]).max() > 1.0  # he has learnt something at the hip
    assert np.all(np.abs(u) <= 2 * p.capacity[:, None])  # each process clipped at his strength


def test_the_tracking_intention_raises_his_effort_under_load_and_the_coupled_check_bounds_it():
    """One respect differs: the patient's tracking intention (core.active_patient, b̂ q̇_d) on or off."""
    on = (("effort_gain", NORMATIVE_EFFORT_GAIN),)
    off = interaction_metrics(run("resistive", 80.0, 4))
    load = interaction_metrics(run("resistive", 80.0, 4, patient=on))
    # he pushes harder against the damper and keeps more of the range (measured 161 vs 154 J, 51.6 vs 50.9 deg)
    assert load["patient_positive_work_j"] > 1.03 * off["patient_positive_work_j"], (load, off)
    assert load["active_rom_deg"][0] > off["active_rom_deg"][0]
    # the check sees the intention: frozen at the plan's peak speed, 4x the gain oscillates with no robot load
    ref = hip_cycles(4)
    c = mode_controller("transparent", SC.plant)
    ok = check_coupled_stability(
        c, SC.plant, ActivePatient(strength_pct=80.0, effort_gain=NORMATIVE_EFFORT_GAIN), q0=NEUTRAL, reference=ref
    )
    big = check_coupled_stability(
        c,
        SC.plant,
        ActivePatient(strength_pct=80.0, effort_gain=4 * np.asarray(NORMATIVE_EFFORT_GAIN)),
        q0=NEUTRAL,
        reference=ref,
    )
    assert ok and not big, (ok, big)
    # and the simulation agrees that the refused gain misbehaves: his hip error grows from cycle to cycle
    # (measured 2.16, 2.21, 2.31 deg RMS, each step larger), at the accepted gain it settles (1.66, 1.515, 1.497)
    wild = simulate_interaction(
        c,
        ref,
        ref.duration,
        ActivePatient(strength_pct=80.0, effort_gain=4 * np.asarray(NORMATIVE_EFFORT_GAIN)),
        plant=SC.plant,
        q0=NEUTRAL,
        check=False,
    )
    tame = run("transparent", 80.0, 4, patient=on)
    e_wild, e_tame = _error_per_cycle(wild), _error_per_cycle(tame)
    assert np.all(np.diff(e_wild) > 0.02) and np.diff(e_wild)[-1] > np.diff(e_wild)[0], (e_wild, e_tame)
    assert e_wild[-1] > 1.3 * e_tame[-1], (e_wild, e_tame)
    assert abs(e_tame[-1] - e_tame[-2]) < 0.02, e_tame


def _error_per_cycle(res, joint: int = 0) -> np.ndarray:
    """RMS tracking error [deg] of each cycle of the test plan by time (the laws without a repetition count)."""
    cycles = range(int((res.t[-1] - LEAD) // PERIOD))
    sel = [(res.t >= LEAD + PERIOD * k) & (res.t < LEAD + PERIOD * (k + 1)) for k in cycles]
    return np.array([np.rad2deg(np.sqrt(np.mean((res.q_ref[m, joint] - res.q[m, joint]) ** 2))) for m in sel])


def _own_motion(reps: int = 3):
    """The same patient moving his leg with no robot at all (his segments and his spasticity only, no friction,
    no law)."""
    ref = hip_cycles(reps)
    alone = Plant(
        body=replace(SC.plant.body, masses=np.full(3, 1e-6), inertia=np.zeros(3)),
        patient=SC.plant.patient,
        spasticity=SC.plant.spasticity,
    )
    return simulate_interaction(
        mode_controller("transparent", alone, force_feedback=0.0, force_integral=0.0),
        ref,
        ref.duration,
        ActivePatient(strength_pct=80.0),
        plant=alone,
        q0=NEUTRAL,
    )


def test_transparent_mode_reproduces_the_patients_own_motion_within_the_sensors_noise():
    """What the robot itself leaves in the motion (his own robot-free motion against the robot with a noise-free
    torque sensor) is smaller than what the sensor's noise does to the motion (the robot with the sensor as
    given, 0.2 N m, against the noise-free one), RMS, on every joint."""
    own = _own_motion()
    robot = run("transparent", 80.0, 3)
    ref = hip_cycles(3)
    quiet = simulate_interaction(
        mode_controller("transparent", SC.plant),
        ref,
        ref.duration,
        ActivePatient(strength_pct=80.0),
        plant=SC.plant,
        q0=NEUTRAL,
        sensor=TorqueSensor(noise_std=0.0),
    )

    def rms_deg(d: np.ndarray) -> np.ndarray:
        return np.rad2deg(np.sqrt(np.mean(d**2, axis=0)))

    departure, noise = rms_deg(own.q - quiet.q), rms_deg(robot.q - quiet.q)
    # measured 0.033 / 0.043 / 0.49 deg against 0.080 / 0.128 / 2.06 deg (hip, knee, ankle; docs/modes.md)
    assert np.all(departure < noise), (departure, noise)
    rom = np.rad2deg(np.ptp(own.q, axis=0))
    dq = np.rad2deg(np.abs(own.q - robot.q)).max(axis=0)
    assert rom[0] > 40.0 and dq[0] < 0.01 * rom[0], (dq, rom)  # measured 0.20 deg of 53.0
    # what the robot adds on the leg: small beside what the patient gives
    int_rms = np.sqrt(np.mean(robot.tau_interaction**2, axis=0))
    pat_rms = np.sqrt(np.mean(robot.tau_patient**2, axis=0))
    assert int_rms[0] < 0.3 * pat_rms[0], (int_rms, pat_rms)


def test_force_feedback_divides_what_the_robot_leaves_on_the_leg_and_the_check_bounds_it():
    """One respect differs: the transparent law's force feedback k_f (and k_i) on the torque sensor."""
    from core.control.transparent import FORCE_INTEGRAL

    own = _own_motion()
    ref = hip_cycles(3)

    def hip_residual(kf: float, ki: float = 0.0) -> tuple[float, float]:
        """(the hip's largest departure from his own motion [deg], the hip interaction's RMS below 0.5 Hz)"""
        c = mode_controller("transparent", SC.plant, force_feedback=kf, force_integral=ki)
        res = simulate_interaction(c, ref, ref.duration, ActivePatient(strength_pct=80.0), plant=SC.plant, q0=NEUTRAL)
        x = res.tau_interaction[:, 0]
        slow = np.fft.rfftfreq(x.size, res.t[1] - res.t[0]) < 0.5
        return (
            float(np.rad2deg(np.abs(own.q - res.q)).max(axis=0)[0]),
            float(np.sqrt(2 * np.sum(np.abs(np.fft.rfft(x - x.mean())[slow]) ** 2)) / x.size),
        )

    # the robot's uncancelled torque is felt divided by 1 + k_f: the residual follows 1 / (1 + k_f) while the
    # sensor's noise and lag are small beside it (measured 5.30, 2.57 deg at k_f 0, 1: 5.30 / 2 = 2.65)
    (r0, _), (r1, _) = hip_residual(0.0), hip_residual(1.0)
    assert r1 == pytest.approx(r0 / 2.0, rel=0.1), (r0, r1)
    # the integral part divides it further at the exercise's slow frequencies, where the proportional part is
    # bounded (measured at k_f 1.3, k_i 200 /s: interaction below 0.5 Hz 0.344 -> 0.011 N m RMS, residual
    # 2.20 -> 0.21 deg)
    (rp, slow_p), (rpi, slow_pi) = hip_residual(1.3), hip_residual(1.3, FORCE_INTEGRAL)
    assert slow_pi < 0.1 * slow_p and rpi < 0.2 * rp, (slow_p, slow_pi, rp, rpi)
    # the sampled sensor loop: the check's radius and the simulation agree on where it rings unstable
    # (measured radius 0.935 at k_f 3.4, which runs; 1.057 at 3.7, which diverges within 0.2 s)
    p = ActivePatient(strength_pct=80.0)
    short = hip_cycles(1)
    for kf, ok in ((3.4, True), (3.7, False)):
        c = mode_controller("transparent", SC.plant, force_feedback=kf)
        rep = check_coupled_stability(c, SC.plant, p, q0=NEUTRAL, reference=short)
        res = simulate_interaction(c, short, 1.0, p, plant=SC.plant, q0=NEUTRAL, check=False)
        assert bool(rep) == ok and (res.trip is None) == ok, (kf, rep, res.trip)
    with pytest.raises(UnstableConfiguration, match="force feedback"):
        refuse_coupled_unstable(mode_controller("transparent", SC.plant, force_feedback=3.7), SC.plant, p, q0=NEUTRAL)
    # the integral too: k_i 2 000 /s runs (radius 0.85), 3 500 /s rings (1.16), and the simulation agrees
    ring = []
    for ki, ok in ((2000.0, True), (3500.0, False)):
        c = mode_controller("transparent", SC.plant, force_integral=ki)
        rep = check_coupled_stability(c, SC.plant, p, q0=NEUTRAL, reference=short)
        res = simulate_interaction(c, short, 1.0, p, plant=SC.plant, q0=NEUTRAL, check=False)
        ring.append(float(np.sqrt(np.mean(res.tau_interaction[:, 0] ** 2))))
        assert bool(rep) == ok and ("integral gain" in rep.remedy) != ok, (ki, rep)
    assert ring[1] > 3.0 * ring[0], ring  # measured 0.78 and 4.91 N m RMS at the hip over the first second
    # the default keeps half the worst-case critical gain (1 + 2 tau_s / T_s = 2.59 when the leg dominates), and
    # its integral is two orders of magnitude below where the sampled loop rings
    prop = mode_controller("transparent", SC.plant, force_integral=0.0)
    rep = check_coupled_stability(prop, SC.plant, p, q0=NEUTRAL, reference=ref)
    assert rep and rep.sensor_radius < 0.2, rep
    rep = check_coupled_stability(mode_controller("transparent", SC.plant), SC.plant, p, q0=NEUTRAL, reference=ref)
    assert rep and rep.sensor_radius < 1.0 and rep.growth_rate < 0.0, rep


def test_pushing_hard_against_the_plan_trips_the_interaction_limit():
    ref = hip_cycles(3)
    sensor = TorqueSensor(limit_nm=(70.0, 40.0, 10.0))  # above the leg's weight (~48 N m at the hip)
    c = mode_controller("active_assist", SC.plant, repetition=(LEAD, PERIOD))
    against = simulate_interaction(
        c,
        ref,
        ref.duration,
        ActivePatient(strength_pct=80.0, pattern="against"),
        plant=SC.plant,
        sensor=sensor,
        q0=NEUTRAL,
    )
    follow = simulate_interaction(
        c, ref, ref.duration, ActivePatient(strength_pct=80.0), plant=SC.plant, sensor=sensor, q0=NEUTRAL
    )
    assert follow.trip is None
    assert against.trip is not None and against.trip.cause == "interaction_torque"
    assert abs(against.trip.value) > sensor.limit_nm[against.trip.joint]


def _grows(res, q0: np.ndarray) -> bool:
    """The motion does not die out: the joint speed in the last second exceeds that of the first
    (a leg sagging to a new rest pose is not growth; an oscillation that persists or grows is)."""
    v = np.abs(res.qd).max(axis=1)
    t = res.t
    return bool(v[t > t[-1] - 1.0].max() > v[t < 1.0].max())


@pytest.mark.slow
def test_coupled_stability_check_agrees_with_simulation_on_a_grid():
    pose = clinical_deg_to_joint([30.0, 30.0, 0.0])
    plant = Plant(patient=SC.plant.patient)  # no friction: nothing hides a slow oscillation
    agree, decided, unstable = 0, 0, 0
    rows = []
    for delay in (0.03, 0.06, 0.1):
        for strength in (30.0, 100.0):
            for B in (1.0, 20.0):
                patient = ActivePatient(strength_pct=strength, delay_s=delay, co_contraction=(1.0, 0.5, 0.05))
                c = mode_controller("active_assist", plant, guidance=0.5, K=(40.0, 20.0, 2.0), B=(B, B / 2, B / 20))
                rep = check_coupled_stability(c, plant, patient, q0=pose)
                # the grid's strongest, stiffest point is the one to simulate (the check's worst point)
                worst = ActivePatient(strength_pct=rep.strength * 100, delay_s=delay, co_contraction=(1.0, 0.5, 0.05))
                res = simulate_interaction(
                    c,
                    Step(pose),
                    6.0,
                    worst,
                    plant=plant,
                    q0=pose + [0.03, 0.03, 0.0],
                    sensor=TorqueSensor(noise_std=0.0),
                    check=False,
                )
                rows.append((delay, strength, B, round(rep.growth_rate, 2), _grows(res, pose)))
                if abs(rep.growth_rate) < 0.3:
                    continue
                decided += 1
                unstable += rep.growth_rate > 0
                agree += (rep.growth_rate > 0) == _grows(res, pose)
    assert decided >= 6 and 0 < unstable < decided, rows
    assert agree == decided, rows


def test_an_oscillating_setting_is_refused_with_a_remedy():
    plant = Plant(patient=SC.plant.patient)
    c = mode_controller("active_assist", plant, guidance=0.5, K=(40.0, 20.0, 2.0), B=(1.0, 0.5, 0.05))
    patient = ActivePatient(strength_pct=100.0, delay_s=0.1, co_contraction=(1.0, 0.5, 0.05))
    with pytest.raises(UnstableConfiguration, match="remedy: raise the robot's damping"):
        refuse_coupled_unstable(c, plant, patient, q0=clinical_deg_to_joint([30.0, 30.0, 0.0]))


def test_the_leg_energy_balance_holds():
    """∫ (τ_int + τ_patient) q̇ dt = ΔE of the leg segments, from their own kinematics (no spasticity)."""
    plant = Plant(patient=SC.plant.patient)
    ref = hip_cycles(2)
    c = mode_controller("assist_as_needed", plant, repetition=(LEAD, PERIOD))
    res = simulate_interaction(
        c,
        ref,
        ref.duration,
        ActivePatient(strength_pct=50.0, variability=0.2),
        plant=plant,
        q0=NEUTRAL,
        sensor=TorqueSensor(noise_std=0.0),
    )
    leg = leg_segments(plant.body, plant.patient)
    E = _leg_energy(leg, res.q, res.qd)
    power = np.sum((res.tau_interaction + res.tau_patient) * res.qd, axis=1)
    work = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(res.t))])
    scale = np.abs(E - E[0]).max()
    assert scale > 5.0
    assert np.abs(work - (E - E[0])).max() < 0.01 * scale


def _leg_energy(leg, q, qd) -> np.ndarray:
    """Kinetic + potential energy of the three segments from forward kinematics (gravity along -y)."""
    m, L, a, I = leg.masses, leg.lengths, leg.com, leg.centroidal_inertia
    phi = np.cumsum(q, axis=1)
    w = np.cumsum(qd, axis=1)
    E = np.zeros(q.shape[0])
    base = np.zeros((q.shape[0], 2))
    vbase = np.zeros((q.shape[0], 2))
    for k in range(3):
        u = np.stack([np.cos(phi[:, k]), np.sin(phi[:, k])], axis=1)
        du = np.stack([-np.sin(phi[:, k]), np.cos(phi[:, k])], axis=1) * w[:, k : k + 1]
        p = base + a[k] * u
        v = vbase + a[k] * du
        E += 0.5 * m[k] * np.sum(v**2, axis=1) + 0.5 * I[k] * w[:, k] ** 2 + m[k] * leg.g * p[:, 1]
        base = base + L[k] * u
        vbase = vbase + L[k] * du
    return E


def test_a_run_split_into_chunks_equals_one_run_and_the_seed_decides_the_variability():
    ref = hip_cycles(1)
    c = mode_controller("assist_as_needed", SC.plant, repetition=(LEAD, PERIOD))
    p = ActivePatient(strength_pct=50.0, variability=0.3, seed=4)
    one = simulate_interaction(c, ref, 6.0, p, plant=SC.plant, q0=NEUTRAL)
    live = LiveInteraction(c, ref, p, plant=SC.plant, q0=NEUTRAL)
    parts = [live.advance(0.1) for _ in range(60)]
    split = concatenate(parts)
    n = min(len(split), len(one))
    assert np.array_equal(split.q[:n], one.q[:n]) and np.array_equal(split.tau_patient[:n], one.tau_patient[:n])
    other = simulate_interaction(
        c, ref, 6.0, ActivePatient(strength_pct=50.0, variability=0.3, seed=5), plant=SC.plant, q0=NEUTRAL
    )
    assert not np.allclose(other.tau_patient, one.tau_patient)


def test_a_live_guidance_change_takes_effect():
    ref = hip_cycles(2)
    c = mode_controller("active_assist", SC.plant, repetition=(LEAD, PERIOD))
    live = LiveInteraction(c, ref, ActivePatient(strength_pct=10.0), plant=SC.plant, q0=NEUTRAL)
    first = live.advance(4.0)
    live.set_guidance(0.2)
    second = live.advance(4.0)
    assert first.guidance[-1] == 1.0 and np.all(second.guidance == 0.2)
    e1 = np.abs(first.q_ref - first.q)[:, 0].max()
    e2 = np.abs(second.q_ref - second.q)[:, 0].max()
    assert e2 > 3 * e1  # a weak patient falls behind when the robot gives less
    with pytest.raises(ValueError, match="guidance"):
        live.set_guidance(1.5)


def test_results_are_converged_in_the_step_size():
    a = run("assist_as_needed", 80.0, 4)
    b = run("assist_as_needed", 80.0, 4, dt=1.25e-4)
    ma, mb = interaction_metrics(a), interaction_metrics(b)
    assert np.allclose(ma["guidance_pct"], mb["guidance_pct"], atol=0.5)
    assert mb["patient_positive_work_j"] == pytest.approx(ma["patient_positive_work_j"], rel=0.01)


def test_sensor_and_model_based_estimate_both_follow_the_true_interaction_torque():
    res = run("assist_as_needed", 80.0, 4)
    true = res.tau_interaction[:, 0]
    for est, tol in ((res.tau_sensor[:, 0], 1.0), (res.tau_estimate[:, 0], 6.0)):
        assert np.sqrt(np.mean((est - true) ** 2)) < tol
        assert np.corrcoef(est, true)[0, 1] > 0.9


def test_bad_patient_input_names_the_field():
    with pytest.raises(ValueError, match="strength_pct"):
        ActivePatient(strength_pct=120.0)
    with pytest.raises(ValueError, match="pattern"):
        ActivePatient(pattern="sideways")
    with pytest.raises(ValueError, match="guidance"):
        mode_controller("active_assist", SC.plant, guidance=1.2)


def test_interaction_metrics_over_chunks_equal_the_whole_run():
    """The live summary folds chunks (core.metrics.InteractionAccumulator); cut anywhere, it gives what
    the whole run gives, and the per-repetition positive work adds up to the session's."""
    from core.metrics import InteractionAccumulator

    res = run("assist_as_needed", 80.0, 3)
    whole = interaction_metrics(res)
    acc = InteractionAccumulator()
    cuts = [0, 1, 777, 5000, 5001, len(res.t) - 3, len(res.t)]
    for a, b in zip(cuts[:-1], cuts[1:]):
        acc.update(
            res.t[a:b],
            res.q[a:b],
            res.qd[a:b],
            res.tau_patient[a:b],
            res.tau_interaction[a:b],
            res.tau_sensor[a:b],
            res.guidance[a:b],
            res.repetition[a:b],
        )
    part = acc.result()
    for k in ("patient_work_j", "robot_work_j", "participation_pct"):
        assert part[k] == pytest.approx(whole[k], rel=1e-9, abs=1e-9), k
    np.testing.assert_allclose(part["guidance_pct"], whole["guidance_pct"], rtol=1e-12)
    # the trapezoid of the net work agrees with numpy's over the whole record
    assert whole["patient_work_j"] == pytest.approx(
        float(np.trapezoid(res.tau_patient * res.qd, res.t, axis=0).sum()), rel=1e-9
    )
    # the participation of every repetition lies between 0 and 100 %, and the session's between the extremes
    reps = [r["participation_pct"] for r in whole["per_repetition"]]
    assert all(0.0 <= p <= 100.0 for p in reps)
    assert min(reps) - 1e-9 <= whole["participation_pct"] <= max(reps) + 1e-9


def test_take_over_holds_the_leg_and_coast_ends_the_run():
    """A controlled stop in transparent mode (no K, B of its own): after take_over the robot holds the pose
    against the patient's leg; after a drive cut the leg coasts on the plant's brakes and the run ends."""
    from core.brakes import HoldingBrakes
    from core.trajectory import MinimumJerk

    ref = hip_cycles(2)
    plant = replace(SC.plant, brakes=HoldingBrakes())
    live = LiveInteraction(
        mode_controller("transparent", plant), ref, ActivePatient(strength_pct=80.0), plant=plant, q0=NEUTRAL
    )
    live.advance(4.0)  # the patient lifts his leg (the robot only carries itself)
    pose = live.q
    assert np.rad2deg(abs(pose[0] - NEUTRAL[0])) > 10.0
    live.set_reference(MinimumJerk(pose, pose, 1e-3, t0=live.t))  # hold here
    live.take_over()
    assert live.guidance == 1.0 and live.load_scale == 0.0
    held = live.advance(2.0)
    # the patient keeps following his own plan (down again), the robot holds within a few degrees
    assert np.rad2deg(np.abs(held.q[-1] - pose)).max() < 5.0, np.rad2deg(held.q[-1] - pose)
    # and no repetition end adapts anything while it holds
    assert np.all(held.repetition == held.repetition[0])
    res = live.coast(1.0)
    assert np.abs(res.x[3:6]).max() < 0.05  # at rest on the brakes
    with pytest.raises(RuntimeError, match="drive was cut"):
        live.advance(0.1)


def test_the_force_feedback_gain_is_reported_with_the_other_gains():
    """Transparent mode's k_f changes what the leg feels, so it is named wherever the gains are."""
    from core.control.transparent import FORCE_FEEDBACK

    c = mode_controller("transparent", SC.plant)
    assert c.gains()["force_feedback"] == [FORCE_FEEDBACK] * 3
    assert f"k_f={[FORCE_FEEDBACK] * 3}" in c.describe()
    assert "k_f" not in mode_controller("active_assist", SC.plant).describe()


def test_the_coupled_check_sees_the_same_poses_whatever_the_number_of_repetitions():
    """Repeating a cycle adds no pose: the check linearises at each joint's extremes along the plan, so its
    verdict on the tracking intention is the same for 1, 3, 4 and 10 repetitions (it used five instants spread
    over the plan, which all fell at rest at 4 repetitions: that plan accepted this gain, growth -0.11 /s)."""
    c = mode_controller("transparent", SC.plant)
    too_keen = ActivePatient(strength_pct=80.0, effort_gain=(100.0, 30.0, 0.5))
    reports = [
        check_coupled_stability(c, SC.plant, too_keen, q0=NEUTRAL, reference=hip_cycles(n)) for n in (1, 3, 4, 10)
    ]
    assert all(not r for r in reports), reports
    assert len({round(r.growth_rate, 9) for r in reports}) == 1, reports
    assert all(np.rad2deg(r.pose[0]) == pytest.approx(50.0, abs=0.1) for r in reports), reports


def test_a_biased_sensor_is_felt_as_the_static_balance_predicts_and_the_integral_is_clipped():
    """Held at rest with a 20 N m bias on the hip's torque sensor: at equilibrium the reading is τ_int + b and the
    drive gives -k_f τ_s - k_i z with z = τ_l τ_s, so the leg feels -(k_f + k_i τ_l) b / (1 + k_f + k_i τ_l); with
    the integral's torque clipped at its limit L, -(L + k_f b) / (1 + k_f)."""
    from core.control.transparent import FORCE_FEEDBACK as kf, FORCE_INTEGRAL as ki, FORCE_LEAK_S as tl
    from core.trajectory import Step

    b, cap = 20.0, 10.0
    ref = Step(target=NEUTRAL, initial=NEUTRAL, duration=8.0)
    felt = []
    for lim in (cap, 1e9):
        c = mode_controller("transparent", SC.plant, force_integral_limit=(lim, 8.0, 2.0))
        res = simulate_interaction(
            c,
            ref,
            8.0,
            ActivePatient(strength_pct=80.0),
            plant=SC.plant,
            q0=NEUTRAL,
            sensor=TorqueSensor(bias=(b, 0.0, 0.0)),
        )
        felt.append(float(res.tau_interaction[res.t > 6.0, 0].mean()))
    gain = kf + ki * tl
    assert felt[1] == pytest.approx(-gain * b / (1 + gain), rel=0.02), felt  # measured -19.90 N m
    assert felt[0] == pytest.approx(-(cap + kf * b) / (1 + kf), rel=0.02), felt  # measured -15.65 N m


def test_the_joints_an_exercise_does_not_move_are_held_in_every_mode():
    """A hip exercise leaves the hip to the mode and the patient and holds the knee and the ankle at the plan. Left
    free under the moving thigh in transparent mode, the ankle (the patient's own ankle stiffness is 0.4 N m/rad at
    80 % strength) leaves the ±5° about its pose that the service's limits allow: the dashboard's first transparent
    hip session tripped on the ankle at 0.6 s."""
    ref = hip_cycles(2)
    patient = ActivePatient(strength_pct=80.0)

    def joints_deg(res) -> tuple[np.ndarray, float]:
        dev = np.rad2deg(np.abs(res.q - res.q_ref)).max(axis=0)
        return dev, float(np.rad2deg(np.ptp(res.q[:, 0])))

    free = simulate_interaction(
        mode_controller("transparent", SC.plant), ref, ref.duration, patient, plant=SC.plant, q0=NEUTRAL
    )
    dev, _ = joints_deg(free)
    assert dev[2] > 5.0, dev
    for mode in ("transparent", "resistive", "assist_as_needed"):
        law = mode_controller(mode, SC.plant, repetition=(LEAD, PERIOD), held=(False, True, True))
        assert check_coupled_stability(law, SC.plant, patient, control_rate=1000.0, q0=NEUTRAL, reference=ref)
        res = simulate_interaction(law, ref, ref.duration, patient, plant=SC.plant, q0=NEUTRAL)
        dev, hip_rom = joints_deg(res)
        # measured in transparent mode 1.20 / 0.30 deg (knee, ankle: the thigh's motion is the patient's, not
        # the plan's, so the knee's feed-forward misses some of its coupling), the hip over 56 deg
        assert np.all(dev[1:] < 2.0) and hip_rom > 40.0, (mode, dev, hip_rom)
        # the held joints get neither the load nor the force feedback: only the hip yields to the patient
        assert np.all(law.force_feedback[1:] == 0) and np.all(law.load_terms()[1][1:] == 0)
    with pytest.raises(ValueError, match="held"):
        mode_controller("transparent", SC.plant, held=(True, True, True))
