"""FHIR R4 export: one session as a Bundle for the hospital record (built and validated with ``fhir.resources``).

The Bundle (``type: collection``) holds

* a **Patient** carrying only the pseudonymous code (an identifier): no name,
  birth date, sex or address ever leaves;
* a **Procedure** for the session (SNOMED CT 229065009 |Exercise therapy|,
  the joints moved as SNOMED CT body sites, status from the session state);
* **Observations** (category ``therapy``, part of the Procedure): the range of
  motion achieved per joint, the repetitions, the RMS tracking error per
  joint, and for a therapy mode (issue 13) the patient's participation (per
  repetition as components), the robot's guidance per repetition, the active
  range of motion per joint, the patient's and the robot's work and the
  interaction torque per joint;
* a **DetectedIssue** per safety event (trips and emergency stops).

Codes: SNOMED CT and the HL7 terminology where a code exists; there is no
LOINC or SNOMED CT code for these robot measures, so they use the local code
system :data:`LOCAL` (``docs/export.md`` lists every code and its source).
Units are UCUM. Models: ``fhir.resources.R4B`` (FHIR 4.3.0, the R4 technical
correction; ``fhir.resources`` 8 ships no 4.0.1 models).
"""

from __future__ import annotations

import json
import uuid
from datetime import datetime, timedelta
from typing import Any

from app.export.record import SessionRecord
from app.vocabulary import MODE_LABELS

SNOMED = "http://snomed.info/sct"
UCUM = "http://unitsofmeasure.org"
OBSERVATION_CATEGORY = "http://terminology.hl7.org/CodeSystem/observation-category"
#: Local code system of this software's measures (no LOINC / SNOMED CT code exists for them).
LOCAL = "urn:rehab-robot:fhir:CodeSystem:session-measures"
#: Identifier system of the pseudonymous patient codes.
PATIENT_CODE = "urn:rehab-robot:patient-code"
SESSION_ID = "urn:rehab-robot:session-id"

EXERCISE_THERAPY = {"system": SNOMED, "code": "229065009", "display": "Exercise therapy (regime/therapy)"}
JOINT_SITES = {
    "hip": {"system": SNOMED, "code": "24136001", "display": "Hip joint structure (body structure)"},
    "knee": {"system": SNOMED, "code": "49076000", "display": "Knee joint structure (body structure)"},
    "ankle": {"system": SNOMED, "code": "70258002", "display": "Ankle joint structure (body structure)"},
}
THERAPY = {"system": OBSERVATION_CATEGORY, "code": "therapy", "display": "Therapy"}
CLINICAL_JOINT = {"hip_flexion": "hip", "knee_flexion": "knee", "ankle_dorsiflexion": "ankle"}
#: Local codes: code -> display.
LOCAL_CODES = {
    "rom-achieved": "Range of motion achieved during the session",
    "rom-min": "Smallest joint angle reached",
    "rom-max": "Largest joint angle reached",
    "repetitions": "Exercise repetitions completed",
    "repetitions-planned": "Exercise repetitions prescribed",
    "rms-tracking-error": "Root-mean-square tracking error of the robot",
    "max-tracking-error": "Largest tracking error of the robot",
    "participation": "Patient participation",
    "guidance": "Robot guidance level",
    "active-rom": "Active range of motion achieved by the patient",
    "work": "Mechanical work during the session",
    "patient-work": "Work done by the patient",
    "robot-work": "Work done by the robot",
    "interaction-torque-rms": "Root-mean-square interaction torque between robot and limb",
    "interaction-torque-peak": "Largest interaction torque between robot and limb",
    "safety-trip": "Robot safety trip",
}
_STATUS = {
    "scheduled": "preparation",
    "running": "in-progress",
    "paused": "on-hold",
    "completed": "completed",
    "stopped": "stopped",
    "aborted": "stopped",
    "interrupted": "stopped",
}
_NS = uuid.UUID("6f1d3c9e-5f0e-4d8e-9a59-3a8a3f0e2b61")


def local(code: str) -> dict[str, Any]:
    """A coding of :data:`LOCAL`."""
    return {"system": LOCAL, "code": code, "display": LOCAL_CODES[code]}


def _deg(v: float) -> dict[str, Any]:
    return _quantity(v, "deg")


def _quantity(v: float, unit: str) -> dict[str, Any]:
    """A UCUM quantity (``unit`` the UCUM code: deg, %, J, N.m)."""
    return {"value": round(float(v), 3), "unit": unit, "system": UCUM, "code": unit}


def _urn(*parts: Any) -> str:
    return f"urn:uuid:{uuid.uuid5(_NS, '/'.join(str(p) for p in parts))}"


def _instant(start: str | None, t: float | None) -> str | None:
    if not start or t is None:
        return start
    return (datetime.fromisoformat(start.replace("Z", "+00:00")) + timedelta(seconds=float(t))).isoformat()


def bundle(record: SessionRecord) -> dict[str, Any]:
    """The Bundle as JSON-ready data, validated by the ``fhir.resources`` models (raises if it is not valid)."""
    from fhir.resources.R4B.bundle import Bundle

    data = _bundle(record)
    return json.loads(Bundle.model_validate(data).model_dump_json(exclude_none=True))


def _bundle(record: SessionRecord) -> dict[str, Any]:
    sid, s, summ = record.id, record.session, record.summary
    side = str(record.patient["leg_side"]).lower()
    patient_url, procedure_url = _urn(sid, "patient", record.patient["code"]), _urn(sid, "procedure")
    subject = {"reference": patient_url}
    start = s.get("started_at") or s.get("created_at")
    end = s.get("ended_at") or _instant(start, summ.get("duration_s"))
    period = {k: v for k, v in (("start", start), ("end", end)) if v}
    spec = record.prescription["spec"]
    moved = [joint for name, joint in CLINICAL_JOINT.items() if spec.get(f"{name}_min_deg") is not None]
    joints = moved or (list(JOINT_SITES) if spec.get("exercise_type") == "gait" else [])
    meta = record.metadata()
    mode = str(summ.get("mode") or spec.get("mode") or "passive")

    def site(joint: str) -> dict[str, Any]:
        return {"coding": [JOINT_SITES[joint]], "text": f"{side} {joint} joint"}

    def observation(key: str, code: str, text: str, **value: Any) -> dict[str, Any]:
        return {
            "fullUrl": _urn(sid, "observation", key),
            "resource": {
                "resourceType": "Observation",
                "status": "final",
                "category": [{"coding": [THERAPY]}],
                "code": {"coding": [local(code)], "text": text},
                "subject": subject,
                "partOf": [{"reference": procedure_url}],
                "effectivePeriod": period,
                **value,
            },
        }

    # a therapy mode's law moves the leg with the patient, not the passive motion's controller
    who_moves = (
        f"controller {meta['controller']}" if mode == "passive" else f"{MODE_LABELS.get(mode, mode).lower()} mode"
    )
    entries: list[dict[str, Any]] = [
        {
            "fullUrl": patient_url,
            "resource": {
                "resourceType": "Patient",
                "identifier": [{"system": PATIENT_CODE, "value": record.patient["code"]}],
            },
        },
        {
            "fullUrl": procedure_url,
            "resource": {
                "resourceType": "Procedure",
                "identifier": [{"system": SESSION_ID, "value": str(sid)}],
                "status": _STATUS.get(s["state"], "unknown"),
                **({"statusReason": {"text": s["end_reason"]}} if s.get("end_reason") else {}),
                "code": {
                    "coding": [EXERCISE_THERAPY],
                    "text": f"Robot-assisted exercise ({MODE_LABELS.get(mode, mode).lower()}): "
                    f"{spec.get('exercise_type')}",
                },
                "subject": subject,
                "performedPeriod": period,
                **({"bodySite": [site(j) for j in joints]} if joints else {}),
                "note": [
                    {"text": f"{who_moves}, plant {meta['plant']}, {meta['software']} {meta['software_version']}"}
                ],
            },
        },
    ]
    for name, rom in (summ.get("rom_achieved") or {}).items():
        if not rom:
            continue
        joint = CLINICAL_JOINT[name]
        entries.append(
            observation(
                f"rom-{joint}",
                "rom-achieved",
                f"{side} {name.replace('_', ' ')} range achieved",
                bodySite=site(joint),
                valueQuantity=_deg(rom["range_deg"]),
                component=[
                    {"code": {"coding": [local("rom-min")]}, "valueQuantity": _deg(rom["min_deg"])},
                    {"code": {"coding": [local("rom-max")]}, "valueQuantity": _deg(rom["max_deg"])},
                ],
            )
        )
    if summ.get("repetitions") is not None:
        entries.append(
            observation(
                "repetitions",
                "repetitions",
                "repetitions completed",
                valueInteger=int(summ["repetitions"]),
                component=[
                    {
                        "code": {"coding": [local("repetitions-planned")]},
                        "valueInteger": int(record.prescription["derived"]["cycles"]),
                    }
                ],
            )
        )
    for joint, v in (summ.get("rms_error_deg") or {}).items():
        if v is None:
            continue
        peak = (summ.get("max_error_deg") or {}).get(joint)
        entries.append(
            observation(
                f"rms-error-{joint}",
                "rms-tracking-error",
                f"{joint} RMS tracking error",
                bodySite=site(joint),
                valueQuantity=_deg(v),
                **(
                    {"component": [{"code": {"coding": [local("max-tracking-error")]}, "valueQuantity": _deg(peak)}]}
                    if peak is not None
                    else {}
                ),
            )
        )
    entries += _participation(summ.get("participation"), observation)
    entries += _therapy(summ, observation, site)
    for k, e in enumerate(record.safety_events()):
        entries.append(
            {
                "fullUrl": _urn(sid, "issue", k),
                "resource": {
                    "resourceType": "DetectedIssue",
                    "status": "final",
                    "code": {"coding": [local("safety-trip")], "text": f"safety trip: {e.get('cause') or 'safety'}"},
                    "severity": "high",
                    "patient": subject,
                    "identifiedDateTime": _instant(start, e.get("t")),
                    "implicated": [{"reference": procedure_url}],
                    "detail": e["message"],
                },
            }
        )
    return {
        "resourceType": "Bundle",
        "type": "collection",
        "identifier": {"system": SESSION_ID, "value": str(sid)},
        "timestamp": datetime.now().astimezone().isoformat(),
        "entry": entries,
    }


def _therapy(summ: dict[str, Any], observation: Any, site: Any) -> list[dict[str, Any]]:
    """A therapy mode's Observations, from the summary's keys of ``app.live.summary.interaction_summary``
    (none for a passive session): participation (the patient's share of the positive work, with one
    component per repetition), the guidance per repetition (the value is the last repetition's), the active
    range of motion per joint, the patient's and the robot's work, and per joint the interaction torque's
    RMS with its peak as a component."""
    if summ.get("participation_pct") is None and summ.get("patient_work_j") is None:
        return []
    out: list[dict[str, Any]] = []
    reps = summ.get("per_repetition") or []

    def per_rep(key: str, code: str) -> list[dict[str, Any]]:
        return [
            {
                "code": {"coding": [local(code)], "text": f"repetition {r['repetition'] + 1}"},
                "valueQuantity": _quantity(r[key], "%"),
            }
            for r in reps
            if r.get(key) is not None
        ]

    if summ.get("participation_pct") is not None:
        out.append(
            observation(
                "participation-share",
                "participation",
                "patient participation (share of the positive work)",
                valueQuantity=_quantity(summ["participation_pct"], "%"),
                **({"component": c} if (c := per_rep("participation_pct", "participation")) else {}),
            )
        )
    guided = [r for r in reps if r.get("guidance_pct") is not None]
    if guided:
        out.append(
            observation(
                "guidance",
                "guidance",
                "robot guidance at the last repetition",
                valueQuantity=_quantity(guided[-1]["guidance_pct"], "%"),
                component=per_rep("guidance_pct", "guidance"),
            )
        )
    for joint, v in (summ.get("active_rom_deg") or {}).items():
        if v is not None:
            out.append(
                observation(
                    f"active-rom-{joint}",
                    "active-rom",
                    f"{joint} active range of motion",
                    bodySite=site(joint),
                    valueQuantity=_deg(v),
                )
            )
    work = [
        {"code": {"coding": [local(code)]}, "valueQuantity": _quantity(summ[key], "J")}
        for key, code in (("patient_work_j", "patient-work"), ("robot_work_j", "robot-work"))
        if summ.get(key) is not None
    ]
    if work:
        out.append(observation("work", "work", "work of the patient and of the robot", component=work))
    for joint, v in (summ.get("interaction_torque_rms_nm") or {}).items():
        if v is None:
            continue
        peak = (summ.get("interaction_torque_peak_nm") or {}).get(joint)
        out.append(
            observation(
                f"interaction-torque-{joint}",
                "interaction-torque-rms",
                f"{joint} interaction torque (RMS)",
                bodySite=site(joint),
                valueQuantity=_quantity(v, "N.m"),
                **(
                    {
                        "component": [
                            {
                                "code": {"coding": [local("interaction-torque-peak")]},
                                "valueQuantity": _quantity(peak, "N.m"),
                            }
                        ]
                    }
                    if peak is not None
                    else {}
                ),
            )
        )
    return out


def _participation(value: Any, observation: Any) -> list[dict[str, Any]]:
    """Participation given as a generic ``participation`` entry of the summary (a number, or a mapping
    ``name -> number`` giving one component each; a therapy mode's own ``participation_pct`` is
    :func:`_therapy`'s). Values are percentages (UCUM ``%``) unless the mapping has a ``unit`` (a UCUM code).
    """
    if value is None:
        return []
    if isinstance(value, (int, float)):
        value = {"overall": value}
    unit = str(value.get("unit", "%")) if isinstance(value, dict) else "%"
    items = {k: v for k, v in value.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    if not items:
        return []
    return [
        observation(
            "participation",
            "participation",
            "patient participation",
            component=[
                {"code": {"coding": [local("participation")], "text": name}, "valueQuantity": _quantity(v, unit)}
                for name, v in items.items()
            ],
        )
    ]
