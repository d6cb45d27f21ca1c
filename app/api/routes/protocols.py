"""A patient's protocols: saved prescriptions and their progression (``app.clinic.protocols``).

A protocol is saved only if its prescription is valid for the patient now
(the same check as ``POST /prescriptions``). ``GET /protocols/{id}/next``
gives the prescription for the next session, its range progressed by the
completed sessions and capped at the patient's assessed limits; the
dashboard puts it in the exercise form, and ``POST /prescriptions`` with its
``protocol_id`` stores it. Protocols are archived, never deleted.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Query
from pydantic import ValidationError

from app.api.deps import AuditDep, DBDep, SettingsDep, UserDep
from app.api.messages import clinical_message
from app.api.schemas import PrescriptionCreate, ProtocolCreate, ProtocolOut, ProtocolUpdate
from app.clinic.protocols import check_progression, next_prescription
from app.errors import FieldError
from app.live.plan import build_plan
from app.store import crud

router = APIRouter(tags=["protocols"])
Id = Annotated[int, Path(ge=1, le=2**31 - 1)]


def protocol_out(db: Any, p: Any) -> ProtocolOut:
    """A protocol with its count of completed sessions."""
    out = ProtocolOut.model_validate(p)
    out.completed_sessions = crud.completed_sessions_of_protocol(db, p.id)
    return out


@router.post("/patients/{patient_id}/protocols", response_model=ProtocolOut, status_code=201)
def create_protocol(
    patient_id: Id, body: ProtocolCreate, user: UserDep, db: DBDep, settings: SettingsDep
) -> ProtocolOut:
    """Save a prescription as a protocol of this patient (422, nothing stored, if it is not valid for them)."""
    patient = crud.get_patient(db, patient_id)
    if body.prescription.patient_id != patient.id:
        raise FieldError("prescription.patient_id", "The prescription is for another patient", limit=patient.id)
    spec = body.prescription.model_dump(exclude={"patient_id", "protocol_id"})
    check_progression(spec, body.progression_deg, body.progression_end)
    try:
        build_plan(body.prescription, patient, settings)
    except FieldError as exc:  # the prescription's fields sit under "prescription" in this body
        for e in exc.errors:
            e["loc"] = ["body", "prescription", *e["loc"][1:]]
        raise
    return protocol_out(
        db, crud.create_protocol(db, patient, body.name, spec, body.progression_deg, body.progression_end, user)
    )


@router.get("/patients/{patient_id}/protocols", response_model=list[ProtocolOut])
def list_protocols(
    patient_id: Id,
    user: UserDep,
    db: DBDep,
    audit: AuditDep,
    archived: Annotated[bool, Query(description="include archived protocols")] = False,
) -> list[ProtocolOut]:
    """The patient's protocols, newest first."""
    crud.get_patient(db, patient_id)
    audit.read(user, "list", "protocol", None, {"patient_id": patient_id})
    return [protocol_out(db, p) for p in crud.list_protocols(db, patient_id, archived)]


@router.get("/protocols/{protocol_id}", response_model=ProtocolOut)
def get_protocol(protocol_id: Id, user: UserDep, db: DBDep, audit: AuditDep) -> ProtocolOut:
    """One protocol."""
    p = crud.get_protocol(db, protocol_id)
    audit.read(user, "read", "protocol", p.id)
    return protocol_out(db, p)


@router.patch("/protocols/{protocol_id}", response_model=ProtocolOut)
def update_protocol(protocol_id: Id, body: ProtocolUpdate, user: UserDep, db: DBDep) -> ProtocolOut:
    """Rename, archive or restore a protocol, or change its progression."""
    p = crud.get_protocol(db, protocol_id)
    changes = {k: v for k, v in body.model_dump(exclude_unset=True).items() if v is not None}
    check_progression(
        p.spec, changes.get("progression_deg", p.progression_deg), changes.get("progression_end", p.progression_end)
    )
    for k, v in changes.items():
        setattr(p, k, v)
    crud.audit(db, user, "update", "protocol", p.id, {"fields": sorted(changes)}, commit=False)
    db.commit()
    return protocol_out(db, p)


@router.get("/protocols/{protocol_id}/next")
def next_of_protocol(protocol_id: Id, user: UserDep, db: DBDep, audit: AuditDep, settings: SettingsDep) -> dict:
    """The prescription for the protocol's next session (not stored): its range progressed by
    ``progression_deg`` per completed session, capped at the patient's assessed limits; and whether it is valid
    now (``valid``, else ``errors``: e.g. the patient was reassessed with tighter limits)."""
    p = crud.get_protocol(db, protocol_id)
    patient = crud.get_patient(db, p.patient_id)
    prog = next_prescription(
        p.spec, patient, p.id, p.progression_deg, p.progression_end, crud.completed_sessions_of_protocol(db, p.id)
    )
    errors: list[dict[str, Any]] = []
    try:
        build_plan(PrescriptionCreate(**prog.spec), patient, settings, check_stability=False)
    except FieldError as exc:
        errors = exc.errors
    except ValidationError as exc:
        errors = [
            {"type": e["type"], "loc": ["body", *map(str, e["loc"])], "msg": clinical_message(e)} for e in exc.errors()
        ]
    audit.read(user, "read", "protocol", p.id, {"next": True})
    return {
        "protocol_id": p.id,
        "name": p.name,
        "prescription": prog.spec,
        "completed_sessions": prog.completed_sessions,
        "progression_deg": prog.step_deg,
        "progression_end": prog.end,
        "joints": prog.joints,
        "capped": prog.capped,
        "valid": not errors,
        "errors": errors,
    }
