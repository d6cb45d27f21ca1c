"""The clinical record: what a session did for the patient, and a patient's course over sessions.

:func:`session_record` is what the printable report shows: when (start and
end, UTC), who treated (the therapist's note, else who started it), the
exercise, the prescribed range against the range **achieved within the
exercise** per joint, repetitions, and the pauses and stops with their
reasons. The achieved range starts where the exercise starts: after the
lead-in that brings the leg from rest to the start of the range (its samples
would widen the range with the start pose), pauses accounted for. It comes
from the extremes the sample pyramid keeps (:func:`rom_from`: one chunk
decoded, not the session) and is kept with the final summary
(``rom_exercise``). :func:`progress` is the same for every session of a
patient that ran, oldest first, with the patient's assessed limits.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.api.schemas import iso
from app.export import record as export_record
from app.export import timeline
from app.live import states
from app.live.plan import patient_rom_deg
from app.live.summary import beyond_limits
from app.store import crud, pyramid
from app.vocabulary import CLINICAL_LABELS, EXERCISE_LABELS
from core.clinical import CLINICAL_NAMES, joint_to_clinical_deg

#: Events of the record: what a reader of the report needs (state changes, safety, the therapist's actions).
RECORD_KINDS = ("state", "safety")


def exercise_start(derived: dict[str, Any], events: list[Any], end_t: float) -> float:
    """Simulated time at which the exercise starts (the lead-in done), pauses during the lead-in counted."""
    return timeline.simulated_time(float(derived.get("lead_in_s") or 0.0), timeline.paused_stretches(events, end_t))


def rom_from(db: Any, sid: int, t_from: float) -> dict[str, dict[str, float] | None]:
    """Clinical range of motion per joint over the stored samples from ``t_from`` on (finite samples only).

    From the pyramid's exact minimum and maximum of ``q`` (:func:`app.store.pyramid.bounds_since`: one chunk
    decoded, not the session): a clinical angle is an affine map of its joint angle, rounded monotonically
    (``core.clinical``), so the extremes of the clinical angles are the images of the joint angle's extremes,
    swapped where the map flips the sign (the knee). The same answer as :func:`rom_from_samples`, which it
    falls back on when the pyramid cannot give it.
    """
    crud.ensure_indexed(db, sid)
    bounds = pyramid.bounds_since(db, sid, t_from)
    if bounds is None:
        return rom_from_samples(db, sid, t_from)
    return _rom(*clinical_extremes(bounds[0][:3], bounds[1][:3]))


def clinical_extremes(q_lo: np.ndarray, q_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum and maximum clinical angles [deg] of a run of samples from its joint angles' minimum and maximum
    (..., 3) [rad]: exact, as the map is monotone per joint; the knee's sign flip swaps its bounds. A run
    without a finite angle (``inf`` / ``-inf`` bounds, or NaN) stays without one (``-inf`` / ``inf``, or NaN)."""
    a, b = joint_to_clinical_deg(q_lo), joint_to_clinical_deg(q_hi)
    return np.fmin(a, b), np.fmax(a, b)


def rom_from_samples(db: Any, sid: int, t_from: float) -> dict[str, dict[str, float] | None]:
    """:func:`rom_from` folded from every stored sample from ``t_from`` on (decodes each of those chunks)."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for _, t, arrs in crud.iter_chunks(db, sid, t_from=t_from):
        keep = t >= t_from
        if not keep.any():
            continue
        clin = joint_to_clinical_deg(np.asarray(arrs["q"], dtype=float)[keep])
        fin = np.isfinite(clin)
        lo = np.minimum(lo, np.where(fin, clin, np.inf).min(axis=0))
        hi = np.maximum(hi, np.where(fin, clin, -np.inf).max(axis=0))
    return _rom(lo, hi)


def _rom(lo: np.ndarray, hi: np.ndarray) -> dict[str, dict[str, float] | None]:
    """Per clinical joint: min, max and range in degrees (rounded to 3 decimals), ``None`` without a finite
    sample (``lo`` infinite)."""
    return {
        n: (
            {
                "min_deg": round(float(lo[i]), 3),
                "max_deg": round(float(hi[i]), 3),
                "range_deg": round(float(hi[i] - lo[i]), 3),
            }
            if np.isfinite(lo[i])
            else None
        )
        for i, n in enumerate(CLINICAL_NAMES)
    }


def beyond_assessed(summary: dict[str, Any], patient: Any) -> list[dict[str, Any]]:
    """Motion beyond the patient's assessed limits (joint, motion, degrees, time): as the runner recorded it
    against the limits of the day, else from the leg's extent against the limits assessed now."""
    if "beyond_assessed" in summary:
        return list(summary["beyond_assessed"])
    return beyond_limits(summary.get("extent") or {}, patient_rom_deg(patient))


def prescribed_rom(spec: dict[str, Any], derived: dict[str, Any]) -> dict[str, list[float] | None]:
    """Prescribed range per joint: the prescription's ranges; for the gait pattern, and for a joint held at rest,
    the range the plan visits (a held joint's is one angle, ``[a, a]``)."""
    out: dict[str, list[float] | None] = {}
    visited = derived.get("visited_deg") or []
    for i, n in enumerate(CLINICAL_NAMES):
        a, b = spec.get(f"{n}_min_deg"), spec.get(f"{n}_max_deg")
        if a is not None and b is not None:
            out[n] = [float(a), float(b)]
        elif i < len(visited):
            out[n] = [float(visited[i][0]), float(visited[i][1])]
        else:
            out[n] = None
    return out


def _event(e: Any, names: dict[int, str]) -> dict[str, Any]:
    data = e.data or {}
    return {
        "t": e.t,
        "ts": iso(e.ts),
        "kind": e.kind,
        "cause": e.cause,
        "message": e.message,
        "clinical_message": data.get("clinical_message"),
        "state": data.get("state"),
        "by": names.get(e.user_id) if e.user_id is not None else None,
    }


def interruptions(events: list[dict[str, Any]]) -> dict[str, Any]:
    """Pauses, therapist's stops, emergency stops and safety trips of a session, each with its reason."""
    pauses = [e for e in events if e["kind"] == "state" and e["state"] == states.PAUSED]
    stops = [
        e
        for e in events
        if (e["kind"] == "state" and e["state"] == states.STOPPED)
        or e["cause"] == "emergency_stop"
        and e["kind"] == "state"
    ]
    trips = [e for e in events if e["kind"] == "safety" and e["cause"] not in ("reset", "emergency_stop")]
    return {
        "pauses": len(pauses),
        "stops": len(stops),
        "safety_trips": len(trips),
        "items": [e for e in events if e in pauses or e in stops or e in trips],
    }


def session_record(db: Any, sid: int) -> dict[str, Any]:
    """The clinical record of one session (see the module docstring)."""
    s = crud.get_session(db, sid)
    rx = crud.get_prescription(db, s.prescription_id)
    p = crud.get_patient(db, s.patient_id)
    _, rows = crud.list_events(db, sid, None, 0, 100000)
    names = {u: crud.user_name(db, u) or "" for u in {e.user_id for e in rows if e.user_id is not None}}
    events = [_event(e, names) for e in rows]
    summary = export_record.summary(db, sid)
    end_t = float(summary.get("t_last") or s.sim_t or 0.0)
    cached = summary.get("rom_exercise")
    if cached is not None:
        rom = cached["joints"]
    else:
        t0 = exercise_start(rx.derived, list(rows), end_t)
        rom = rom_from(db, sid, t0)
        if s.state in states.FINAL and summary.get("final"):
            crud.set_session_fields(db, sid, summary={**summary, "rom_exercise": {"t_from": t0, "joints": rom}})
    started_by = next(
        (e["by"] for e in events if e["kind"] == "state" and e["state"] == states.RUNNING and e["by"]), None
    )
    note = crud.get_note(db, sid)
    spec, derived = rx.spec, rx.derived
    return {
        "session_id": s.id,
        "state": s.state,
        "end_reason": s.end_reason,
        "estop_latched": s.estop_latched,
        "created_at": iso(s.created_at),
        "started_at": iso(s.started_at),
        "ended_at": iso(s.ended_at),
        "patient": {
            "id": p.id,
            "code": p.code,
            "leg_side": p.leg_side,
            "notes": p.notes,
            "treated_joint": p.treated_joint,
        },
        "therapist": (note.therapist if note and note.therapist else None) or started_by,
        "started_by": started_by,
        "note": {
            "therapist": note.therapist,
            "comments": note.comments,
            "updated_at": iso(note.updated_at),
            "updated_by": crud.user_name(db, note.updated_by),
        }
        if note
        else None,
        "prescription_id": rx.id,
        "protocol_id": rx.protocol_id,
        "exercise_type": rx.exercise_type,
        "exercise": EXERCISE_LABELS.get(rx.exercise_type, rx.exercise_type),
        "spec_version": spec.get("spec_version", 1),
        "prescribed_deg": prescribed_rom(spec, derived),
        "achieved_deg": rom,
        "repetitions": summary.get("repetitions"),
        "repetitions_prescribed": derived.get("cycles"),
        "warmup_cycles": derived.get("warmup_cycles", 0),
        "duration_s": summary.get("duration_s"),
        "planned_duration_s": derived.get("duration_s"),
        "interruptions": interruptions(events),
        "beyond_assessed": beyond_assessed(summary, p),
        "events": [e for e in events if e["kind"] in RECORD_KINDS],
        "labels": CLINICAL_LABELS,
    }


def progress(db: Any, patient_id: int) -> dict[str, Any]:
    """Every session of the patient that ran, oldest first: date, exercise, prescribed and achieved range per
    joint, repetitions, interruptions and events; with the patient's assessed limits."""
    p = crud.get_patient(db, patient_id)
    _, rows = crud.list_sessions(db, patient_id, None, None, None, 0, 100000)
    ran = sorted(
        (s for s in rows if s.started_at is not None or crud.sample_count(db, s.id) > 0),
        key=lambda s: (s.started_at or s.created_at, s.id),
    )
    sessions = []
    for s in ran:
        r = session_record(db, s.id)
        sessions.append(
            {
                k: r[k]
                for k in (
                    "session_id",
                    "state",
                    "end_reason",
                    "started_at",
                    "ended_at",
                    "exercise_type",
                    "exercise",
                    "prescription_id",
                    "protocol_id",
                    "prescribed_deg",
                    "achieved_deg",
                    "repetitions",
                    "repetitions_prescribed",
                    "interruptions",
                    "events",
                    "therapist",
                )
            }
        )
    limits = {
        n: {"min_deg": float(getattr(p, f"{n}_min_deg")), "max_deg": float(getattr(p, f"{n}_max_deg"))}
        for n in CLINICAL_NAMES
    }
    return {
        "patient_id": p.id,
        "code": p.code,
        "leg_side": p.leg_side,
        "assessed_limits_deg": limits,
        "sessions": sessions,
    }
