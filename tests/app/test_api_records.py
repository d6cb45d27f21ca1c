"""Patients and prescriptions: creation, validation against limits (422 naming field and limit), lists."""

from __future__ import annotations

import importlib.util

import pytest

from tests.support.service import Server, hip_rom, new_patient


def _err(r, field: str) -> dict:
    assert r.status_code == 422, r.text
    for e in r.json()["detail"]:
        if e["loc"][-1] == field:
            return e
    raise AssertionError(f"no error for {field}: {r.json()}")


def test_patient_create_defaults_search_update(srv: Server) -> None:
    c = srv.client
    p = new_patient(c, "KNEE-007", leg_side="left", knee_flexion_max_deg=90)
    assert p["hip_flexion_max_deg"] == 120 and p["knee_flexion_max_deg"] == 90 and p["leg_side"] == "left"
    assert (
        c.post(
            "/api/v1/patients", json={"code": "KNEE-007", "leg_side": "left", "body_mass_kg": 70, "height_m": 1.7}
        ).status_code
        == 409
    )
    found = c.get("/api/v1/patients", params={"q": "knee-0"}).json()
    assert found["total"] == 1 and found["items"][0]["code"] == "KNEE-007"
    r = c.patch(f"/api/v1/patients/{p['id']}", json={"body_mass_kg": 80.5, "notes": "after week 2"})
    assert r.status_code == 200 and r.json()["body_mass_kg"] == 80.5
    # limits must stay ordered: 422 and nothing changes
    r = c.patch(f"/api/v1/patients/{p['id']}", json={"knee_flexion_min_deg": 100})
    assert _err(r, "knee_flexion_max_deg")["ctx"]["limit"] == 100
    assert c.get(f"/api/v1/patients/{p['id']}").json()["knee_flexion_min_deg"] == 0
    assert c.get("/api/v1/patients/999999").status_code == 404


def test_prescription_valid_and_derived(srv: Server) -> None:
    c = srv.client
    p = new_patient(c)
    # version 1 (what stored prescriptions mean): the holds inside the period, the warm-up among the repetitions
    r = c.post("/api/v1/prescriptions", json=hip_rom(p["id"], spec_version=1, hold_s=0.5, warmup_cycles=1))
    assert r.status_code == 201, r.text
    d = r.json()["derived"]
    assert d["cycles"] == 2 and d["period_s"] == 4.0 and d["warmup_s"] == 0
    # version 2 (the default): the pauses added to the period, the warm-up before and apart from the repetitions
    r = c.post(
        "/api/v1/prescriptions", json=hip_rom(p["id"], hold_flexion_s=0.5, hold_extension_s=1.0, warmup_cycles=1)
    )
    assert r.status_code == 201, r.text
    d2 = r.json()["derived"]
    assert r.json()["spec"]["spec_version"] == 2
    assert d2["cycles"] == 2 and d2["period_s"] == 5.5 and d2["warmup_s"] == 5.5
    assert d2["duration_s"] == pytest.approx(d2["lead_in_s"] + 3 * 5.5)
    assert d["safety"]["rom_deg"][0][1] <= 45.0 + 1e-6  # prescription + 5 deg margin
    assert d["peak_speed_deg_s"][0] <= 90
    # by speed instead of period, and by duration instead of repetitions
    r = c.post(
        "/api/v1/prescriptions",
        json={
            "patient_id": p["id"],
            "exercise_type": "knee_rom",
            "knee_flexion_min_deg": 5,
            "knee_flexion_max_deg": 60,
            "speed_deg_s": 30,
            "duration_s": 30,
        },
    )
    assert r.status_code == 201, r.text
    assert abs(max(r.json()["derived"]["peak_speed_deg_s"]) - 30) < 0.5
    r = c.post(
        "/api/v1/prescriptions",
        json={"patient_id": p["id"], "exercise_type": "gait", "gait_scale": 0.5, "period_s": 8, "repetitions": 3},
    )
    assert r.status_code == 201, r.text
    r = c.post("/api/v1/prescriptions/preview", json=hip_rom(p["id"]))
    assert r.status_code == 200 and max(r.json()["hip_flexion_deg"]) == pytest.approx(40, abs=0.1)
    lst = c.get("/api/v1/prescriptions", params={"patient_id": p["id"]}).json()
    assert lst["total"] == 4


def test_prescription_rejections_name_field_and_limit(srv: Server) -> None:
    c = srv.client
    p = new_patient(c, hip_flexion_max_deg=70)
    before = c.get("/api/v1/prescriptions", params={"patient_id": p["id"]}).json()["total"]
    # beyond the patient's assessed limit
    e = _err(c.post("/api/v1/prescriptions", json=hip_rom(p["id"], hip_flexion_max_deg=80)), "hip_flexion_max_deg")
    assert e["ctx"]["limit"] == 70 and "patient" in e["msg"]
    # beyond the clinical norm (knee norm 0..135; patient default = norm)
    e = _err(
        c.post(
            "/api/v1/prescriptions",
            json={
                "patient_id": p["id"],
                "exercise_type": "knee_rom",
                "knee_flexion_min_deg": -10,
                "knee_flexion_max_deg": 40,
                "period_s": 6,
                "repetitions": 1,
            },
        ),
        "knee_flexion_min_deg",
    )
    assert e["ctx"]["limit"] == 0
    # too fast for the speed limit
    e = _err(c.post("/api/v1/prescriptions", json=hip_rom(p["id"], hip_flexion_max_deg=60, period_s=1.0)), "period_s")
    assert e["ctx"]["limit"] == 90 and "°/s" in e["msg"] and "period_s" not in e["msg"]
    e = _err(c.post("/api/v1/prescriptions", json=hip_rom(p["id"], max_speed_deg_s=10)), "period_s")
    assert e["ctx"]["limit"] == 10
    # min above max, missing range, both period and speed, session too long
    _err(c.post("/api/v1/prescriptions", json=hip_rom(p["id"], hip_flexion_min_deg=50)), "hip_flexion_max_deg")
    _err(
        c.post(
            "/api/v1/prescriptions",
            json={"patient_id": p["id"], "exercise_type": "hip_rom", "period_s": 5, "repetitions": 1},
        ),
        "hip_flexion_min_deg",
    )
    _err(c.post("/api/v1/prescriptions", json=hip_rom(p["id"], speed_deg_s=20)), "speed_deg_s")
    _err(c.post("/api/v1/prescriptions", json=hip_rom(p["id"], repetitions=2000)), "repetitions")
    # control rate that is not a whole number of integration steps
    _err(c.post("/api/v1/prescriptions", json=hip_rom(p["id"], control_rate_hz=3000)), "control_rate_hz")
    # gains the controller does not take
    _err(c.post("/api/v1/prescriptions", json=hip_rom(p["id"], gains={"Kp": -5})), "gains")
    _err(c.post("/api/v1/prescriptions", json=hip_rom(p["id"], gains={"bogus": 1})), "gains")
    # gait too large for a restricted patient
    q = new_patient(c, knee_flexion_max_deg=30)
    _err(
        c.post(
            "/api/v1/prescriptions",
            json={"patient_id": q["id"], "exercise_type": "gait", "period_s": 8, "repetitions": 1},
        ),
        "gait_scale",
    )
    assert c.get("/api/v1/prescriptions", params={"patient_id": p["id"]}).json()["total"] == before
    assert c.post("/api/v1/prescriptions", json=hip_rom(999999)).status_code == 404


@pytest.mark.skipif(importlib.util.find_spec("core.stability") is None, reason="core.stability not there yet")
def test_unstable_gains_rejected_by_stability_check(srv: Server) -> None:
    c = srv.client
    p = new_patient(c)
    # the paper's CGPD gains are unstable when sampled at 1 kHz (docs/design.md): refused
    r = c.post(
        "/api/v1/prescriptions", json=hip_rom(p["id"], plant="ideal", gains={"Kp": 450, "Kd": 50}, control_rate_hz=1000)
    )
    e = _err(r, "gains")
    assert "stability" in e["msg"]
    # on the patient plant at its 1 kHz they are unstable along the motion (the ankle: core.scenarios), refused
    r = c.post("/api/v1/prescriptions", json=hip_rom(p["id"], plant="patient", gains={"Kp": 450, "Kd": 50}))
    assert "stability" in _err(r, "gains")["msg"]
    # the same gains at 4 kHz on the leg with the patient's segments attached: accepted
    r = c.post(
        "/api/v1/prescriptions",
        json=hip_rom(p["id"], plant="patient", gains={"Kp": 450, "Kd": 50}, control_rate_hz=4000),
    )
    assert r.status_code == 201, r.text
    assert r.json()["derived"]["stability"]["stable"] is True
