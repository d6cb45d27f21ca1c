"""Supervision through the API (issue 18, item 2): a supervised session pauses when nobody is heard.

A real service with ``REHAB_SUPERVISION_TIMEOUT_S`` = 3 s and unsupervised API sessions not allowed (the
default of ``make serve``):

* an API client's session is supervised: with heartbeats (``POST /supervision``) it runs on; without them
  its runner pauses it within the timeout, holding the leg, with an event saying why, and it stays paused
  until a person resumes it;
* asking for an unsupervised session is refused with a 422 naming ``supervised``;
* the heartbeat answers every live session (the stop bars) and which of the named ones it reached.
"""

from __future__ import annotations

import time

import pytest

from tests.support.service import Server, new_patient, new_session, start_server

TIMEOUT_S = 3.0


@pytest.fixture(scope="module")
def strict(tmp_path_factory: pytest.TempPathFactory) -> Server:
    srv = start_server(
        tmp_path_factory.mktemp("supervision"), allow_unsupervised=False, supervision_timeout_s=TIMEOUT_S
    )
    yield srv
    srv.stop()


def _wait_state(c, sid: int, state: str, timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    s = c.get(f"/api/v1/sessions/{sid}").json()
    while s["state"] != state and time.monotonic() < deadline:
        time.sleep(0.05)
        s = c.get(f"/api/v1/sessions/{sid}").json()
    return s


def test_a_supervised_session_runs_while_heard_and_pauses_when_not(strict: Server) -> None:
    c = strict.client
    sid = new_session(c, new_patient(c)["id"], period_s=4.0, repetitions=10)["id"]
    r = c.post(f"/api/v1/sessions/{sid}/start")
    assert r.status_code == 200 and r.json()["supervised"], r.text
    for _ in range(24):  # 6 s of heartbeats: twice the timeout
        beat = c.post("/api/v1/supervision", json={"sessions": [sid]}).json()
        assert beat["heard"] == [sid] and sid in [s["id"] for s in beat["live"]] and beat["timeout_s"] == TIMEOUT_S
        time.sleep(0.25)
    assert c.get(f"/api/v1/sessions/{sid}").json()["state"] == "running"
    silent = time.monotonic()
    s = _wait_state(c, sid, "paused", TIMEOUT_S + 3.0)
    assert s["state"] == "paused", s
    assert time.monotonic() - silent > TIMEOUT_S - 0.3
    ev = [e for e in c.get(f"/api/v1/sessions/{sid}/events").json()["items"] if e.get("cause") == "supervision_lost"]
    assert len(ev) == 1 and "holds the leg" in ev[0]["message"]
    time.sleep(1.0)
    live = c.get(f"/api/v1/sessions/{sid}").json()
    assert live["state"] == "paused" and live["live"]["mode"] == "paused"  # it never resumes on its own
    # a person resumes it (and is the supervision for the next timeout)
    assert c.post(f"/api/v1/sessions/{sid}/resume").json()["state"] == "running"
    assert _wait_state(c, sid, "paused", TIMEOUT_S + 3.0)["state"] == "paused"
    c.post(f"/api/v1/sessions/{sid}/stop")


def test_unsupervised_sessions_are_refused_unless_allowed(strict: Server) -> None:
    c = strict.client
    sid = new_session(c, new_patient(c)["id"], period_s=4.0, repetitions=2)["id"]
    r = c.post(f"/api/v1/sessions/{sid}/start", json={"supervised": False})
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "supervised"]
    assert c.get(f"/api/v1/sessions/{sid}").json()["state"] == "scheduled"  # nothing changed


def test_a_heartbeat_reaches_only_live_supervised_sessions(strict: Server) -> None:
    c = strict.client
    sid = new_session(c, new_patient(c)["id"], period_s=4.0, repetitions=2)["id"]  # scheduled, not live
    beat = c.post("/api/v1/supervision", json={"sessions": [sid, 2**31 - 1]}).json()
    assert beat["heard"] == [] and sid not in [s["id"] for s in beat["live"]]
    r = c.post("/api/v1/supervision", json={"sessions": [0]})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:2] == ["body", "sessions"]
