"""The clinical record (``app.clinic.record``): a patient's progress over sessions, one session's record for the
printable report, and the therapist's note (name and comments) kept with it."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path

from app.api.deps import AuditDep, DBDep, UserDep
from app.api.schemas import NoteIn, iso
from app.clinic import record
from app.store import crud

router = APIRouter(tags=["clinical record"])
Id = Annotated[int, Path(ge=1, le=2**31 - 1)]


@router.get("/patients/{patient_id}/progress")
def patient_progress(patient_id: Id, user: UserDep, db: DBDep, audit: AuditDep) -> dict:
    """Per session that ran (oldest first): date, exercise, prescribed and achieved range of motion per joint
    (achieved within the exercise, the lead-in from rest excluded), repetitions, pauses and stops with their
    reasons and the events; with the patient's assessed limits."""
    out = record.progress(db, patient_id)
    audit.read(user, "read_progress", "patient", patient_id, {"sessions": len(out["sessions"])})
    return out


@router.get("/sessions/{session_id}/record")
def session_record(session_id: Id, user: UserDep, db: DBDep, audit: AuditDep) -> dict:
    """The clinical record of one session (what the printable report shows)."""
    out = record.session_record(db, session_id)
    audit.read(user, "read_record", "session", session_id)
    return out


@router.put("/sessions/{session_id}/note")
def save_note(session_id: Id, body: NoteIn, user: UserDep, db: DBDep) -> dict:
    """Write the therapist's name and comments of a session's record (the audit log keeps every change)."""
    crud.get_session(db, session_id)
    note = crud.save_note(db, session_id, body.therapist, body.comments, user)
    return {
        "session_id": session_id,
        "therapist": note.therapist,
        "comments": note.comments,
        "updated_at": iso(note.updated_at),
        "updated_by": user.username,
    }
