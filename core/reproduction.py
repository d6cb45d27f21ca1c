"""The paper's experiments (Section 3) and its Table 2, beside this project's numbers.

Setting, as in the paper: the ideal rigid body of Table 1, continuous-time
control (evaluated at every RK4 stage), the paper's gains, the leg at rest at
q = 0, 10 s runs at dt = 0.25 ms. Nothing here is tuned to match the paper.

Interpretation choices the paper leaves open (each is stated in the report):

* "Hip angle with reference angle equal to 1 rad": q_d = [1, 0, 0] (the other
  joints hold 0). The paper's q_design = [1.5, 1, 1.2] is run as a second step.
* The sinusoid is not given: Simulink's default Sine Wave (amplitude 1 rad,
  1 rad/s, phase 0) on the hip.
* "Transient time": the 2 % settling time of the hip — on the step, within 2 % of
  the 1 rad step; on the sine, the time after which the hip error stays within 2 %
  of the sine's peak-to-peak range (0.04 rad). Every controller is reported on
  both, each row naming its exercise; a response that never enters the band for
  good within the 10 s window is "not settled" (not 10 s).
* J_ISE, Eq. (19): ∫ e_hip² dt over the 10 s run [rad² s], on both exercises.
* The poses q = 0 and q_design are robot-only (see :data:`ROBOT_ONLY_POSES`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from core.control import AdaptiveFuzzy, CGPD, IDPD
from core.dynamics import LegDynamics
from core.exercises import exercise
from core.metrics import evaluate
from core.simulate import SimulationResult, simulate

#: Table 2 of the paper, each number on the exercise the paper attaches it to. Table 2 itself names no
#: exercise: Section 3.1 gives CGPD's 0.6 s for the *sine* ("with sinusoidal desired trajectory, after
#: the transient time is about 0.6 s, the actual joint angle tracks"), Section 3.2 the 0.5 s (IDPD) and
#: about 2 s (fuzzy) in the sine comparison of Figs. 4b, 6b and 9; the overshoot can only be the step's;
#: the ISE's exercise is not stated (here: the step, whose steady state the paper calls it).
#: (Before issue 16 this project compared the 0.6 / 0.5 s with the step's settling time and the fuzzy
#: controller's sine number with the PD laws' step numbers.)
PAPER_TABLE2: dict[tuple[str, str], dict[str, float | None]] = {
    ("transient_time_s", "step"): {"CGPD": None, "IDPD": None, "Fuzzy": None},
    ("transient_time_s", "sine"): {"CGPD": 0.6, "IDPD": 0.5, "Fuzzy": 2.0},
    ("overshoot_pct", "step"): {"CGPD": 15.0, "IDPD": 0.0, "Fuzzy": None},
    ("ise", "step"): {"CGPD": 1.06, "IDPD": 10.12, "Fuzzy": None},
    ("ise", "sine"): {"CGPD": None, "IDPD": None, "Fuzzy": None},
}
CONTROLLERS = ("CGPD", "IDPD", "Fuzzy")
EXERCISE_LABEL = {"step": "1 rad hip step", "sine": "hip sine (1 rad, 1 rad/s)"}

RUNS = tuple((c, e) for c in CONTROLLERS for e in ("step", "sine", "design"))


@dataclass
class Reproduction:
    """All runs, the Table 2 rows (one per specification and exercise) and further numbers."""

    results: dict[tuple[str, str], SimulationResult] = field(default_factory=dict)
    rows: list[dict] = field(default_factory=list)
    extra: dict = field(default_factory=dict)


def _controller(name: str):
    return {"CGPD": CGPD, "IDPD": IDPD, "Fuzzy": AdaptiveFuzzy}[name]()


def _value(m, key: str) -> float:
    return float({"transient_time_s": m.settling_time, "overshoot_pct": m.overshoot, "ise": m.ise}[key][0])


def run_reproduction(progress: Callable[[str], None] | None = None, dt: float = 2.5e-4) -> Reproduction:
    """Run every experiment of :data:`RUNS` and build the Table 2 comparison: every controller on both
    the step and the sine, each row naming its exercise. A response that does not settle within the
    10 s window has a NaN ("not settled") transient time (:mod:`core.metrics`)."""
    rep = Reproduction()
    for ctrl, exp in RUNS:
        if progress:
            progress(f"{ctrl} {exp}")
        ex = exercise(exp)
        rep.results[(ctrl, exp)] = simulate(_controller(ctrl), ex.reference, ex.duration, q0=ex.q0, dt=dt)
    m = {key: evaluate(res) for key, res in rep.results.items()}
    for (key, exp), paper in PAPER_TABLE2.items():
        rep.rows.append(
            {
                "spec": key,
                "exercise": exp,
                "paper": dict(paper),
                "ours": {c: _value(m[(c, exp)], key) for c in CONTROLLERS},
            }
        )
    rep.extra["per_controller"] = {
        c: {
            "sine_max_error_after_2s": float(
                np.abs(rep.results[(c, "sine")].error[rep.results[(c, "sine")].t >= 2.0, 0]).max()
            ),
            "sine_final_error": float(abs(rep.results[(c, "sine")].error[-1, 0])),
            "sine_max_error": float(np.abs(rep.results[(c, "sine")].error[:, 0]).max()),
            "step_rise_time_s": float(m[(c, "step")].rise_time[0]),
            "step_peak_torque": m[(c, "step")].peak_torque.tolist(),
        }
        for c in CONTROLLERS
    }
    # One hypothesis for the paper's ISE values: a sum of squared samples without dt.
    for ctrl in ("CGPD", "IDPD"):
        r = rep.results[(ctrl, "step")]
        every = int(round(0.01 / r.dt))
        rep.extra[f"{ctrl}_sum_e2_at_100Hz_no_dt"] = float(np.sum(r.error[::every, 0] ** 2))
    m11 = LegDynamics().mass_matrix(np.zeros(3))[0, 0]
    rep.extra["cgpd_hip_damping_ratio"] = float(50.0 / (2.0 * np.sqrt(450.0 * m11)))
    rep.extra["hip_inertia_M11_at_zero"] = float(m11)
    rep.extra["sine_band_rad"] = 0.02 * 2.0  # 2 % of the 2 rad peak-to-peak hip sine
    # The paper's Section 3.1 discusses Kd in 15-20: the overshoot Kp = 450 gives there.
    ex_step = exercise("step")
    rep.extra["cgpd_overshoot_at_low_kd"] = {
        str(kd): float(evaluate(simulate(CGPD(Kp=450.0, Kd=kd), ex_step.reference, 5.0, dt=dt)).overshoot[0])
        for kd in (15.0, 20.0)
    }
    rep.extra["design_ise"] = {c: m[(c, "design")].ise.tolist() for c in CONTROLLERS}
    rep.extra["design_overshoot"] = {c: m[(c, "design")].overshoot.tolist() for c in CONTROLLERS}
    # The hand-chosen fuzzy gains (the defaults before they were tuned on gait), on the same two exercises.
    from core.tuning import START

    rep.extra["fuzzy_hand_chosen"] = {
        e: {
            k: _value(evaluate(simulate(AdaptiveFuzzy(**START), exercise(e).reference, 10.0, dt=dt)), k)
            for k in ("transient_time_s", "ise")
        }
        for e in ("step", "sine")
    }
    return rep


def row(rep: Reproduction, spec: str, exercise_name: str) -> dict:
    """The Table 2 row of ``spec`` on ``exercise_name``."""
    return next(r for r in rep.rows if r["spec"] == spec and r["exercise"] == exercise_name)


def explain(rep: Reproduction) -> dict[str, str]:
    """Per controller, a paragraph on where our numbers differ from the paper's, and the likely reason."""
    ex = rep.extra
    ours = {(r["spec"], r["exercise"]): r["ours"] for r in rep.rows}

    def t(v: float, ctrl: str | None = None) -> str:
        if not np.isfinite(v):
            return "not settled within the 10 s window"
        if v == 0.0 and ctrl is not None:
            peak = ex["per_controller"][ctrl]["sine_max_error"]
            return f"0 s (the hip error never leaves the 0.04 rad band: it peaks at {peak:.3f} rad)"
        return f"{v:.2f} s"

    out = {}
    out["CGPD"] = (
        f"Overshoot {ours[('overshoot_pct', 'step')]['CGPD']:.1f} % vs 15 %: with Kp = 450, Kd = 50 and the hip "
        f"inertia M11(0) = {ex['hip_inertia_M11_at_zero']:.3f} kg m² the hip loop's damping ratio is "
        f"≈ {ex['cgpd_hip_damping_ratio']:.2f}, which cannot give 15 % on this model. With Kd = 15 or 20 "
        f"(the range the paper's Section 3.1 discusses) the same model overshoots "
        f"{ex['cgpd_overshoot_at_low_kd']['15.0']:.0f} % and {ex['cgpd_overshoot_at_low_kd']['20.0']:.0f} %, "
        f"so the paper's 15 % lies between what Kd = 20 and Kd = 50 give (see `rehab sweep`). "
        f"ISE {ours[('ise', 'step')]['CGPD']:.3f} rad² s vs 1.06: the paper states neither the window nor the "
        f"units; summing squared 100 Hz samples without dt gives {ex['CGPD_sum_e2_at_100Hz_no_dt']:.2f} here. "
        f"Transient on the sine: {t(ours[('transient_time_s', 'sine')]['CGPD'])} vs 0.6 s — CGPD has no "
        f"feed-forward, so it lags the moving reference by {ex['per_controller']['CGPD']['sine_final_error']:.3f} rad "
        f"for ever, outside the 2 % band (0.04 rad); the paper's 0.6 s holds only for a looser band. On the "
        f"step it settles in {t(ours[('transient_time_s', 'step')]['CGPD'])}."
    )
    out["IDPD"] = (
        f"ISE {ours[('ise', 'step')]['IDPD']:.3f} rad² s equals the analytic value 5/(4·12.5) = 0.1 for the "
        f"critically damped error (1 + 12.5 t) e^(-12.5 t); the paper's 10.12 is 100× larger. A sum of squared "
        f"samples at 100 Hz without dt gives {ex['IDPD_sum_e2_at_100Hz_no_dt']:.2f} — one possible reading, but it "
        f"does not fit the paper's CGPD entry. "
        f"Transient on the sine {t(ours[('transient_time_s', 'sine')]['IDPD'], 'IDPD')} "
        f"vs 0.5 s (the error is t e^(-12.5 t)); on the step "
        f"{t(ours[('transient_time_s', 'step')]['IDPD'])}."
    )
    hc = ex["fuzzy_hand_chosen"]
    out["Fuzzy"] = (
        f"Reference [13] is unavailable; this is the standard adaptive fuzzy sliding controller, its Λ, K_D "
        f"and Γ tuned on the clinical gait exercise only (core.tuning), so both of these exercises are held "
        f"out. Sine transient {t(ours[('transient_time_s', 'sine')]['Fuzzy'], 'Fuzzy')} (paper: about 2 s), step "
        f"{t(ours[('transient_time_s', 'step')]['Fuzzy'])}. The hand-chosen gains used before (chosen on the "
        f"sine) gave {t(hc['sine']['transient_time_s'])} on the sine and {t(hc['step']['transient_time_s'])} "
        f"on the step. Not tuned to match."
    )
    return out


#: The robot-only poses of the paper's experiments, in the clinical mapping of :mod:`core.clinical`.
ROBOT_ONLY_POSES = (
    "The paper's start pose q = 0 puts the ankle at θ3 = 0, i.e. 90° of plantarflexion out of the neutral "
    "foot (clinical ankle dorsiflexion = θ3 − π/2 = −90°; the clinical norm ends at −50°), and its q_design = "
    "[1.5, 1, 1.2] rad has θ2 = +1 rad, a knee hyperextended by 57° (clinical knee flexion = −θ2; the norm "
    "starts at 0°). Neither pose is reachable by a human leg: the paper's experiments are of the robot "
    "alone, as they are reproduced here; the clinical exercises (core.exercises) start from the neutral "
    "supine pose q = [0, 0, π/2] and stay inside the patient's limits."
)
