"""Protocols: a patient's saved prescription, and its progression from session to session.

A protocol holds a prescription body (without ``patient_id``) and an optional
progression: ``step_deg`` degrees added per *completed* session of the
protocol to the flexion end of every prescribed range (the maximum; the
dorsiflexion end for the ankle), to the extension end (the minimum is lowered)
or to both. The progressed end never passes the range the patient may use:
the assessed limit (or the clinical norm or hardware stop, when tighter) caps
it, and the prescription made from it is validated like any other
(:func:`app.live.plan.build_plan`), so nothing beyond the assessed limit is
ever planned. A stopped or aborted session does not progress the protocol.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.errors import FieldError
from app.live.plan import JOINT_FIELDS, allowed_range_deg

ENDS = ("flexion", "extension", "both")


@dataclass
class Progressed:
    """The next prescription of a protocol and how the progression made it."""

    spec: dict[str, Any]  #: a prescription body (with ``patient_id`` and ``protocol_id``)
    completed_sessions: int  #: completed sessions of the protocol so far
    step_deg: float
    end: str
    #: per joint that moves: base and progressed range, and whether a limit capped it
    joints: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def capped(self) -> bool:
        return any(j["capped"] for j in self.joints.values())


def check_progression(spec: dict[str, Any], step_deg: float, end: str) -> None:
    """A progression needs ranges to progress: 422 on ``progression_deg`` for a gait pattern."""
    if end not in ENDS:
        raise FieldError("progression_end", f"The end that progresses must be one of {', '.join(ENDS)}")
    if step_deg > 0 and spec.get("exercise_type") == "gait":
        raise FieldError(
            "progression_deg", "The gait pattern has no range to progress: set the progression to 0°", limit=0
        )


def next_prescription(
    spec: dict[str, Any], patient: Any, protocol_id: int, step_deg: float, end: str, completed: int
) -> Progressed:
    """The prescription for the next session of a protocol after ``completed`` completed sessions."""
    allowed = allowed_range_deg(patient)
    out = {**spec, "patient_id": int(patient.id), "protocol_id": int(protocol_id)}
    prog = Progressed(out, completed, float(step_deg), end)
    gain = float(step_deg) * completed
    for i, j in enumerate(JOINT_FIELDS):
        lo, hi = spec.get(f"{j}_min_deg"), spec.get(f"{j}_max_deg")
        if lo is None or hi is None:
            continue
        new_lo, new_hi, capped = float(lo), float(hi), False
        if gain > 0 and end in ("flexion", "both"):
            capped = capped or bool(float(hi) + gain > allowed[i, 1])
            new_hi = min(float(hi) + gain, float(allowed[i, 1]))
        if gain > 0 and end in ("extension", "both"):
            capped = capped or bool(float(lo) - gain < allowed[i, 0])
            new_lo = max(float(lo) - gain, float(allowed[i, 0]))
        out[f"{j}_min_deg"], out[f"{j}_max_deg"] = _round(new_lo), _round(new_hi)
        prog.joints[j] = {
            "base_deg": [float(lo), float(hi)],
            "next_deg": [out[f"{j}_min_deg"], out[f"{j}_max_deg"]],
            "allowed_deg": [float(allowed[i, 0]), float(allowed[i, 1])],
            "capped": capped,
        }
    return prog


def _round(v: float) -> float:
    return float(np.round(v, 3))
