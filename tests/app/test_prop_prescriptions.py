"""Property-based tests (hypothesis) of exercise prescriptions.

* Any prescription that ``app.live.plan.build_plan`` accepts plans a
  trajectory that stays inside the combined limits (patient's assessed limits
  ∩ clinical norms ∩ hardware stops, in clinical degrees), inside the safety
  supervisor's ROM, and under the speed limit; any it rejects raises a
  ``FieldError`` naming request fields.
* Through the API: the preview and the store agree (accepted by one ⇔ by the
  other), a previewed trajectory is inside the limits, and a rejected
  prescription changes nothing in the store.
"""

from __future__ import annotations

import types
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from app.errors import FieldError
from app.live.plan import JOINT_FIELDS, SINGLE, _allowed, build_plan, patient_rom_deg
from app.api.schemas import PrescriptionCreate
from app.settings import Settings
from tests.support.service import new_patient
from core.clinical import CLINICAL_NORMS_DEG, joint_to_clinical_deg

TOL = 1e-6  # deg


@st.composite
def patients(draw: Any) -> types.SimpleNamespace:
    """A patient with ordered assessed limits, mostly overlapping the norms, sometimes narrower or wider."""
    lim = {}
    for i, j in enumerate(JOINT_FIELDS):
        lo_n, hi_n = CLINICAL_NORMS_DEG[i]
        a = draw(st.floats(lo_n - 20, hi_n - 5, allow_nan=False))
        b = draw(st.floats(a + 1, hi_n + 20, allow_nan=False))
        lim[f"{j}_min_deg"], lim[f"{j}_max_deg"] = a, b
    return types.SimpleNamespace(body_mass_kg=draw(st.floats(40, 120)), height_m=draw(st.floats(1.4, 2.0)), **lim)


@st.composite
def prescriptions(draw: Any, patient: Any = None) -> dict:
    """Mostly plausible prescriptions (ranges inside the patient's allowed box), some hostile ones."""
    kind = draw(st.sampled_from(["hip_rom", "knee_rom", "ankle_rom", "combined", "gait"]))
    body: dict[str, Any] = {"patient_id": 1, "exercise_type": kind}
    box = (
        _allowed(patient_rom_deg(patient))[:2]
        if patient is not None
        else (CLINICAL_NORMS_DEG[:, 0], CLINICAL_NORMS_DEG[:, 1])
    )
    for i, j in enumerate(JOINT_FIELDS):
        if kind in SINGLE and SINGLE[kind] != i:
            continue
        if draw(st.integers(0, 3)) == 0 and kind not in SINGLE:
            continue
        lo_b, hi_b = float(box[0][i]), float(box[1][i])
        if hi_b > lo_b + 1 and draw(st.integers(0, 3)) > 0:
            a = draw(st.floats(lo_b, hi_b - 1))
            b = draw(st.floats(a + 0.5, hi_b))
        else:  # anywhere, also outside every limit and unordered
            a = draw(st.floats(lo_b - 30, hi_b + 10))
            b = draw(st.floats(lo_b - 10, hi_b + 30))
        body[f"{j}_min_deg"], body[f"{j}_max_deg"] = a, b
    version = draw(st.sampled_from([2, 2, 2, 1]))
    body["spec_version"] = version
    pace = draw(st.sampled_from(["period", "period", "speed", "percent", "default"]))
    if pace == "period":
        body["period_s"] = draw(st.floats(0.5, 30.0))
    elif pace == "speed":
        body["speed_deg_s"] = draw(st.floats(1.0, 150.0))
    elif pace == "percent" and version == 2:
        body["speed_percent"] = draw(st.floats(5.0, 100.0))
    if draw(st.booleans()):
        body["repetitions"] = draw(st.integers(1, 3))
    else:
        body["duration_s"] = draw(st.floats(1.0, 60.0))
    if version == 1:
        body["hold_s"] = draw(st.sampled_from([0.0, 0.0, 0.5, 2.0]))
    else:
        body["hold_flexion_s"] = draw(st.sampled_from([0.0, 0.0, 0.5, 3.0]))
        body["hold_extension_s"] = draw(st.sampled_from([0.0, 0.0, 0.5, 3.0]))
    body["warmup_cycles"] = draw(st.integers(0, 2))
    if kind == "gait":
        body["gait_scale"] = draw(st.floats(0.05, 1.0))
    body["controller"] = draw(st.sampled_from(["cgpd", "idpd", "fuzzy"]))
    body["plant"] = draw(st.sampled_from(["ideal", "patient", "mismatch"]))
    if draw(st.integers(0, 3)) == 0:
        body["control_rate_hz"] = draw(st.sampled_from([1000.0, 2000.0, 4000.0, 1500.0]))
    if draw(st.integers(0, 3)) == 0:
        body["max_speed_deg_s"] = draw(st.floats(5.0, 120.0))
    return body


def check_plan(ex: Any, patient: Any, max_speed: float) -> None:
    """The planned motion stays inside the combined limits, the safety ROM and the speed limit."""
    lo, hi, _, _ = _allowed(patient_rom_deg(patient))
    t = np.linspace(0.0, ex.duration, 4001)
    q, qd, _ = ex.trajectory.evaluate(t)
    clin = joint_to_clinical_deg(q)
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd))
    assert np.all(clin >= lo - TOL) and np.all(clin <= hi + TOL), (clin.min(0), clin.max(0), lo, hi)
    assert np.all(q >= ex.limits.q_min - 1e-9) and np.all(q <= ex.limits.q_max + 1e-9)
    assert np.degrees(np.abs(qd)).max() <= max_speed + 1e-6
    # the repetitions counted are the prescribed ones: all of them at the end, none before the first one starts
    assert ex.repetitions_done(ex.duration) == ex.cycles
    assert ex.repetitions_done(ex.lead_in + ex.warmup) == 0
    d = ex.derived
    if d["spec_version"] == 2:  # the pauses are added to the motion, the warm-up comes before, apart
        assert d["period_s"] == pytest.approx(d["motion_period_s"] + d["hold_flexion_s"] + d["hold_extension_s"])
        assert d["duration_s"] == pytest.approx(d["lead_in_s"] + (d["warmup_cycles"] + d["cycles"]) * d["period_s"])


SETTINGS = Settings(data_dir="/tmp/rehab-prop-unused", viewer=False)
FIELDS = set(PrescriptionCreate.model_fields)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(patient=patients(), data=st.data())
def test_accepted_prescriptions_stay_inside_the_limits(patient: Any, data: Any) -> None:
    body = data.draw(prescriptions(patient))
    spec = PrescriptionCreate(**body)
    try:
        ex = build_plan(spec, patient, SETTINGS)
    except FieldError as exc:
        event(f"rejected: {exc.errors[0]['loc'][1]}")
        for e in exc.errors:
            assert e["loc"][0] == "body" and e["loc"][1] in FIELDS, e
            assert e["msg"]
        return
    event("accepted")
    speed = (
        SETTINGS.max_speed_deg_s
        if spec.max_speed_deg_s is None
        else min(SETTINGS.max_speed_deg_s, spec.max_speed_deg_s)
    )
    check_plan(ex, patient, speed)


def _store_counts(c: Any, pid: int) -> tuple:
    rx = c.get("/api/v1/prescriptions", params={"patient_id": pid}).json()["total"]
    ses = c.get("/api/v1/sessions", params={"patient_id": pid}).json()["total"]
    pat = c.get(f"/api/v1/patients/{pid}").json()
    return rx, ses, pat


@pytest.fixture(scope="module")
def prop_patient(srv: Any) -> dict:
    return new_patient(srv.client, "PROP-1", hip_flexion_max_deg=90.0, knee_flexion_max_deg=100.0)


@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_api_preview_and_store_agree_and_rejections_change_nothing(srv: Any, prop_patient: dict, data: Any) -> None:
    c, pid = srv.client, prop_patient["id"]
    body = data.draw(prescriptions(types.SimpleNamespace(**prop_patient)))
    body = {**body, "patient_id": pid}
    before = _store_counts(c, pid)
    pv = c.post("/api/v1/prescriptions/preview", params={"points": 2000}, json=body)
    assert pv.status_code in (200, 422), pv.text
    assert _store_counts(c, pid) == before  # a preview never stores anything
    r = c.post("/api/v1/prescriptions", json=body)
    assert (r.status_code == 201) == (pv.status_code == 200), (pv.text[:300], r.text[:300])
    event(f"api: {r.status_code}")
    if r.status_code == 422:
        assert _store_counts(c, pid) == before
        for e in r.json()["detail"]:
            assert e["loc"][0] == "body" and e["loc"][1] in FIELDS, e
        return
    assert _store_counts(c, pid)[0] == before[0] + 1
    p = types.SimpleNamespace(**prop_patient)
    lo, hi, _, _ = _allowed(patient_rom_deg(p))
    clin = np.stack([pv.json()[f"{j}_deg"] for j in JOINT_FIELDS], axis=1)
    assert np.all(clin >= lo - 1e-3) and np.all(clin <= hi + 1e-3)  # rounded to 1e-3 deg


def test_a_patient_with_no_placeable_range_is_refused_by_name() -> None:
    """Found by the property above: a patient whose assessed knee range lies wholly below the clinical norm
    (the intersection is empty) got a hip exercise that held the knee at the assessed maximum, outside the
    norm. No joint can be placed there, so the plan is refused on the patient, in clinical words."""
    lim = {}
    for i, j in enumerate(JOINT_FIELDS):
        lo_n, hi_n = CLINICAL_NORMS_DEG[i]
        lim[f"{j}_min_deg"], lim[f"{j}_max_deg"] = float(lo_n), float(hi_n)
    knee_lo = float(CLINICAL_NORMS_DEG[1, 0])
    lim["knee_flexion_min_deg"], lim["knee_flexion_max_deg"] = knee_lo - 20.0, knee_lo - 1.0
    patient = types.SimpleNamespace(body_mass_kg=70.0, height_m=1.7, **lim)
    spec = PrescriptionCreate(
        patient_id=1, exercise_type="hip_rom", hip_flexion_min_deg=0.0, hip_flexion_max_deg=1.0, plant="ideal"
    )
    with pytest.raises(FieldError) as err:
        build_plan(spec, patient, SETTINGS)
    (e,) = err.value.errors
    assert e["loc"] == ["body", "patient_id"] and "knee flexion range" in e["msg"] and "_deg" not in e["msg"], e
