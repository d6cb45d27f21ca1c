"""Performance metrics of a simulated run, per joint (hip, knee, ankle).

Definitions (e = q_d - q, integrals by the trapezoidal rule over the record):

* ``ise``  = ∫ e² dt — the paper's J_ISE, Eq. (19) [rad² s]
* ``iae``  = ∫ |e| dt [rad s];  ``itae`` = ∫ t |e| dt [rad s²]
* ``overshoot`` [%]: for a set-point change Δ = q_d(end) - q(0), the largest
  excursion of q past q_d(end) in the direction of Δ, as a percentage of |Δ|
  (0 when |Δ| is negligible; NaN for a moving reference, where it has no meaning)
* ``settling_time`` [s]: the last instant |e| exceeds ``band`` (2 %) of the
  scale — |Δ| for a set-point, the reference's peak-to-peak range for a moving
  reference (the paper's "transient time" of the sine tracking)
* ``rise_time`` [s]: 10 % to 90 % of Δ (set-points only; NaN otherwise)
* ``steady_state_error`` [rad]: mean |e| over the last 10 % of the run
* ``max_error``, ``rms_error`` [rad]
* ``peak_torque``, ``rms_torque`` [N m] of the commanded torque
* ``energy`` [J]: actuator work ∫ |τ_joint q̇| dt (mechanical, both directions
  counted, i.e. what the motors must deliver or absorb)
* ``electrical_energy`` [J]: ∫ |u i| dt when the motors are modelled (else 0)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from core.simulate import SimulationResult

SETTLING_BAND = 0.02


@dataclass
class Metrics:
    """Per-joint metric arrays of shape (3,); see the module docstring."""

    ise: np.ndarray
    iae: np.ndarray
    itae: np.ndarray
    overshoot: np.ndarray
    settling_time: np.ndarray
    rise_time: np.ndarray
    steady_state_error: np.ndarray
    max_error: np.ndarray
    rms_error: np.ndarray
    peak_torque: np.ndarray
    rms_torque: np.ndarray
    energy: np.ndarray
    electrical_energy: np.ndarray

    def __getitem__(self, key: str) -> np.ndarray:
        return getattr(self, key)

    def as_dict(self) -> dict[str, list[float]]:
        """JSON-friendly {metric: [hip, knee, ankle]} (NaN becomes None)."""
        return {k: [None if not np.isfinite(v) else float(v) for v in np.asarray(arr)] for k, arr in asdict(self).items()}


def _integral(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    if t.size < 2:
        return np.zeros(y.shape[1:])
    return np.trapezoid(y, t, axis=0)


def evaluate(result: SimulationResult, *, band: float = SETTLING_BAND, t_start: float = 0.0) -> Metrics:
    """Metrics of ``result`` from ``t_start`` on (see the module docstring)."""
    if not 0 < band < 1:
        raise ValueError(f"band: must be in (0, 1), got {band}")
    keep = result.t >= t_start
    t = result.t[keep]
    if t.size == 0:
        raise ValueError(f"t_start: no samples after {t_start} s")
    q, q_ref, tau = result.q[keep], result.q_ref[keep], result.tau[keep]
    e = q_ref - q
    ae = np.abs(e)
    delta = q_ref[-1] - q[0]
    is_setpoint = np.ptp(q_ref, axis=0) <= 1e-9 + 1e-9 * np.abs(q_ref[-1])
    step_scale = np.abs(delta)
    scale = np.where(is_setpoint, step_scale, np.ptp(q_ref, axis=0))
    overshoot = np.zeros(3)
    settling = np.zeros(3)
    rise = np.full(3, np.nan)
    for j in range(3):
        if not is_setpoint[j]:
            overshoot[j] = np.nan
        elif step_scale[j] > 1e-9:
            past = np.sign(delta[j]) * (q[:, j] - q_ref[-1, j])
            overshoot[j] = max(0.0, float(past.max())) / step_scale[j] * 100.0
        if scale[j] > 1e-12:
            outside = np.nonzero(ae[:, j] > band * scale[j])[0]
            settling[j] = 0.0 if outside.size == 0 else float(t[min(outside[-1] + 1, t.size - 1)] - t[0])
        if is_setpoint[j] and step_scale[j] > 1e-9:
            frac = (q[:, j] - q[0, j]) / delta[j]
            i10 = np.argmax(frac >= 0.1)
            i90 = np.argmax(frac >= 0.9)
            if frac[i10] >= 0.1 and frac[i90] >= 0.9:
                rise[j] = float(t[i90] - t[i10])
    tail = t >= t[0] + 0.9 * (t[-1] - t[0])
    qd = result.qd[keep]
    power = np.abs(result.tau_joint[keep] * qd)
    epower = np.abs(result.voltage[keep] * result.current[keep])
    return Metrics(
        ise=_integral(e**2, t), iae=_integral(ae, t), itae=_integral((t - t[0])[:, None] * ae, t),
        overshoot=overshoot, settling_time=settling, rise_time=rise,
        steady_state_error=ae[tail].mean(axis=0), max_error=ae.max(axis=0), rms_error=np.sqrt((e**2).mean(axis=0)),
        peak_torque=np.abs(tau).max(axis=0), rms_torque=np.sqrt((tau**2).mean(axis=0)),
        energy=_integral(power, t), electrical_energy=_integral(epower, t))


def per_repetition(result: SimulationResult, period: float, *, start: float = 0.0) -> list[dict[str, list[float]]]:
    """Tracking statistics for each repetition of a cyclic exercise.

    Repetition k covers [start + k period, start + (k + 1) period); returns, per
    complete repetition, the per-joint max and RMS error [rad], the ROM
    achieved (max - min of q) [rad] and the peak torque [N m].
    """
    if not period > 0:
        raise ValueError(f"period: must be positive, got {period}")
    out = []
    k = 0
    while start + (k + 1) * period <= result.t[-1] + 1e-12:
        m = (result.t >= start + k * period) & (result.t < start + (k + 1) * period)
        e = result.error[m]
        out.append({"max_error": np.abs(e).max(axis=0).tolist(), "rms_error": np.sqrt((e**2).mean(axis=0)).tolist(),
                    "rom": np.ptp(result.q[m], axis=0).tolist(), "peak_torque": np.abs(result.tau[m]).max(axis=0).tolist()})
        k += 1
    return out
