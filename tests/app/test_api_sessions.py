"""Session lifecycle, the state machine (409 on wrong transitions), the log, samples, exports."""

from __future__ import annotations

import csv
import io
import json
import time

import numpy as np
import pytest
from datetime import datetime, timedelta, timezone

from app.live.reactions import AT_REST
from tests.support.service import Server, new_patient, new_session, wait_ended, wait_state


def test_lifecycle_pause_resume_complete(srv: Server) -> None:
    c = srv.client
    s = new_session(c, period_s=2.0, repetitions=2)
    sid = s["id"]
    assert s["state"] == "scheduled"
    for wrong in ("pause", "resume", "reset"):
        assert c.post(f"/api/v1/sessions/{sid}/{wrong}").status_code == 409
    r = c.post(f"/api/v1/sessions/{sid}/start")
    assert r.status_code == 200 and r.json()["state"] == "running"
    assert c.post(f"/api/v1/sessions/{sid}/start").status_code == 409
    assert c.post(f"/api/v1/sessions/{sid}/resume").status_code == 409
    time.sleep(0.6)
    r = c.post(f"/api/v1/sessions/{sid}/pause")
    assert r.status_code == 200 and r.json()["state"] == "paused"
    assert c.post(f"/api/v1/sessions/{sid}/pause").status_code == 409
    t_pause = r.json()["live"]["exercise_t"]
    time.sleep(0.6)
    live = c.get(f"/api/v1/sessions/{sid}").json()["live"]
    assert live["mode"] == "paused" and live["exercise_t"] - t_pause < 0.1  # the exercise clock stands still
    assert live["sim_t"] > live["exercise_t"] + 0.4  # the device keeps holding the leg
    assert c.post(f"/api/v1/sessions/{sid}/resume").json()["state"] == "running"
    done = wait_state(c, sid, ("completed",), timeout=30)
    assert done["ended_at"] and done["end_reason"].startswith("completed")
    wait_ended(srv, sid)
    for wrong in ("start", "pause", "resume", "stop"):
        assert c.post(f"/api/v1/sessions/{sid}/{wrong}").status_code == 409
    # an emergency stop on a session that has ended is harmless: 200 with the final state, nothing changes
    r = c.post(f"/api/v1/sessions/{sid}/emergency-stop")
    assert r.status_code == 200 and r.json()["state"] == "completed" and not r.json()["estop_latched"]
    summ = c.get(f"/api/v1/sessions/{sid}/summary").json()
    assert summ["repetitions"] == 2 and summ["safety_events"] == 0
    assert 39 < summ["rom_achieved"]["hip_flexion"]["max_deg"] < 42
    assert summ["duration_s"] > 5.0  # 4 s of exercise + settle + the paused stretch
    assert summ["max_error_deg"]["hip"] < 10 and summ["peak_torque_nm"]["hip"] > 10
    events = c.get(f"/api/v1/sessions/{sid}/events").json()["items"]
    kinds = [e["message"].split(" by ")[0] for e in events if e["kind"] == "state"]
    assert kinds[:4] == ["session scheduled", "session started", "session paused", "session resumed"]
    # an API client's session on a service that allows it runs unsupervised, and the log says so
    assert (
        any(e["cause"] == "unsupervised" for e in events) and not c.get(f"/api/v1/sessions/{sid}").json()["supervised"]
    )


def test_samples_paging_decimation_and_exports(srv: Server) -> None:
    c = srv.client
    sid = new_session(c, period_s=2.0, repetitions=1)["id"]
    c.post(f"/api/v1/sessions/{sid}/start")
    wait_state(c, sid, ("completed",))
    wait_ended(srv, sid)
    rate = c.get(f"/api/v1/prescriptions/{c.get(f'/api/v1/sessions/{sid}').json()['prescription_id']}").json()[
        "derived"
    ]["control_rate_hz"]
    first = c.get(f"/api/v1/sessions/{sid}/samples", params={"limit": 1000}).json()
    total = first["total"]
    assert 3.0 * rate <= total <= 3.05 * rate  # full (control) rate over 2 s of exercise + 1 s settle
    assert first["n"] == 1000 and first["next_offset"] == 1000 and first["index"][:3] == [0, 1, 2]
    assert abs(first["t"][1] - first["t"][0] - 1 / rate) < 1e-9
    nxt = c.get(f"/api/v1/sessions/{sid}/samples", params={"offset": 1000, "limit": 1000}).json()
    assert nxt["index"][0] == 1000 and nxt["t"][0] > first["t"][-1]
    dec = c.get(f"/api/v1/sessions/{sid}/samples", params={"decimate": 400, "limit": 5000}).json()
    assert dec["index"][:3] == [0, 400, 800] and dec["next_offset"] is None
    auto = c.get(f"/api/v1/sessions/{sid}/samples", params={"max_points": 100}).json()
    assert 50 <= auto["n"] <= 100
    win = c.get(f"/api/v1/sessions/{sid}/samples", params={"t_from": 1.0, "t_to": 1.5, "limit": 20000}).json()
    assert min(win["t"]) >= 1.0 and max(win["t"]) <= 1.5 and win["n"] >= 0.5 * rate - 1
    for key in ("q", "qd", "q_ref", "qd_ref", "tau", "error", "clinical_deg", "clinical_ref_deg"):
        assert len(first[key]) == 1000 and len(first[key][0]) == 3
    r = c.get(f"/api/v1/sessions/{sid}/export.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(r.text)))
    assert rows[0][:4] == ["t", "q_hip", "q_knee", "q_ankle"] and len(rows) == total + 1
    assert abs(float(rows[1001][0]) - nxt["t"][0]) < 1e-9
    assert abs(float(rows[1][1]) - first["q"][0][0]) < 1e-6
    r = c.get(f"/api/v1/sessions/{sid}/export.json", params={"decimate": 10})
    d = json.loads(r.text)
    assert d["session"]["id"] == sid and d["summary"]["repetitions"] == 1 and d["events"]
    assert len(d["samples"]["rows"]) == (total + 9) // 10 and d["samples"]["columns"][0] == "t"


def test_stop_is_a_controlled_stop(srv: Server) -> None:
    c = srv.client
    sid = new_session(c, period_s=4.0, repetitions=3, controller="idpd")["id"]
    c.post(f"/api/v1/sessions/{sid}/start")
    time.sleep(1.0)
    r = c.post(f"/api/v1/sessions/{sid}/stop", json={"reason": "patient asked"})
    assert r.status_code == 200 and r.json()["state"] == "stopped"
    assert "patient asked" in r.json()["end_reason"]
    wait_ended(srv, sid)
    s = c.get(f"/api/v1/sessions/{sid}").json()
    assert s["state"] == "stopped"
    samples = c.get(f"/api/v1/sessions/{sid}/samples", params={"max_points": 2000}).json()
    # the leg was brought to rest after the stop (about 1 s of holding recorded)
    assert samples["t"][-1] > 1.8
    assert max(abs(v) for v in samples["qd"][-1]) < 0.05
    last = [row[0] for row in samples["clinical_deg"][-50:]]
    assert max(last) - min(last) < 0.5  # held still
    msgs = [e["message"] for e in c.get(f"/api/v1/sessions/{sid}/events").json()["items"]]
    assert AT_REST in msgs


def test_emergency_stop_latches_until_reset(srv: Server) -> None:
    c = srv.client
    p = new_patient(c)
    sid = new_session(c, p["id"], period_s=4.0, repetitions=3)["id"]
    other = new_session(c, p["id"], period_s=2.0, repetitions=1)["id"]
    c.post(f"/api/v1/sessions/{sid}/start")
    time.sleep(0.8)
    r = c.post(f"/api/v1/sessions/{sid}/emergency-stop", json={"reason": "spasm"})
    assert r.status_code == 200 and r.json()["state"] == "aborted" and r.json()["estop_latched"]
    # pressing it again is harmless
    assert c.post(f"/api/v1/sessions/{sid}/emergency-stop").status_code == 200
    wait_ended(srv, sid)
    s = c.get(f"/api/v1/sessions/{sid}").json()
    assert s["sim_t"] < 1.5  # the drive was cut at once: no controlled settling
    summary = c.get(f"/api/v1/sessions/{sid}/summary").json()
    assert summary["drive_cut_t"] == pytest.approx(s["sim_t"])
    # after the cut the leg's motion on its holding brakes is recorded (no reference, no commanded torque): it
    # comes to rest within a second, within a degree of the patient's assessed limits (this exercise starts at the
    # knee's assessed 0 deg: the leg's motion in the brakes' 30 ms engagement is flagged, honestly)
    samples = c.get(f"/api/v1/sessions/{sid}/samples", params={"max_points": 20000}).json()
    t, q = np.array(samples["t"]), np.array(samples["q"], dtype=float)
    after = t > s["sim_t"] + 1e-9
    assert 0.9 < t[-1] - s["sim_t"] < 1.1 and after.sum() > 10
    assert np.all(np.isnan(np.array(samples["q_ref"], dtype=float)[after]))
    assert np.abs(np.diff(q[after][-10:], axis=0)).max() < 1e-4  # at rest on the brakes
    assert all(b["beyond_deg"] < 1.0 for b in summary["beyond_assessed"]), summary["beyond_assessed"]
    # the clinical record (the printable report) flags the same motion
    assert c.get(f"/api/v1/sessions/{sid}/record").json()["beyond_assessed"] == summary["beyond_assessed"]
    evs = c.get(f"/api/v1/sessions/{sid}/events", params={"kind": "safety"}).json()["items"]
    assert evs and evs[0]["cause"] == "emergency_stop"
    assert "brakes hold the leg" in evs[0]["data"]["clinical_message"]
    info = [e["message"] for e in c.get(f"/api/v1/sessions/{sid}/events", params={"kind": "info"}).json()["items"]]
    assert any("holding brakes engaged" in m and "came to rest" in m for m in info), info
    # nothing restarts on its own, and no other session of this patient may start while latched
    r = c.post(f"/api/v1/sessions/{other}/start")
    assert r.status_code == 409 and "reset" in r.json()["detail"]
    assert c.post(f"/api/v1/sessions/{sid}/resume").status_code == 409
    r = c.post(f"/api/v1/sessions/{sid}/reset", json={"reason": "checked the patient"})
    assert r.status_code == 200 and not r.json()["estop_latched"] and r.json()["state"] == "aborted"
    assert c.post(f"/api/v1/sessions/{sid}/reset").status_code == 409
    assert c.post(f"/api/v1/sessions/{other}/start").status_code == 200
    c.post(f"/api/v1/sessions/{other}/stop")
    wait_ended(srv, other)


def test_lists_filter_by_patient_state_and_date(srv: Server) -> None:
    c = srv.client
    p = new_patient(c)
    a = new_session(c, p["id"])["id"]
    b = new_session(c, p["id"])["id"]
    c.post(f"/api/v1/sessions/{b}/stop")
    lst = c.get("/api/v1/sessions", params={"patient_id": p["id"]}).json()
    assert lst["total"] == 2 and [s["id"] for s in lst["items"]] == [b, a]
    assert c.get("/api/v1/sessions", params={"patient_id": p["id"], "state": "stopped"}).json()["total"] == 1
    assert (
        c.get("/api/v1/sessions", params={"patient_id": p["id"], "limit": 1, "offset": 1}).json()["items"][0]["id"] == a
    )
    future = (datetime.now(timezone.utc) + timedelta(hours=1)).isoformat()
    past = (datetime.now(timezone.utc) - timedelta(hours=1)).isoformat()
    assert c.get("/api/v1/sessions", params={"patient_id": p["id"], "date_from": future}).json()["total"] == 0
    assert (
        c.get("/api/v1/sessions", params={"patient_id": p["id"], "date_from": past, "date_to": future}).json()["total"]
        == 2
    )


def test_shutdown_interrupts_live_sessions(make_server) -> None:
    s = make_server()
    sid = new_session(s.client, period_s=4.0, repetitions=5)["id"]
    s.client.post(f"/api/v1/sessions/{sid}/start")
    time.sleep(0.8)
    s.server.should_exit = True  # a graceful shutdown (SIGTERM / Ctrl-C)
    s.thread.join(timeout=30)
    from app.store import crud

    with s.app.state.sessionmaker() as db:
        row = crud.get_session(db, sid)
        assert row.state == "interrupted" and row.summary is not None and row.sim_t > 0.5
        assert crud.sample_count(db, sid) > 0
        _, evs = crud.list_events(db, sid, None, 0, 100)
        # each runner (its own process) was asked to stop: a controlled stop, then interrupted
        assert row.end_reason == "the station was shut down"
        msgs = [e.message for e in evs]
        assert "the station was shut down: controlled stop" in msgs
        assert msgs[-1].startswith("session interrupted: the station was shut down")


def test_disturbance_and_session_audit(srv: Server) -> None:
    c = srv.client
    sid = new_session(c, period_s=4.0, repetitions=2, controller="idpd")["id"]
    assert c.post(f"/api/v1/sessions/{sid}/disturbance", json={"joint": "knee", "magnitude_nm": 5}).status_code == 409
    c.post(f"/api/v1/sessions/{sid}/start")
    time.sleep(0.5)
    assert c.post(f"/api/v1/sessions/{sid}/disturbance", json={"joint": "elbow", "magnitude_nm": 5}).status_code == 422
    assert c.post(f"/api/v1/sessions/{sid}/disturbance", json={"joint": "knee", "magnitude_nm": 1e6}).status_code == 422
    r = c.post(f"/api/v1/sessions/{sid}/disturbance", json={"joint": "knee", "magnitude_nm": 8.0, "duration_s": 0.3})
    assert r.status_code == 200
    time.sleep(0.8)
    c.post(f"/api/v1/sessions/{sid}/stop")
    wait_ended(srv, sid)
    msgs = [e["message"] for e in c.get(f"/api/v1/sessions/{sid}/events").json()["items"]]
    assert any(m.startswith("Test push on the knee: 8 N·m for 0.3 s") for m in msgs)
    c.get(f"/api/v1/sessions/{sid}/export.csv")
    log = c.get("/api/v1/audit", params={"entity_type": "session", "entity_id": sid, "limit": 100}).json()["items"]
    actions = {e["action"] for e in log}
    assert {"create", "start", "disturb", "stop", "read_events", "export_csv"} <= actions
    assert all(e["username"] == "admin" for e in log)
