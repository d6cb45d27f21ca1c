"""Patients and their exercise prescriptions."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Path, Query

from app.api.deps import AuditDep, DBDep, SettingsDep, UserDep
from app.api.schemas import (
    ROM_FIELDS,
    Page,
    PatientCreate,
    PatientOut,
    PatientUpdate,
    PrescriptionCreate,
    PrescriptionOut,
)
from app.api.messages import field_words
from app.errors import FieldError
from app.live.plan import build_plan, check_patient_limits, default_patient_limits
from app.settings import Settings
from app.store import crud
from core.clinical import joint_to_clinical_deg

router = APIRouter(tags=["patients"])
Id = Annotated[int, Path(ge=1, le=2**31 - 1)]


@router.post("/patients", response_model=PatientOut, status_code=201)
def create_patient(body: PatientCreate, user: UserDep, db: DBDep) -> PatientOut:
    """Create a patient; missing ROM limits default to the clinical norms. 409 on a duplicate code."""
    values = body.model_dump()
    defaults = default_patient_limits()
    for k in ROM_FIELDS:
        if values[k] is None:
            values[k] = defaults[k]
    check_patient_limits(values)
    return PatientOut.model_validate(crud.create_patient(db, values, user))


@router.get("/patients", response_model=Page)
def list_patients(
    user: UserDep,
    db: DBDep,
    audit: AuditDep,
    q: Annotated[str | None, Query(max_length=64)] = None,
    offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
) -> Page:
    """Patients whose code contains ``q``, by code."""
    total, rows = crud.list_patients(db, q, offset, limit)
    audit.read(user, "list", "patient", None, {"q": q, "offset": offset, "returned": len(rows)})
    return Page(
        total=total,
        offset=offset,
        limit=limit,
        items=[PatientOut.model_validate(p).model_dump(mode="json") for p in rows],
    )


@router.get("/patients/{patient_id}", response_model=PatientOut)
def get_patient(patient_id: Id, user: UserDep, db: DBDep, audit: AuditDep) -> PatientOut:
    """One patient."""
    p = crud.get_patient(db, patient_id)
    audit.read(user, "read", "patient", p.id)
    return PatientOut.model_validate(p)


@router.patch("/patients/{patient_id}", response_model=PatientOut)
def update_patient(patient_id: Id, body: PatientUpdate, user: UserDep, db: DBDep) -> PatientOut:
    """Change the given fields (limits stay ordered, else 422 and nothing changes)."""
    p = crud.get_patient(db, patient_id)
    changes = body.model_dump(exclude_unset=True)
    for k, v in list(changes.items()):
        if v is None and k != "treated_joint":
            raise FieldError(k, f"{field_words([k])[1]} cannot be emptied")
    merged = {k: getattr(p, k) for k in ROM_FIELDS} | {k: v for k, v in changes.items() if k in ROM_FIELDS}
    check_patient_limits(merged)
    for k, v in changes.items():
        setattr(p, k, v)
    crud.audit(db, user, "update", "patient", p.id, {"fields": sorted(changes)}, commit=False)
    db.commit()
    db.refresh(p)
    return PatientOut.model_validate(p)


def _validated(body: PrescriptionCreate, db: Any, settings: Settings) -> tuple[Any, Any]:
    patient = crud.get_patient(db, body.patient_id)
    if body.protocol_id is not None:
        proto = crud.get_protocol(db, body.protocol_id)
        if proto.patient_id != patient.id:
            raise FieldError("protocol_id", "This protocol belongs to another patient")
    ex = build_plan(body, patient, settings)
    return patient, ex


@router.post("/prescriptions", response_model=PrescriptionOut, status_code=201)
def create_prescription(body: PrescriptionCreate, user: UserDep, db: DBDep, settings: SettingsDep) -> PrescriptionOut:
    """Validate and store a prescription.

    422 (naming the field and the limit, storing nothing) when a range leaves
    the patient's limits, the clinical norms or the hardware range, the planned
    speed exceeds the limit, the session is too long, or the stability check
    rejects the controller / gains / control rate.
    """
    patient, ex = _validated(body, db, settings)
    return PrescriptionOut.model_validate(
        crud.create_prescription(db, patient, body.model_dump(), ex.derived, user, protocol_id=body.protocol_id)
    )


@router.post("/prescriptions/preview")
def preview_prescription(
    body: PrescriptionCreate,
    user: UserDep,
    db: DBDep,
    settings: SettingsDep,
    points: Annotated[int, Query(ge=10, le=5000)] = 500,
) -> dict:
    """Validate without storing; return what would be derived and the planned trajectory (clinical degrees)."""
    _, ex = _validated(body, db, settings)
    t = np.linspace(0.0, ex.duration, points)
    q, qd, _ = ex.trajectory.evaluate(t)
    clin = joint_to_clinical_deg(q)
    return {
        "derived": ex.derived,
        "t": np.round(t, 4).tolist(),
        "hip_flexion_deg": np.round(clin[:, 0], 3).tolist(),
        "knee_flexion_deg": np.round(clin[:, 1], 3).tolist(),
        "ankle_dorsiflexion_deg": np.round(clin[:, 2], 3).tolist(),
    }


@router.get("/prescriptions", response_model=Page)
def list_prescriptions(
    user: UserDep,
    db: DBDep,
    patient_id: Annotated[int | None, Query(ge=1, le=2**31 - 1)] = None,
    offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
) -> Page:
    """Prescriptions, newest first, optionally of one patient."""
    total, rows = crud.list_prescriptions(db, patient_id, offset, limit)
    return Page(
        total=total,
        offset=offset,
        limit=limit,
        items=[PrescriptionOut.model_validate(p).model_dump(mode="json") for p in rows],
    )


@router.get("/prescriptions/{prescription_id}", response_model=PrescriptionOut)
def get_prescription(prescription_id: Id, user: UserDep, db: DBDep, audit: AuditDep) -> PrescriptionOut:
    """One prescription."""
    p = crud.get_prescription(db, prescription_id)
    audit.read(user, "read", "prescription", p.id)
    return PrescriptionOut.model_validate(p)
