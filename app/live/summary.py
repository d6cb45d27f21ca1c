"""Running session summary, updated chunk by chunk (in the runner) or from stored samples.

Per joint: ROM achieved (min/max clinical angle, deg), RMS and max tracking
error (deg), ISE (integral of e^2 dt, rad^2 s), peak and RMS commanded torque
(N m). Non-finite samples are skipped. Statistics, not physics. The error and
torque statistics are :class:`core.metrics.StreamingMetrics` (the viewer's comparison
table folds the same class); the ROM and extent are the session's own.

The **extent** is the leg's own: the smallest and largest clinical angle of
every sample with a finite angle, the leg's motion after a drive cut included
(those samples have no reference, so no error or torque statistics), and when
each was reached. :func:`beyond_limits` compares it with the patient's
assessed limits: the summary and the report flag any motion beyond them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from core.clinical import CLINICAL_NAMES, JOINTS, joint_to_clinical_deg
from core.metrics import StreamingMetrics


class SummaryAccumulator:
    """Accumulates the session summary over sample blocks."""

    def __init__(self) -> None:
        self.metrics = StreamingMetrics()
        self.rom_min = np.full(3, np.inf)
        self.rom_max = np.full(3, -np.inf)
        self.extent_min = np.full(3, np.inf)
        self.extent_max = np.full(3, -np.inf)
        self.extent_min_t = np.full(3, np.nan)
        self.extent_max_t = np.full(3, np.nan)

    @property
    def n(self) -> int:
        """Samples folded into the statistics (finite angle, error and torque)."""
        return self.metrics.n

    @property
    def t_first(self) -> float | None:
        return self.metrics.t_first

    @property
    def t_last(self) -> float | None:
        return self.metrics.t_last

    def update(self, t: np.ndarray, q: np.ndarray, tau: np.ndarray, error: np.ndarray) -> None:
        """Add a block of samples (arrays (n,), (n, 3), (n, 3), (n, 3))."""
        t = np.asarray(t, dtype=float)
        if t.size == 0:
            return
        q, tau, error = (np.asarray(a, dtype=float).reshape(t.size, 3) for a in (q, tau, error))
        leg = np.isfinite(q).all(axis=1) & np.isfinite(t)
        if leg.any():
            self._extent(t[leg], joint_to_clinical_deg(q[leg]))
        ok = leg & np.isfinite(tau).all(axis=1) & np.isfinite(error).all(axis=1)
        if not ok.any():
            return
        t, q, tau, error = t[ok], q[ok], tau[ok], error[ok]
        clin = joint_to_clinical_deg(q)
        self.rom_min = np.minimum(self.rom_min, clin.min(axis=0))
        self.rom_max = np.maximum(self.rom_max, clin.max(axis=0))
        self.metrics.update(t, error, tau)

    def _extent(self, t: np.ndarray, clin: np.ndarray) -> None:
        lo, hi = clin.argmin(axis=0), clin.argmax(axis=0)
        for j in range(3):
            if clin[lo[j], j] < self.extent_min[j]:
                self.extent_min[j], self.extent_min_t[j] = clin[lo[j], j], t[lo[j]]
            if clin[hi[j], j] > self.extent_max[j]:
                self.extent_max[j], self.extent_max_t[j] = clin[hi[j], j], t[hi[j]]

    _STATE = ("rom_min", "rom_max", "extent_min", "extent_max", "extent_min_t", "extent_max_t")

    def state(self) -> dict[str, Any]:
        """Everything :meth:`update` has folded so far, JSON-friendly (see :meth:`from_state`)."""

        def vec(a: np.ndarray) -> list[float | None]:
            return [float(v) if np.isfinite(v) else None for v in a]

        return {**self.metrics.state(), **{k: vec(getattr(self, k)) for k in self._STATE}}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> "SummaryAccumulator":
        """An accumulator that continues from :meth:`state`."""
        acc = cls()
        acc.metrics = StreamingMetrics.from_state(state)
        for k in cls._STATE:
            default = getattr(acc, k)
            stored = state.get(k, [None] * 3)  # states folded before the extent existed have none
            setattr(acc, k, np.array([d if v is None else v for v, d in zip(stored, default)], dtype=float))
        return acc

    def result(
        self,
        repetitions: int | None = None,
        events: list[dict[str, Any]] | None = None,
        assessed_deg: np.ndarray | None = None,
    ) -> dict[str, Any]:
        """The summary as a JSON-friendly dict; with the patient's ``assessed_deg`` ((3, 2) clinical
        degrees), ``beyond_assessed`` lists the joints the leg went beyond them (:func:`beyond_limits`)."""

        def per_joint(a: np.ndarray, digits: int = 4) -> dict[str, float | None]:
            return {j: (round(float(v), digits) if np.isfinite(v) else None) for j, v in zip(JOINTS, a)}

        m = self.metrics
        rom = {
            CLINICAL_NAMES[i]: (
                {
                    "min_deg": round(float(self.rom_min[i]), 3),
                    "max_deg": round(float(self.rom_max[i]), 3),
                    "range_deg": round(float(self.rom_max[i] - self.rom_min[i]), 3),
                }
                if self.n
                else None
            )
            for i in range(3)
        }
        safety = [e for e in (events or []) if e.get("kind") == "safety"]
        return {
            "samples": self.n,
            "duration_s": round(m.duration, 4) if self.n else 0.0,
            "repetitions": repetitions,
            "rom_achieved": rom,
            "rms_error_deg": per_joint(np.degrees(m.rms_error)),
            "max_error_deg": per_joint(np.degrees(m.e_max)),
            "ise_rad2s": per_joint(m.ise, 8),
            "peak_torque_nm": per_joint(m.tau_peak),
            "rms_torque_nm": per_joint(m.rms_torque),
            "safety_events": len(safety),
            "safety": safety,
            "extent": self.extent(),
            **({"beyond_assessed": beyond_limits(self.extent(), assessed_deg)} if assessed_deg is not None else {}),
        }

    def extent(self) -> dict[str, Any]:
        """Per clinical joint name: the smallest and largest angle the leg reached [deg] and when [s]."""

        def num(v: float, digits: int) -> float | None:
            return round(float(v), digits) if np.isfinite(v) else None

        return {
            CLINICAL_NAMES[i]: {
                "min_deg": num(self.extent_min[i], 3),
                "min_t": num(self.extent_min_t[i], 4),
                "max_deg": num(self.extent_max[i], 3),
                "max_t": num(self.extent_max_t[i], 4),
            }
            for i in range(3)
        }


#: Motion beyond an assessed limit by less than this is not flagged [deg] (the report's precision).
BEYOND_FLAG_DEG = 0.1


def beyond_limits(extent: dict[str, Any], limits_deg: Any) -> list[dict[str, Any]]:
    """Where the leg's ``extent`` (:meth:`SummaryAccumulator.extent`) went beyond ``limits_deg`` ((3, 2)
    clinical degrees, e.g. the patient's assessed limits): one entry per joint and end, with the joint, the
    motion (``flexion``/``extension``; ``dorsiflexion``/``plantarflexion`` for the ankle), the degrees beyond
    the limit and the time the worst was reached."""
    from app.vocabulary import MOTIONS

    lim = np.asarray(limits_deg, dtype=float).reshape(3, 2)
    out = []
    for i, name in enumerate(CLINICAL_NAMES):
        e = extent.get(name) or {}
        joint = JOINTS[i]
        for end, value, t, limit in (
            ("min", e.get("min_deg"), e.get("min_t"), lim[i, 0]),
            ("max", e.get("max_deg"), e.get("max_t"), lim[i, 1]),
        ):
            if value is None:
                continue
            beyond = (limit - value) if end == "min" else (value - limit)
            if beyond > BEYOND_FLAG_DEG:
                out.append(
                    {
                        "joint": joint,
                        "clinical_name": name,
                        "motion": MOTIONS[joint][1 if end == "max" else 0],
                        "limit_deg": round(float(limit), 2),
                        "reached_deg": round(float(value), 2),
                        "beyond_deg": round(float(beyond), 2),
                        "t": t,
                    }
                )
    return out


def interaction_summary(metrics: dict[str, Any]) -> dict[str, Any]:
    """A therapy mode's part of the session summary from :func:`core.metrics.interaction_metrics` (or its
    accumulator): the work of the patient and of the robot [J], the participation [%], per joint the
    interaction torque's RMS and peak [N m] and the active range [deg], and per repetition its guidance
    and participation [%] (``None`` where there was no positive work)."""

    def num(v: float, digits: int = 3) -> float | None:
        return round(float(v), digits) if np.isfinite(v) else None

    def per_joint(a: Any, digits: int = 3) -> dict[str, float | None]:
        return {j: num(v, digits) for j, v in zip(JOINTS, a)}

    return {
        "patient_work_j": num(metrics["patient_work_j"]),
        "robot_work_j": num(metrics["robot_work_j"]),
        "participation_pct": num(metrics["participation_pct"], 2),
        "interaction_torque_rms_nm": per_joint(metrics["interaction_torque_rms_nm"]),
        "interaction_torque_peak_nm": per_joint(metrics["interaction_torque_peak_nm"]),
        "active_rom_deg": per_joint(metrics["active_rom_deg"], 2),
        "guidance_pct": [num(g, 2) for g in metrics["guidance_pct"]],
        "reps_guidance_below_50": int(metrics["reps_guidance_below_50"]),
        "per_repetition": [
            {
                "repetition": r["repetition"],
                "guidance_pct": num(r["guidance_pct"], 2),
                "participation_pct": num(r["participation_pct"], 2),
            }
            for r in metrics["per_repetition"]
        ],
    }
