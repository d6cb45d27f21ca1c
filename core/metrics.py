"""Performance metrics of a simulated run, per joint (hip, knee, ankle).

Definitions (e = q_d - q, integrals by the trapezoidal rule over the record):

* ``ise``  = ∫ e² dt — the paper's J_ISE, Eq. (19) [rad² s]
* ``iae``  = ∫ |e| dt [rad s];  ``itae`` = ∫ t |e| dt [rad s²]
* ``overshoot`` [%]: for a set-point change Δ = y_f - q(0), the largest
  excursion of q past the target y_f in the direction of Δ, as a percentage of |Δ|
  (0 when |Δ| is negligible; NaN for a moving reference, where it has no meaning)
* ``settling_time`` [s]: the time after which |q - y_f| stays within ``band``
  (2 %) of the scale — |Δ| for a set-point, the reference's peak-to-peak range
  for a moving reference (|e| then; the paper's "transient time" of the sine
  tracking). **NaN ("not settled")** when the last sample of the window is still
  outside the band: the response has not settled within the window, and the
  window's length is not its settling time.
* ``rise_time`` [s]: 10 % to 90 % of Δ (set-points only); NaN when 90 % is never
  reached or the response does not settle within the window

The reference point (the target y_f). By default it is the reference's final
value q_d(end): the metrics say how well the joint reached *where it was sent*,
which is what a tracking task asks, so a steady-state offset counts against
overshoot and settling (a response resting 5 % short of a 2 % band never
settles). ``final_value=True`` measures against the response's own final value
q(end) instead, as classical step-response tables and python-control's
``step_info`` do (there a response with an offset "settles" onto its offset).
The two agree exactly when there is no steady-state error; on a response that
peaks at 1.094 and rests at 0.95 of a unit step they give 9.4 % / not settled
(reference) against 15.2 % / its settling onto 0.95 (final value). Moving
references always use the reference.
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

    def as_dict(self) -> dict[str, list[float | None]]:
        """JSON-friendly {metric: [hip, knee, ankle]} (NaN becomes None)."""
        return {
            k: [None if not np.isfinite(v) else float(v) for v in np.asarray(arr)] for k, arr in asdict(self).items()
        }


def _integral(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    if t.size < 2:
        return np.zeros(y.shape[1:])
    return np.trapezoid(y, t, axis=0)


def evaluate(
    result: SimulationResult, *, band: float = SETTLING_BAND, t_start: float = 0.0, final_value: bool = False
) -> Metrics:
    """Metrics of ``result`` from ``t_start`` on (see the module docstring).

    ``final_value``: overshoot, settling and rise of set-point joints against the response's
    final value q(end) (python-control's ``step_info`` convention) instead of the reference.
    """
    if not 0 < band < 1:
        raise ValueError(f"band: must be in (0, 1), got {band}")
    keep = result.t >= t_start
    t = result.t[keep]
    if t.size == 0:
        raise ValueError(f"t_start: no samples after {t_start} s")
    q, q_ref, tau = result.q[keep], result.q_ref[keep], result.tau[keep]
    e = q_ref - q
    ae = np.abs(e)
    is_setpoint = np.ptp(q_ref, axis=0) <= 1e-9 + 1e-9 * np.abs(q_ref[-1])
    target = np.where(is_setpoint & final_value, q[-1], q_ref[-1])
    delta = target - q[0]
    step_scale = np.abs(delta)
    scale = np.where(is_setpoint, step_scale, np.ptp(q_ref, axis=0))
    off = np.where(is_setpoint, np.abs(q - target), ae)  # distance from the target (set-points) or |e|
    overshoot = np.zeros(3)
    settling = np.zeros(3)
    rise = np.full(3, np.nan)
    for j in range(3):
        if not is_setpoint[j]:
            overshoot[j] = np.nan
        elif step_scale[j] > 1e-9:
            past = np.sign(delta[j]) * (q[:, j] - target[j])
            overshoot[j] = max(0.0, float(past.max())) / step_scale[j] * 100.0
        if scale[j] > 1e-12:
            outside = np.nonzero(off[:, j] > band * scale[j])[0]
            if outside.size == 0:
                settling[j] = 0.0
            elif outside[-1] == t.size - 1:
                settling[j] = np.nan  # still outside the band at the end: not settled
            else:
                settling[j] = float(t[outside[-1] + 1] - t[0])
        if is_setpoint[j] and step_scale[j] > 1e-9 and np.isfinite(settling[j]):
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
        ise=_integral(e**2, t),
        iae=_integral(ae, t),
        itae=_integral((t - t[0])[:, None] * ae, t),
        overshoot=overshoot,
        settling_time=settling,
        rise_time=rise,
        steady_state_error=ae[tail].mean(axis=0),
        max_error=ae.max(axis=0),
        rms_error=np.sqrt((e**2).mean(axis=0)),
        peak_torque=np.abs(tau).max(axis=0),
        rms_torque=np.sqrt((tau**2).mean(axis=0)),
        energy=_integral(power, t),
        electrical_energy=_integral(epower, t),
    )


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
        out.append(
            {
                "max_error": np.abs(e).max(axis=0).tolist(),
                "rms_error": np.sqrt((e**2).mean(axis=0)).tolist(),
                "rom": np.ptp(result.q[m], axis=0).tolist(),
                "peak_torque": np.abs(result.tau[m]).max(axis=0).tolist(),
            }
        )
        k += 1
    return out


def interaction_metrics(result) -> dict:
    """Work, participation, interaction torque, active ROM and guidance of a therapy-mode run
    (:class:`core.interaction.InteractionResult`).

    * ``patient_work_j`` / ``robot_work_j``: net work ∫ τ q̇ dt [J] of the patient's voluntary torque
      and of the robot's interaction torque on the leg (summed over the joints; the true torques, which
      only a simulation knows);
    * ``participation_pct``: the patient's share of the positive work, W⁺_patient / (W⁺_patient +
      W⁺_robot) x 100, W⁺ = Σ_i ∫ max(τ_i q̇_i, 0) dt (gravity's work is neither's; NaN with no positive work);
    * ``interaction_torque_rms_nm`` / ``interaction_torque_peak_nm``: per joint, of the sensor's reading;
    * ``active_rom_deg``: per joint, the range max q - min q reached [deg];
    * ``guidance_pct``: per completed or current repetition, the mean guidance over it [%];
      ``reps_guidance_below_50``: how many were done with less than 50 %;
    * ``per_repetition``: per repetition, its guidance and its participation (the same share over the
      repetition's own positive work).

    The integrals are trapezoidal; :class:`InteractionAccumulator` computes the same over chunks (the
    live session's summary), and this function is that accumulator fed the whole result at once.
    """
    acc = InteractionAccumulator()
    acc.update(
        result.t,
        result.q,
        result.qd,
        result.tau_patient,
        result.tau_interaction,
        result.tau_sensor,
        result.guidance,
        result.repetition,
    )
    return acc.result()


class InteractionAccumulator:
    """:func:`interaction_metrics` over a run that arrives in chunks (a live session).

    Each chunk's trapezoids start from the last sample of the chunk before, so chunked and whole
    give the same integrals (up to rounding); a trapezoid between two samples counts towards the
    repetition of its later sample.
    """

    def __init__(self) -> None:
        self.n = 0
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None  # t, τ_p q̇, τ_int q̇ of the last sample
        self.work = np.zeros(2)  # net work: patient, robot [J]
        self.work_pos = np.zeros(2)  # positive work: patient, robot [J]
        self.sens2 = np.zeros(3)
        self.sens_peak = np.zeros(3)
        self.q_min = np.full(3, np.inf)
        self.q_max = np.full(3, -np.inf)
        self.reps: dict[int, list[float]] = {}  # repetition -> [Σ g, samples, W⁺_patient, W⁺_robot]

    def update(
        self,
        t: np.ndarray,
        q: np.ndarray,
        qd: np.ndarray,
        tau_patient: np.ndarray,
        tau_interaction: np.ndarray,
        tau_sensor: np.ndarray,
        guidance: np.ndarray,
        repetition: np.ndarray,
    ) -> None:
        """Add samples: times (n,), joint states and torques (n, 3), guidance (n,) in [0, 1], repetitions (n,)."""
        t = np.asarray(t, dtype=float)
        if t.size == 0:
            return
        qd = np.asarray(qd, dtype=float)
        pp = np.asarray(tau_patient, dtype=float) * qd
        pr = np.asarray(tau_interaction, dtype=float) * qd
        reps = np.asarray(repetition).astype(int)
        if self._last is not None:
            tt = np.concatenate([[self._last[0]], t])
            pp_, pr_ = np.vstack([self._last[1], pp]), np.vstack([self._last[2], pr])
        else:
            tt, pp_, pr_ = t, pp, pr
        h = np.diff(tt)[:, None]
        seg_rep = reps[-h.shape[0] :] if h.shape[0] else reps[:0]

        def trap(y: np.ndarray) -> np.ndarray:  # per segment, summed over the joints
            return (0.5 * h * (y[1:] + y[:-1])).sum(axis=1)

        wp, wr = trap(pp_), trap(pr_)
        wpp, wrp = trap(np.maximum(pp_, 0.0)), trap(np.maximum(pr_, 0.0))
        self.work += (wp.sum(), wr.sum())
        self.work_pos += (wpp.sum(), wrp.sum())
        g = np.asarray(guidance, dtype=float)
        for k in np.unique(reps):
            r = self.reps.setdefault(int(k), [0.0, 0.0, 0.0, 0.0])
            m, ms = reps == k, seg_rep == k
            r[0] += float(g[m].sum())
            r[1] += float(m.sum())
            r[2] += float(wpp[ms].sum())
            r[3] += float(wrp[ms].sum())
        sens = np.asarray(tau_sensor, dtype=float)
        self.sens2 += (sens**2).sum(axis=0)
        self.sens_peak = np.maximum(self.sens_peak, np.abs(sens).max(axis=0))
        q = np.asarray(q, dtype=float)
        self.q_min, self.q_max = np.minimum(self.q_min, q.min(axis=0)), np.maximum(self.q_max, q.max(axis=0))
        self.n += int(t.size)
        self._last = (float(t[-1]), pp[-1], pr[-1])

    @staticmethod
    def _share(patient: float, robot: float) -> float:
        total = patient + robot
        return float(100.0 * patient / total) if total > 0 else float("nan")

    def result(self) -> dict:
        """The metrics of :func:`interaction_metrics` for everything added so far."""
        n = max(self.n, 1)
        guid = [100.0 * r[0] / r[1] for _, r in sorted(self.reps.items())]
        return {
            "patient_work_j": float(self.work[0]),
            "robot_work_j": float(self.work[1]),
            "patient_positive_work_j": float(self.work_pos[0]),
            "robot_positive_work_j": float(self.work_pos[1]),
            "participation_pct": self._share(*self.work_pos),
            "interaction_torque_rms_nm": np.sqrt(self.sens2 / n).tolist(),
            "interaction_torque_peak_nm": self.sens_peak.tolist(),
            "active_rom_deg": (np.rad2deg(self.q_max - self.q_min) if self.n else np.zeros(3)).tolist(),
            "guidance_pct": guid,
            "reps_guidance_below_50": int(sum(g < 50.0 for g in guid)),
            "per_repetition": [
                {"repetition": k, "guidance_pct": 100.0 * r[0] / r[1], "participation_pct": self._share(r[2], r[3])}
                for k, r in sorted(self.reps.items())
            ],
        }


class StreamingMetrics:
    """Tracking and torque statistics folded block by block, for a run that is still going (the live
    session's summary, the viewer's comparison table); :func:`evaluate` is the whole-record version.

    Per joint: ISE = ∫ e² dt [rad² s] (each sample weighted by its spacing to the previous one, across
    blocks), the sums of e² and τ² (RMS = sqrt(sum / n)), max |e| and peak |τ|. A sample with a
    non-finite time, error or torque is skipped (it is neither zero nor a number). :meth:`state` and
    :meth:`from_state` carry the fold across processes (JSON-friendly, non-finite values as ``None``).
    """

    _VECTORS = ("e2", "e_max", "tau2", "tau_peak", "ise")

    def __init__(self) -> None:
        self.n = 0
        self.t_first: float | None = None
        self.t_last: float | None = None
        self.prev_t: float | None = None
        self.e2 = np.zeros(3)
        self.e_max = np.zeros(3)
        self.tau2 = np.zeros(3)
        self.tau_peak = np.zeros(3)
        self.ise = np.zeros(3)

    def update(self, t: np.ndarray, error: np.ndarray, tau: np.ndarray) -> None:
        """Fold a block of samples: times (n,), errors (n, 3) [rad] and torques (n, 3) [N m]."""
        t = np.asarray(t, dtype=float).reshape(-1)
        if t.size == 0:
            return
        error, tau = (np.asarray(a, dtype=float).reshape(t.size, 3) for a in (error, tau))
        ok = np.isfinite(t) & np.isfinite(error).all(axis=1) & np.isfinite(tau).all(axis=1)
        if not ok.all():
            t, error, tau = t[ok], error[ok], tau[ok]
        if t.size == 0:
            return
        # sample spacing for the integral: difference to the previous sample (continuing across blocks)
        prev = self.prev_t if self.prev_t is not None else (t[0] - (t[1] - t[0]) if t.size > 1 else t[0])
        h = np.clip(np.diff(np.concatenate([[prev], t])), 0.0, None)
        self.e2 += (error**2).sum(axis=0)
        self.e_max = np.maximum(self.e_max, np.abs(error).max(axis=0))
        self.tau2 += (tau**2).sum(axis=0)
        self.tau_peak = np.maximum(self.tau_peak, np.abs(tau).max(axis=0))
        self.ise += (error**2 * h[:, None]).sum(axis=0)
        self.n += int(t.size)
        self.t_first = float(t[0]) if self.t_first is None else self.t_first
        self.t_last = float(t[-1])
        self.prev_t = float(t[-1])

    @property
    def rms_error(self) -> np.ndarray:
        """RMS tracking error per joint [rad] (zero before the first sample)."""
        return np.sqrt(self.e2 / max(self.n, 1))

    @property
    def rms_torque(self) -> np.ndarray:
        """RMS torque per joint [N m] (zero before the first sample)."""
        return np.sqrt(self.tau2 / max(self.n, 1))

    @property
    def duration(self) -> float:
        """Time from the first to the last folded sample [s]."""
        return (self.t_last - self.t_first) if self.n and self.t_first is not None and self.t_last is not None else 0.0

    def state(self) -> dict[str, object]:
        """Everything folded so far, JSON-friendly (see :meth:`from_state`)."""

        def vec(a: np.ndarray) -> list[float | None]:
            return [float(v) if np.isfinite(v) else None for v in a]

        return {
            "n": self.n,
            "t_first": self.t_first,
            "t_last": self.t_last,
            "prev_t": self.prev_t,
            **{k: vec(getattr(self, k)) for k in self._VECTORS},
        }

    @classmethod
    def from_state(cls, state: dict) -> "StreamingMetrics":
        """A fold that continues from :meth:`state`."""
        m = cls()
        m.n, m.t_first, m.t_last, m.prev_t = state["n"], state["t_first"], state["t_last"], state["prev_t"]
        for k in cls._VECTORS:
            default = getattr(m, k)
            stored = state.get(k, [None] * 3)
            setattr(m, k, np.array([d if v is None else v for v, d in zip(stored, default)], dtype=float))
        return m
