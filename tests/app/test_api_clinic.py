"""The therapist's product through the real service (issue 18, items 4-8): clinical messages, the CPM-like
prescription (version 2) and stored prescriptions keeping their meaning (migration 0005), protocols with a
progression capped at the assessed limit, the clinical record of a session and a patient's progress.

Sessions run in the service's own runner processes, to completion."""

from __future__ import annotations

import os

import json
import re
import time
from pathlib import Path

import pytest
from sqlalchemy import text

from tests.support.service import Server, hip_rom, new_patient, start_server, wait_ended

# what must never reach a person: internal field names, units glued to names, regular expressions
INTERNAL = re.compile(r"_(deg|s|m|kg|hz|nm|min|max)\b|\^\[|\$'|\\\\|spec_version|hold_flexion|patient_id")


def _err(r, field: str) -> dict:
    assert r.status_code == 422, r.text
    errs = [e for e in r.json()["detail"] if e["loc"][-1] == field]
    assert errs, r.json()
    return errs[0]


def _run_to_end(srv: Server, rx_id: int) -> int:
    c = srv.client
    sid = c.post("/api/v1/sessions", json={"prescription_id": rx_id}).json()["id"]
    c.post(f"/api/v1/sessions/{sid}/start").raise_for_status()
    wait_ended(srv, sid, timeout=60)
    return sid


def _live_status(c, sid: int, timeout: float = 10.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        live = c.get(f"/api/v1/sessions/{sid}").json().get("live") or {}
        if "planned_duration_s" in live:
            return live
        time.sleep(0.05)
    raise AssertionError(f"no live status of session {sid}")


# ---------------------------------------------------------------- item 4: words
def test_messages_name_the_quantity_not_the_field(srv: Server) -> None:
    c = srv.client
    body = {"code": "ok.1", "leg_side": "right", "body_mass_kg": 70, "height_m": 176}
    e = _err(c.post("/api/v1/patients", json=body), "height_m")
    assert "did you mean 1.76 m" in e["msg"] and e["ctx"]["le"] == 2.3
    e = _err(c.post("/api/v1/patients", json={**body, "height_m": 2.5}), "height_m")
    assert e["msg"] == "Height must be at most 2.3 m"
    e = _err(c.post("/api/v1/patients", json={**body, "height_m": 1.7, "code": "Jane Doe"}), "code")
    assert "letters, digits" in e["msg"] and "pattern" in e["ctx"]  # the pattern stays in ctx
    p = new_patient(c, knee_flexion_max_deg=90)
    bad = [
        {
            "patient_id": p["id"],
            "exercise_type": "knee_rom",
            "knee_flexion_min_deg": 60,
            "knee_flexion_max_deg": 10,
            "period_s": 8,
            "repetitions": 1,
        },
        {
            "patient_id": p["id"],
            "exercise_type": "knee_rom",
            "knee_flexion_min_deg": 0,
            "knee_flexion_max_deg": 100,
            "period_s": 8,
            "repetitions": 1,
        },
        {**hip_rom(p["id"]), "period_s": 0.6},
        {**hip_rom(p["id"]), "speed_deg_s": 20},
        {**hip_rom(p["id"]), "hold_s": 2},
        {**hip_rom(p["id"]), "warmup_cycles": -1, "repetitions": 0, "period_s": "fast", "bogus": 1},
        {**hip_rom(p["id"]), "repetitions": 5000},
    ]
    for b in bad:
        r = c.post("/api/v1/prescriptions", json=b)
        assert r.status_code == 422, r.text
        for e in r.json()["detail"]:
            assert not INTERNAL.search(e["msg"]), e
            assert e["loc"][0] == "body" and len(e["loc"]) >= 2  # the field stays in loc
    e = _err(c.post("/api/v1/prescriptions", json=bad[1]), "knee_flexion_max_deg")
    assert e["msg"].startswith("Knee flexion to 100° is above the patient's assessed limit of 90°")
    assert e["ctx"] == {"limit": 90.0, "source": "the patient's assessed limit"}
    e = _err(c.post("/api/v1/prescriptions", json=bad[2]), "period_s")
    assert "hip flexion speed" in e["msg"] and "°/s" in e["msg"] and e["ctx"]["limit"] == 90


# ---------------------------------------------------------------- item 5: CPM-like prescription
def test_pauses_are_added_to_the_cycle_and_speed_can_be_a_share_of_the_limit(srv: Server) -> None:
    """The issue's case: knee 10 -> 80 deg, 10 s and 3 s pauses. Version 1 took the pauses out of the 10 s (65.6
    deg/s); version 2 adds them (the motion keeps its 10 s: 26.25 deg/s, a 16 s cycle)."""
    c = srv.client
    p = new_patient(c)
    knee = {
        "patient_id": p["id"],
        "exercise_type": "knee_rom",
        "knee_flexion_min_deg": 10,
        "knee_flexion_max_deg": 80,
        "period_s": 10,
        "repetitions": 5,
    }
    old = c.post("/api/v1/prescriptions/preview", json={**knee, "spec_version": 1, "hold_s": 3}).json()["derived"]
    new = c.post("/api/v1/prescriptions/preview", json={**knee, "hold_flexion_s": 3, "hold_extension_s": 3}).json()
    d = new["derived"]
    assert old["peak_speed_deg_s"][1] == pytest.approx(65.625, abs=0.05) and old["period_s"] == 10
    assert d["peak_speed_deg_s"][1] == pytest.approx(1.875 * 70 / 5, abs=0.05) and d["period_s"] == 16
    # separate pauses: 3 s at 80 deg (flexion end), 1 s at 10 deg (extension end), in the planned trajectory
    r = c.post(
        "/api/v1/prescriptions/preview",
        params={"points": 4001},
        json={**knee, "hold_flexion_s": 3, "hold_extension_s": 1, "repetitions": 2},
    ).json()
    t, k = r["t"], r["knee_flexion_deg"]
    dt = t[1] - t[0]
    at_top = sum(dt for v in k if v > 80 - 1e-6)
    at_bottom = sum(dt for x, v in zip(t, k) if v < 10 + 1e-6 and x > r["derived"]["lead_in_s"] + 1)
    # (the previewed angles are rounded to 1e-3 deg: the minimum-jerk ends look flat ~0.04 s early and late)
    assert at_top == pytest.approx(2 * 3, abs=0.25) and at_bottom == pytest.approx(2 * 1, abs=0.25)
    assert r["derived"]["period_s"] == 14
    # speed as a share of the limit: 50 % of 90 deg/s
    r = c.post("/api/v1/prescriptions/preview", json={**knee, "period_s": None, "speed_percent": 50}).json()
    assert max(r["derived"]["peak_speed_deg_s"]) == pytest.approx(45, abs=0.2)
    assert r["derived"]["speed_limit_deg_s"] == 90


def test_warmup_cycles_run_before_and_apart_from_the_repetitions(srv: Server) -> None:
    c = srv.client
    p = new_patient(c)
    rx = c.post(
        "/api/v1/prescriptions",
        json=hip_rom(p["id"], hip_flexion_max_deg=20, period_s=2, warmup_cycles=2, repetitions=2),
    ).json()
    d = rx["derived"]
    assert d["cycles"] == 2 and d["warmup_cycles"] == 2 and d["warmup_s"] == 4
    sid = _run_to_end(srv, rx["id"])
    s = c.get(f"/api/v1/sessions/{sid}").json()
    assert s["state"] == "completed" and "completed 2 repetitions" in s["end_reason"]
    summ = c.get(f"/api/v1/sessions/{sid}/summary").json()
    assert summ["repetitions"] == 2 and summ["duration_s"] >= 8.0  # 2 warm-up + 2 repetitions of 2 s
    # the C3D's repetition events start after the warm-up
    rec = c.get(f"/api/v1/sessions/{sid}/record").json()
    assert rec["repetitions"] == 2 and rec["repetitions_prescribed"] == 2 and rec["warmup_cycles"] == 2


@pytest.mark.skipif(
    bool(os.environ.get("TEST_DATABASE_URL")),
    reason="builds a store of the release before as a SQLite file, then serves that file",
)
def test_stored_prescriptions_keep_their_meaning_after_migration_0005(tmp_path: Path) -> None:
    """A prescription stored by the release before (no spec_version; its hold inside the period, its warm-up
    among the repetitions) plans the same session after the upgrade."""
    from alembic import command

    from app.store.db import alembic_config, make_engine

    url = f"sqlite:///{tmp_path / 'rehab.db'}"
    engine = make_engine(url)
    cfg = alembic_config()
    old_spec = {
        "patient_id": 1,
        "exercise_type": "hip_rom",
        "hip_flexion_min_deg": 0.0,
        "hip_flexion_max_deg": 40.0,
        "knee_flexion_min_deg": None,
        "knee_flexion_max_deg": None,
        "ankle_dorsiflexion_min_deg": None,
        "ankle_dorsiflexion_max_deg": None,
        "period_s": 8.0,
        "speed_deg_s": None,
        "repetitions": 3,
        "duration_s": None,
        "hold_s": 2.0,
        "warmup_cycles": 1,
        "gait_scale": 1.0,
        "controller": "cgpd",
        "gains": None,
        "plant": "patient",
        "control_rate_hz": None,
        "max_speed_deg_s": None,
        "notes": "",
    }
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "0004")
        conn.execute(
            text(
                "INSERT INTO patients (id, code, leg_side, body_mass_kg, height_m, hip_flexion_min_deg, "
                "hip_flexion_max_deg, knee_flexion_min_deg, knee_flexion_max_deg, "
                "ankle_dorsiflexion_min_deg, ankle_dorsiflexion_max_deg, notes, created_at, updated_at) "
                "VALUES (1, 'OLD-1', 'left', 70, 1.7, -10, 120, 0, 135, -50, 20, '', CURRENT_TIMESTAMP, "
                "CURRENT_TIMESTAMP)"
            )
        )
        conn.execute(
            text(
                "INSERT INTO prescriptions (id, patient_id, exercise_type, controller, spec, derived, "
                "created_at) VALUES (1, 1, 'hip_rom', 'cgpd', :spec, :derived, CURRENT_TIMESTAMP)"
            ),
            {
                "spec": json.dumps(old_spec),
                "derived": json.dumps({"period_s": 8.0, "cycles": 3, "lead_in_s": 0.0, "duration_s": 24.0}),
            },
        )
    engine.dispose()
    srv = start_server(tmp_path)
    try:
        c = srv.client
        rx = c.get("/api/v1/prescriptions/1").json()
        assert rx["spec"]["spec_version"] == 1 and rx["spec"]["hold_s"] == 2.0
        body = {k: v for k, v in rx["spec"].items() if v is not None}
        d = c.post("/api/v1/prescriptions/preview", json=body).json()["derived"]
        # the old meaning: 3 cycles of 8 s (the 2 s holds inside), the warm-up the first of them
        assert (d["period_s"], d["cycles"], d["duration_s"], d["warmup_s"]) == (8.0, 3, 24.0, 0.0)
        assert d["peak_speed_deg_s"][0] == pytest.approx(1.875 * 40 / 2, abs=0.05)
        # the session the runner plans from the stored spec is that one
        sid = c.post("/api/v1/sessions", json={"prescription_id": 1}).json()["id"]
        c.post(f"/api/v1/sessions/{sid}/start").raise_for_status()
        live = _live_status(c, sid)
        assert live["planned_duration_s"] == 24.0 and live["cycles"] == 3
        c.post(f"/api/v1/sessions/{sid}/stop").raise_for_status()
        wait_ended(srv, sid)
    finally:
        srv.stop()


# ---------------------------------------------------------------- item 6: protocols and progression
def test_protocol_progresses_per_completed_session_and_never_beyond_the_assessed_limit(srv: Server) -> None:
    c = srv.client
    p = new_patient(c, knee_flexion_max_deg=70, treated_joint="knee")
    assert p["treated_joint"] == "knee"
    base = {
        "patient_id": p["id"],
        "exercise_type": "knee_rom",
        "knee_flexion_min_deg": 10,
        "knee_flexion_max_deg": 50,
        "period_s": 3,
        "repetitions": 1,
    }
    # a protocol beyond the assessed limit is refused, naming the field under "prescription"; nothing stored
    e = _err(
        c.post(
            f"/api/v1/patients/{p['id']}/protocols",
            json={"name": "too far", "prescription": {**base, "knee_flexion_max_deg": 80}},
        ),
        "knee_flexion_max_deg",
    )
    assert e["loc"] == ["body", "prescription", "knee_flexion_max_deg"] and e["ctx"]["limit"] == 70
    _err(
        c.post(
            f"/api/v1/patients/{p['id']}/protocols",
            json={
                "name": "gait",
                "progression_deg": 5,
                "prescription": {
                    "patient_id": p["id"],
                    "exercise_type": "gait",
                    "gait_scale": 0.3,
                    "period_s": 8,
                    "repetitions": 1,
                },
            },
        ),
        "progression_deg",
    )
    assert c.get(f"/api/v1/patients/{p['id']}/protocols").json() == []
    proto = c.post(
        f"/api/v1/patients/{p['id']}/protocols", json={"name": "Knee CPM", "prescription": base, "progression_deg": 15}
    ).json()
    assert proto["completed_sessions"] == 0 and proto["spec"]["knee_flexion_max_deg"] == 50
    nxt = c.get(f"/api/v1/protocols/{proto['id']}/next").json()
    assert nxt["prescription"]["knee_flexion_max_deg"] == 50 and nxt["valid"] and not nxt["capped"]
    # a stopped session does not progress the protocol; completed ones do, by 15 deg each
    rx = c.post("/api/v1/prescriptions", json=nxt["prescription"]).json()
    assert rx["protocol_id"] == proto["id"]
    sid = c.post("/api/v1/sessions", json={"prescription_id": rx["id"]}).json()["id"]
    c.post(f"/api/v1/sessions/{sid}/stop", json={"reason": "cancelled before it started"}).raise_for_status()
    assert c.get(f"/api/v1/protocols/{proto['id']}/next").json()["completed_sessions"] == 0
    maxima = []
    for _ in range(2):
        nxt = c.get(f"/api/v1/protocols/{proto['id']}/next").json()
        maxima.append(nxt["prescription"]["knee_flexion_max_deg"])
        rx = c.post("/api/v1/prescriptions", json=nxt["prescription"]).json()
        assert c.get(f"/api/v1/sessions/{_run_to_end(srv, rx['id'])}").json()["state"] == "completed"
    nxt = c.get(f"/api/v1/protocols/{proto['id']}/next").json()
    assert maxima == [50, 65]
    # 50 + 2 x 15 = 80 is beyond the assessed 70: capped there, and said so
    assert nxt["prescription"]["knee_flexion_max_deg"] == 70 and nxt["capped"] and nxt["completed_sessions"] == 2
    assert nxt["joints"]["knee_flexion"]["allowed_deg"] == [0.0, 70.0] and nxt["valid"]
    # the patient reassessed tighter: the cap follows the new limit
    c.patch(f"/api/v1/patients/{p['id']}", json={"knee_flexion_max_deg": 60}).raise_for_status()
    assert c.get(f"/api/v1/protocols/{proto['id']}/next").json()["prescription"]["knee_flexion_max_deg"] == 60
    # a prescription of another patient's protocol is refused
    q = new_patient(c)
    _err(
        c.post("/api/v1/prescriptions", json={**base, "patient_id": q["id"], "protocol_id": proto["id"]}), "protocol_id"
    )
    # archived, not deleted
    c.patch(f"/api/v1/protocols/{proto['id']}", json={"archived": True}).raise_for_status()
    assert c.get(f"/api/v1/patients/{p['id']}/protocols").json() == []
    assert c.get(f"/api/v1/patients/{p['id']}/protocols", params={"archived": True}).json()[0]["archived"]
    # treated joint: null clears it
    assert c.patch(f"/api/v1/patients/{p['id']}", json={"treated_joint": None}).json()["treated_joint"] is None


# ---------------------------------------------------------------- item 8: the record and the progress
def test_record_and_progress_exclude_the_lead_in_from_the_achieved_range(srv: Server) -> None:
    """Knee 20-50 deg from rest at 0 deg: the whole record's range starts at 0 (the lead-in), the range achieved
    within the exercise at the prescribed 20 deg."""
    c = srv.client
    p = new_patient(c, "PROG-1", knee_flexion_max_deg=80)
    rx = c.post(
        "/api/v1/prescriptions",
        json={
            "patient_id": p["id"],
            "exercise_type": "knee_rom",
            "knee_flexion_min_deg": 20,
            "knee_flexion_max_deg": 50,
            "period_s": 3,
            "repetitions": 2,
        },
    ).json()
    sid = _run_to_end(srv, rx["id"])
    whole = c.get(f"/api/v1/sessions/{sid}/summary").json()["rom_achieved"]["knee_flexion"]
    rec = c.get(f"/api/v1/sessions/{sid}/record").json()
    ach = rec["achieved_deg"]["knee_flexion"]
    assert whole["min_deg"] < 2  # the rest pose, before the lead-in
    assert 18 < ach["min_deg"] < 22 and 48 < ach["max_deg"] < 52, ach
    assert rec["prescribed_deg"]["knee_flexion"] == [20, 50] and rec["prescribed_deg"]["hip_flexion"] == [0, 0]
    assert rec["therapist"] == "admin" and rec["started_at"].endswith("Z")
    # the therapist's note is kept with the record (and audited)
    c.put(
        f"/api/v1/sessions/{sid}/note", json={"therapist": "A. Physio", "comments": "Tolerated well."}
    ).raise_for_status()
    rec = c.get(f"/api/v1/sessions/{sid}/record").json()
    assert rec["therapist"] == "A. Physio" and rec["note"]["comments"] == "Tolerated well."
    # a second session, paused and stopped by the therapist: its pause and stop are in the record with reasons
    sid2 = c.post("/api/v1/sessions", json={"prescription_id": rx["id"]}).json()["id"]
    c.post(f"/api/v1/sessions/{sid2}/start").raise_for_status()
    c.post(f"/api/v1/sessions/{sid2}/pause").raise_for_status()
    c.post(f"/api/v1/sessions/{sid2}/stop", json={"reason": "patient tired"}).raise_for_status()
    wait_ended(srv, sid2)
    prog = c.get(f"/api/v1/patients/{p['id']}/progress").json()
    assert [s["session_id"] for s in prog["sessions"]] == [sid, sid2]
    assert prog["assessed_limits_deg"]["knee_flexion"] == {"min_deg": 0.0, "max_deg": 80.0}
    first, second = prog["sessions"]
    assert first["achieved_deg"]["knee_flexion"]["min_deg"] == pytest.approx(ach["min_deg"])
    assert first["repetitions"] == 2 and first["repetitions_prescribed"] == 2 and first["exercise"] == "Knee ROM"
    it = second["interruptions"]
    assert it["pauses"] == 1 and it["stops"] == 1
    assert any("patient tired" in e["message"] for e in it["items"])
    audit = c.get("/api/v1/audit", params={"entity_type": "patient", "entity_id": p["id"]}).json()["items"]
    assert any(a["action"] == "read_progress" for a in audit)
