"""Fault injection, one test per safety cause: the supervisor trips, the session is aborted, the event names the cause
and its values, and the drive is stopped (controlled where possible).

The faults reach the session's runner process as fault-injection commands through the store (the test
service runs with ``REHAB_FAULT_INJECTION``), as every other request does."""

from __future__ import annotations

import time

import numpy as np
import pytest

from core.clinical import clinical_deg_to_joint
from tests.support.service import Server, new_session, wait_ended


def _run_until_trip(srv: Server, sid: int, timeout: float = 20.0) -> tuple[dict, list[dict]]:
    wait_ended(srv, sid, timeout)
    c = srv.client
    s = c.get(f"/api/v1/sessions/{sid}").json()
    evs = c.get(f"/api/v1/sessions/{sid}/events", params={"kind": "safety"}).json()["items"]
    return s, evs


def _start(srv: Server, **kw) -> int:
    c = srv.client
    sid = new_session(c, **{"period_s": 4.0, "repetitions": 3, **kw})["id"]
    r = c.post(f"/api/v1/sessions/{sid}/start")
    assert r.status_code == 200 and r.json()["state"] == "running", r.text
    return sid


def _assert_trip(srv: Server, sid: int, cause: str, joint: str | None = None) -> dict:
    s, evs = _run_until_trip(srv, sid)
    assert s["state"] == "aborted", s
    assert evs, "no safety event"
    ev = evs[0]
    assert ev["cause"] == cause, evs
    if joint is not None:
        assert ev["data"]["joint"] == joint
    if cause == "emergency_stop":  # the API writes who stopped it, and why
        assert s["end_reason"] and "emergency stop" in s["end_reason"]
    else:  # the therapist reads the trip's clinical sentence, not the radians
        assert s["end_reason"] == ev["data"]["clinical_message"][:256], (s["end_reason"], ev["data"])
    summ = srv.client.get(f"/api/v1/sessions/{sid}/summary").json()
    assert summ["safety_events"] >= 1 and summ["safety"][0]["cause"] == cause
    return ev


def test_position_limit(srv: Server) -> None:
    sid = _start(srv)
    time.sleep(0.3)
    # a faulty reference drives the hip slowly past the ROM (prescription 0-40 deg + 5 deg margin)
    target = clinical_deg_to_joint([70.0, 0.0, 0.0])
    srv.inject_fault(sid, "reference", pose=[float(x) for x in target], move_s=2.5)
    ev = _assert_trip(srv, sid, "position", "hip")
    assert ev["data"]["value"] > ev["data"]["limit"] == pytest.approx(np.radians(45.0), abs=1e-6)
    # controlled stop: the leg was brought back inside the ROM and held
    samples = srv.client.get(f"/api/v1/sessions/{sid}/samples", params={"max_points": 500}).json()
    assert samples["t"][-1] - ev["t"] > 0.9
    assert samples["clinical_deg"][-1][0] < 45.0 + 0.5


def test_velocity_limit(srv: Server) -> None:
    sid = _start(srv)
    time.sleep(0.3)
    srv.inject_fault(sid, "disturb", joint=0, magnitude=300.0, duration=0.3)  # a violent kick on the hip
    ev = _assert_trip(srv, sid, "velocity")  # the hip, or the knee it drags along
    assert abs(ev["data"]["value"]) > ev["data"]["limit"] == pytest.approx(np.radians(90 * 1.25))


def test_torque_limit(make_server) -> None:
    s = make_server(max_torque_nm=50.0)  # below the ~72 N m the hip needs to hold this patient's leg
    sid = _start(s)
    ev = _assert_trip(s, sid, "torque", "hip")
    assert abs(ev["data"]["value"]) > 50.0 and ev["data"]["limit"] == 50.0


def test_tracking_error_limit(make_server) -> None:
    s = make_server(max_torque_nm=400.0)
    sid = _start(s)
    time.sleep(1.5)  # mid-range: hip about 20 deg and rising
    s.inject_fault(sid, "disturb", joint=0, magnitude=-120.0, duration=3.0)  # the patient resists hard
    ev = _assert_trip(s, sid, "tracking_error", "hip")
    assert abs(ev["data"]["value"]) > ev["data"]["limit"] == pytest.approx(np.radians(15.0))


def test_non_finite(srv: Server) -> None:
    sid = _start(srv)
    time.sleep(0.3)
    srv.inject_fault(sid, "nan")
    ev = _assert_trip(srv, sid, "non_finite")
    msgs = [e["message"] for e in srv.client.get(f"/api/v1/sessions/{sid}/events").json()["items"]]
    # no controlled stop after a non-finite state: the drive is cut, and the therapist is told so
    assert ev["data"]["drive_cut"] is True and any(m.startswith("The drive was switched off") for m in msgs)
    # non-finite samples never break the JSON or CSV views
    assert srv.client.get(f"/api/v1/sessions/{sid}/samples", params={"max_points": 100}).status_code == 200
    assert srv.client.get(f"/api/v1/sessions/{sid}/export.csv").status_code == 200
    assert ev["t"] > 0.2


@pytest.mark.timing
def test_watchdog(make_server) -> None:
    s = make_server(watchdog_s=0.3)
    sid = _start(s)
    time.sleep(0.3)
    s.inject_fault(sid, "stall", seconds=1.5)  # the control loop hangs
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.2:
        if s.client.get(f"/api/v1/sessions/{sid}").json()["state"] == "aborted":
            break
        time.sleep(0.05)
    # aborted by the monitor while the loop is still stuck
    assert s.client.get(f"/api/v1/sessions/{sid}").json()["state"] == "aborted"
    assert time.monotonic() - t0 < 1.2
    _assert_trip(s, sid, "watchdog")


def test_emergency_stop_event(srv: Server) -> None:
    sid = _start(srv)
    time.sleep(0.3)
    assert srv.client.post(f"/api/v1/sessions/{sid}/emergency-stop").status_code == 200
    ev = _assert_trip(srv, sid, "emergency_stop")
    assert ev["data"]["message"].startswith("emergency stop trip")
