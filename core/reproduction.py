"""The paper's experiments (Section 3) and its Table 2, beside this project's numbers.

Setting, as in the paper: the ideal rigid body of Table 1, continuous-time
control (evaluated at every RK4 stage), the paper's gains, the leg at rest at
q = 0, 10 s runs at dt = 0.25 ms. Nothing here is tuned to match the paper.

Interpretation choices the paper leaves open (each is stated in the report):

* "Hip angle with reference angle equal to 1 rad": q_d = [1, 0, 0] (the other
  joints hold 0). The paper's q_design = [1.5, 1, 1.2] is run as a second step.
* The sinusoid is not given: Simulink's default Sine Wave (amplitude 1 rad,
  1 rad/s, phase 0) on the hip.
* "Transient time": the 2 % settling time of the hip on the step (CGPD, IDPD);
  for the adaptive fuzzy controller, which the paper shows only on the sine
  (Fig. 9), the time after which the hip error stays within 2 % of the sine's
  peak-to-peak range (0.04 rad).
* J_ISE, Eq. (19): ∫ e_hip² dt over the 10 s step response [rad² s].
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

#: Table 2 of the paper (and the fuzzy controller's transient from Section 3.2).
PAPER_TABLE2 = {
    "CGPD": {"transient_time_s": 0.6, "overshoot_pct": 15.0, "ise": 1.06},
    "IDPD": {"transient_time_s": 0.5, "overshoot_pct": 0.0, "ise": 10.12},
    "Fuzzy": {"transient_time_s": 2.0, "overshoot_pct": None, "ise": None},
}

RUNS = (("CGPD", "step"), ("CGPD", "sine"), ("CGPD", "design"), ("IDPD", "step"), ("IDPD", "sine"),
        ("IDPD", "design"), ("Fuzzy", "sine"), ("Fuzzy", "step"))


@dataclass
class Reproduction:
    """All runs and the comparison rows."""

    results: dict[tuple[str, str], SimulationResult] = field(default_factory=dict)
    rows: list[dict] = field(default_factory=list)
    extra: dict = field(default_factory=dict)


def _controller(name: str):
    return {"CGPD": CGPD, "IDPD": IDPD, "Fuzzy": AdaptiveFuzzy}[name]()


def run_reproduction(progress: Callable[[str], None] | None = None, dt: float = 2.5e-4) -> Reproduction:
    """Run every experiment of :data:`RUNS` and build the Table 2 comparison."""
    rep = Reproduction()
    for ctrl, exp in RUNS:
        if progress:
            progress(f"{ctrl} {exp}")
        ex = exercise(exp)
        rep.results[(ctrl, exp)] = simulate(_controller(ctrl), ex.reference, ex.duration, q0=ex.q0, dt=dt)
    m = {key: evaluate(res) for key, res in rep.results.items()}
    sine_band = 0.02 * 2.0  # 2 % of the 2 rad peak-to-peak hip sine
    for ctrl in ("CGPD", "IDPD", "Fuzzy"):
        step = m[(ctrl, "step")]
        sine = m[(ctrl, "sine")]
        ours = {
            "transient_time_s": float(step.settling_time[0]) if ctrl != "Fuzzy" else float(sine.settling_time[0]),
            "overshoot_pct": float(step.overshoot[0]),
            "ise": float(step.ise[0]),
        }
        rep.rows.append({"controller": ctrl, "paper": PAPER_TABLE2[ctrl], "ours": ours,
                         "sine_transient_s": float(sine.settling_time[0]), "sine_ise": float(sine.ise[0]),
                         "sine_max_error_after_2s": float(np.abs(rep.results[(ctrl, "sine")].error[rep.results[(ctrl, "sine")].t >= 2.0, 0]).max()),
                         "step_rise_time_s": float(step.rise_time[0]),
                         "step_peak_torque": step.peak_torque.tolist()})
    # One hypothesis for the paper's ISE values: a sum of squared samples without dt.
    for ctrl in ("CGPD", "IDPD"):
        r = rep.results[(ctrl, "step")]
        every = int(round(0.01 / r.dt))
        rep.extra[f"{ctrl}_sum_e2_at_100Hz_no_dt"] = float(np.sum(r.error[::every, 0] ** 2))
    for row in rep.rows:
        row["alt_ise"] = rep.extra.get(f"{row['controller']}_sum_e2_at_100Hz_no_dt")
    m11 = LegDynamics().mass_matrix(np.zeros(3))[0, 0]
    rep.extra["cgpd_hip_damping_ratio"] = float(50.0 / (2.0 * np.sqrt(450.0 * m11)))
    rep.extra["hip_inertia_M11_at_zero"] = float(m11)
    rep.extra["sine_band_rad"] = sine_band
    # The paper's Section 3.1 discusses Kd in 15-20: the overshoot Kp = 450 gives there.
    ex_step = exercise("step")
    rep.extra["cgpd_overshoot_at_low_kd"] = {
        str(kd): float(evaluate(simulate(CGPD(Kp=450.0, Kd=kd), ex_step.reference, 5.0, dt=dt)).overshoot[0])
        for kd in (15.0, 20.0)}
    rep.extra["design_ise"] = {c: m[(c, "design")].ise.tolist() for c in ("CGPD", "IDPD")}
    rep.extra["design_overshoot"] = {c: m[(c, "design")].overshoot.tolist() for c in ("CGPD", "IDPD")}
    return rep


def explain(row: dict, extra: dict) -> str:
    """A sentence on where our number differs from the paper's, and the likely reason."""
    ctrl, paper, ours = row["controller"], row["paper"], row["ours"]
    parts = []
    if ctrl == "CGPD":
        parts.append(
            f"Overshoot {ours['overshoot_pct']:.1f} % vs 15 %: with Kp = 450, Kd = 50 and the hip inertia "
            f"M11(0) = {extra['hip_inertia_M11_at_zero']:.3f} kg m² the hip loop's damping ratio is "
            f"≈ {extra['cgpd_hip_damping_ratio']:.2f}, which cannot give 15 % on this model. With Kd = 15 or 20 "
            f"(the range the paper's Section 3.1 discusses) the same model overshoots "
            f"{extra['cgpd_overshoot_at_low_kd']['15.0']:.0f} % and {extra['cgpd_overshoot_at_low_kd']['20.0']:.0f} %, "
            f"so the paper's 15 % is not what its listed gains give on Table 1's model: it lies between what "
            f"Kd = 20 and Kd = 50 give (see `rehab sweep`).")
    if ctrl == "IDPD":
        parts.append(
            f"ISE {ours['ise']:.3f} rad² s equals the analytic value 5/(4·12.5) = 0.1 for the critically damped "
            f"error (1 + 12.5 t) e^(-12.5 t); the paper's 10.12 is 100× larger. A sum of squared samples at "
            f"100 Hz without dt gives {row.get('alt_ise', float('nan')):.2f}, close to 10.12 — one possible "
            f"reading, but it does not fit the paper's CGPD entry, so the window and units remain unstated.")
    if ctrl == "CGPD":
        parts.append(
            f"ISE {ours['ise']:.3f} rad² s vs 1.06: the paper states neither the integration window nor the "
            f"units; summing squared 100 Hz samples without dt gives {row.get('alt_ise', float('nan')):.2f} here, "
            f"so that hypothesis (which fits the IDPD entry) does not explain this one.")
    if ctrl == "Fuzzy":
        parts.append(
            f"Reference [13] is unavailable; this is the standard adaptive fuzzy sliding controller with "
            f"documented defaults. Its hip error on the sine stays within 0.04 rad after "
            f"{ours['transient_time_s']:.2f} s (paper: about 2 s); not tuned to match.")
    if ctrl in ("CGPD", "IDPD"):
        parts.append(
            f"Transient time {ours['transient_time_s']:.2f} s (2 % settling) vs {paper['transient_time_s']} s.")
    return " ".join(parts)
