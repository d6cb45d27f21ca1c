"""Therapy modes through the real service (issue 13, item 5): the prescription's mode fields (422 naming the
field), a live assist-as-needed session whose guidance the therapist changes (audited, bounded, 409 when it
cannot be), its summary with the patient's work and participation, and the interaction-torque trip."""

from __future__ import annotations

import time

import pytest

from app.live.reactions import AT_REST
from tests.support.service import Server, hip_rom, new_patient, new_session, wait_ended, wait_state


def _loc(r) -> list[str]:
    return [e["loc"][-1] for e in r.json()["detail"]]


@pytest.mark.parametrize(
    "fields, bad",
    [
        ({"mode": "passive", "patient_strength_pct": 30.0}, "patient_strength_pct"),
        ({"mode": "transparent"}, "patient_strength_pct"),
        ({"mode": "resistive", "patient_strength_pct": 50.0, "guidance_pct": 40.0}, "guidance_pct"),
        ({"mode": "active_assist", "resistance_nm": 5.0}, "resistance_nm"),
        ({"mode": "assist_as_needed", "guidance_pct": 120.0}, "guidance_pct"),
        ({"mode": "assist_as_needed", "patient_fatigue": True}, "patient_fatigue"),
        ({"mode": "assist_as_needed", "gains": {"Kp": [100, 100, 10]}}, "gains"),
        ({"mode": "sometimes"}, "mode"),
    ],
)
def test_mode_fields_are_refused_naming_the_field(srv: Server, fields: dict, bad: str) -> None:
    c = srv.client
    pid = new_patient(c)["id"]
    r = c.post("/api/v1/prescriptions", json=hip_rom(pid, **fields))
    assert r.status_code == 422, r.text
    assert bad in _loc(r), r.json()
    msg = next(e["msg"] for e in r.json()["detail"] if e["loc"][-1] == bad)
    assert "_pct" not in msg and "_nm" not in msg  # clinical words, not field names


def test_a_mode_prescription_shows_its_settings_and_the_interaction_limit(srv: Server) -> None:
    c = srv.client
    pid = new_patient(c)["id"]
    r = c.post(
        "/api/v1/prescriptions",
        json=hip_rom(pid, mode="assist_as_needed", guidance_pct=80.0, patient_strength_pct=60.0),
    )
    assert r.status_code == 201, r.text
    d = r.json()["derived"]
    assert d["mode"] == "assist_as_needed" and d["therapy"]["guidance_pct"] == 80.0
    assert d["stability"]["checked"] and d["stability"]["stable"]
    lim = d["therapy"]["interaction_limit_nm"]
    # above the leg's own weight along the plan (the robot may carry it) by the configured margin
    assert lim["hip"] > 30.0 + 10.0 and lim["knee"] > 25.0 and lim["ankle"] > 8.0
    passive = c.post("/api/v1/prescriptions", json=hip_rom(pid)).json()["derived"]
    assert passive["mode"] == "passive" and "therapy" not in passive


def test_assist_as_needed_session_guidance_live_and_summary(srv: Server) -> None:
    c = srv.client
    s = new_session(c, mode="assist_as_needed", patient_strength_pct=80.0, period_s=2.0, repetitions=4)
    sid = s["id"]
    assert c.post(f"/api/v1/sessions/{sid}/guidance", json={"guidance_pct": 50.0}).status_code == 409  # scheduled
    r = c.post(f"/api/v1/sessions/{sid}/start")
    assert r.status_code == 200 and r.json()["live"]["therapy_mode"] == "assist_as_needed"
    assert r.json()["live"]["guidance_pct"] == 100.0
    time.sleep(0.5)
    for bad in (-1.0, 101.0):
        r = c.post(f"/api/v1/sessions/{sid}/guidance", json={"guidance_pct": bad})
        assert r.status_code == 422 and _loc(r) == ["guidance_pct"]
    r = c.post(f"/api/v1/sessions/{sid}/guidance", json={"guidance_pct": 70.0})
    assert r.status_code == 200, r.text
    assert r.json()["command"]["applied"] and r.json()["live"]["guidance_pct"] == 70.0
    done = wait_state(c, sid, ("completed",), timeout=60)
    assert done["end_reason"].startswith("completed")
    wait_ended(srv, sid)
    summ = c.get(f"/api/v1/sessions/{sid}/summary").json()
    assert summ["mode"] == "assist_as_needed"
    # an able patient does part of the work: positive participation, the robot's share below all of it
    assert 5.0 < summ["participation_pct"] < 95.0
    assert summ["robot_work_j"] is not None and summ["patient_work_j"] is not None
    assert summ["active_rom_deg"]["hip"] > 30.0
    assert summ["interaction_torque_rms_nm"]["hip"] > 1.0
    g = summ["guidance_pct"]
    assert len(g) >= 4 and g[0] <= 100.0
    # the therapist's 70 % then the adaptation: the later repetitions are below full guidance
    assert max(g[2:]) < 90.0, g
    assert [r["repetition"] for r in summ["per_repetition"]] == list(range(len(g)))
    events = c.get(f"/api/v1/sessions/{sid}/events").json()["items"]
    assert any(e["message"].startswith("Guidance set to 70 %") for e in events)
    log = c.get("/api/v1/audit", params={"entity_type": "session", "entity_id": sid, "limit": 1000}).json()["items"]
    entry = next(e for e in log if e["action"] == "guidance")
    assert entry["detail"] == {"guidance_pct": 70.0}
    # an ended session's guidance cannot change
    assert c.post(f"/api/v1/sessions/{sid}/guidance", json={"guidance_pct": 50.0}).status_code == 409
    _fhir_has_the_therapy_measures(c, sid, summ)


def _fhir_has_the_therapy_measures(c, sid: int, summ: dict) -> None:
    """The session's FHIR Bundle (validated by fhir.resources) carries the summary's therapy measures."""
    from fhir.resources.R4B.bundle import Bundle

    b = Bundle.model_validate_json(c.get(f"/api/v1/sessions/{sid}/export.fhir.json").content)
    res = [e.resource for e in b.entry]
    proc = next(r for r in res if r.__resource_type__ == "Procedure")
    assert "assist as needed" in proc.code.text and "passive" not in proc.code.text, proc.code.text
    assert "assist as needed mode" in proc.note[0].text and "controller" not in proc.note[0].text, proc.note[0].text
    obs: dict = {}
    for r in res:
        if r.__resource_type__ == "Observation":
            obs.setdefault(r.code.coding[0].code, []).append(r)
    part = obs["participation"][0]
    assert float(part.valueQuantity.value) == pytest.approx(summ["participation_pct"], abs=1e-3)
    assert part.valueQuantity.code == "%" and len(part.component) == sum(
        r["participation_pct"] is not None for r in summ["per_repetition"]
    )
    guid = obs["guidance"][0]
    assert [float(x.valueQuantity.value) for x in guid.component] == pytest.approx(
        [r["guidance_pct"] for r in summ["per_repetition"]], abs=1e-3
    )
    rom = {o.bodySite.coding[0].code: float(o.valueQuantity.value) for o in obs["active-rom"]}
    assert rom["24136001"] == pytest.approx(summ["active_rom_deg"]["hip"], abs=1e-3)  # SNOMED CT hip joint
    work = {
        x.code.coding[0].code: (float(x.valueQuantity.value), x.valueQuantity.code) for x in obs["work"][0].component
    }
    assert work["patient-work"] == (pytest.approx(summ["patient_work_j"], abs=1e-3), "J")
    assert work["robot-work"] == (pytest.approx(summ["robot_work_j"], abs=1e-3), "J")
    hip_int = next(o for o in obs["interaction-torque-rms"] if o.bodySite.coding[0].code == "24136001")
    assert float(hip_int.valueQuantity.value) == pytest.approx(summ["interaction_torque_rms_nm"]["hip"], abs=1e-3)
    assert hip_int.valueQuantity.code == "N.m"
    assert float(hip_int.component[0].valueQuantity.value) == pytest.approx(
        summ["interaction_torque_peak_nm"]["hip"], abs=1e-3
    )


def test_guidance_is_refused_in_a_mode_without_it(srv: Server) -> None:
    c = srv.client
    sid = new_session(c, period_s=2.0, repetitions=1)["id"]
    c.post(f"/api/v1/sessions/{sid}/start")
    r = c.post(f"/api/v1/sessions/{sid}/guidance", json={"guidance_pct": 50.0})
    assert r.status_code == 409 and "passive" in r.text
    wait_state(c, sid, ("completed",), timeout=30)
    wait_ended(srv, sid)
    summ = c.get(f"/api/v1/sessions/{sid}/summary").json()
    assert summ["mode"] == "passive" and "participation_pct" not in summ


def test_a_push_on_the_leg_trips_the_interaction_limit_with_a_controlled_stop(srv: Server) -> None:
    c = srv.client
    sid = new_session(c, mode="active_assist", guidance_pct=100.0, period_s=4.0, repetitions=3)["id"]
    rx = c.get(f"/api/v1/prescriptions/{c.get(f'/api/v1/sessions/{sid}').json()['prescription_id']}").json()
    knee_limit = rx["derived"]["therapy"]["interaction_limit_nm"]["knee"]
    c.post(f"/api/v1/sessions/{sid}/start")
    time.sleep(0.5)
    # an external push on the shank that the robot holds against: the cuff carries it
    r = c.post(
        f"/api/v1/sessions/{sid}/disturbance",
        json={"joint": "knee", "magnitude_nm": 1.5 * knee_limit, "duration_s": 0.3},
    )
    assert r.status_code == 200
    end = wait_state(c, sid, ("aborted",), timeout=30)
    wait_ended(srv, sid)
    assert not end["estop_latched"]
    events = c.get(f"/api/v1/sessions/{sid}/events").json()["items"]
    trip = next(e for e in events if e["kind"] == "safety")
    assert trip["cause"] == "interaction_torque", trip
    assert trip["data"]["joint"] == "knee" and abs(trip["data"]["value"]) > knee_limit
    assert trip["data"]["drive_cut"] is False  # a controlled stop, not a cut
    assert "pushed against each other at the knee" in trip["data"]["clinical_message"]
    assert any(e["message"] == AT_REST for e in events), [(e["kind"], e["message"]) for e in events[5:]]


@pytest.mark.parametrize("mode, strength", [("transparent", 80.0), ("resistive", 60.0)])
def test_a_mode_in_which_the_patient_moves_runs_a_hip_session_to_its_end(
    srv: Server, mode: str, strength: float
) -> None:
    """Transparent and resistive hip sessions run to their end: the knee and the ankle are held at the plan (left
    free under the moving thigh, the first transparent hip session from the dashboard tripped on the ankle at
    0.6 s), the hip is the patient's, as far as his assessed limits (not the plan's range plus a margin), and
    his distance from the plan is measured, not a fault (a weak patient under the load tripped the tracking-error
    limit at 1.7 s)."""
    c = srv.client
    s = new_session(c, mode=mode, patient_strength_pct=strength)
    rx = c.get(f"/api/v1/prescriptions/{s['prescription_id']}").json()["derived"]
    assert rx["therapy"]["held_joints"] == ["knee", "ankle"]
    safety = rx["safety"]
    assert safety["e_max"][0] is None and safety["e_max"][1] is not None and safety["e_max"][2] is not None
    assert safety["rom_deg"][0][1] > 40.0 + 5.0  # the hip's own assessed limit, not the plan's 40 + 5
    assert c.post(f"/api/v1/sessions/{s['id']}/start").status_code == 200
    done = wait_state(c, s["id"], ("completed", "stopped", "aborted", "interrupted"), timeout=60)
    assert done["state"] == "completed", done["end_reason"]
    wait_ended(srv, s["id"])
    summ = c.get(f"/api/v1/sessions/{s['id']}/summary").json()
    assert summ["active_rom_deg"]["hip"] > 25.0
    assert summ["active_rom_deg"]["knee"] < 3.0 and summ["active_rom_deg"]["ankle"] < 3.0
