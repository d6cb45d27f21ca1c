"""Crash safety of real ``rehab serve`` processes during a live session, in the three ways they can die.

* **Everything at once** (``kill -9`` of the service and its runner processes: a machine losing power):
  the session stays ``running`` in the store with a lease nobody renews; the next process on the store
  marks it interrupted once the lease has expired. Its samples up to at most 1 s before the kill are
  stored, contiguous, and the database passes ``PRAGMA integrity_check``.
* **The service process alone** (its runner processes survive it): each runner notices that its station
  is gone, brings the leg to rest with a controlled stop and ends the session interrupted itself, with
  every sample up to the end of that stop.
* **One runner process** (a crash in the compiled loop): its station sees it at once and marks the session
  interrupted, naming the signal; the other sessions go on.
* **One runner process hangs whole** (``SIGSTOP``: none of its threads runs, its own watchdog included):
  its station's hard watchdog kills it after :func:`app.live.station.hard_watchdog_s` without a beat and
  ends the session aborted with the watchdog's reason, before the hung runner's lease could lapse (so no
  reaper calls it interrupted for a dead station meanwhile); the other sessions go on.
"""

from __future__ import annotations

import os
import signal
import sqlite3
import time
from pathlib import Path

import httpx
import pytest
from sqlalchemy import select

from app.live.station import hard_watchdog_s
from app.store.models import Session, SessionEvent, utcnow
from app.store.samples import decode
from tests.support.server import (
    admin_client,
    first_admin_password,
    free_port,
    kill_group,
    serve_subprocess,
    stop_gracefully,
    wait_healthy,
)
from tests.support.service import Server, hip_rom, new_session, wait_ended

pytestmark = pytest.mark.skipif(bool(os.environ.get("TEST_DATABASE_URL")), reason="SQLite file test")


def _chunks(db: Path, sid: int) -> list[tuple]:
    con = sqlite3.connect(db)
    try:
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        return con.execute(
            "SELECT seq, first_index, n, t0, t1, data FROM sample_chunks WHERE session_id = ? ORDER BY seq", (sid,)
        ).fetchall()
    finally:
        con.close()


def _contiguous(rows: list[tuple]) -> int:
    """Every chunk decodes and follows the previous one; returns the number of samples."""
    assert rows, "no samples stored"
    idx = 0
    for _seq, first, n, t0, t1, blob in rows:
        assert first == idx
        t, _ = decode(blob)
        assert t.size == n and t[0] == t0 and t[-1] == t1
        idx += n
    return idx


def _session_on(c: httpx.Client, code: str) -> int:
    pid = c.post(
        "/api/v1/patients", json={"code": code, "leg_side": "right", "body_mass_kg": 70, "height_m": 1.7}
    ).json()["id"]
    rx = c.post("/api/v1/prescriptions", json=hip_rom(pid, repetitions=20)).json()["id"]
    sid = c.post("/api/v1/sessions", json={"prescription_id": rx}).json()["id"]
    assert c.post(f"/api/v1/sessions/{sid}/start").status_code == 200
    return sid


def _wait_state(c: httpx.Client, sid: int, state: str, timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        s = c.get(f"/api/v1/sessions/{sid}").json()
        if s["state"] == state or time.monotonic() > deadline:
            return s
        time.sleep(0.1)


@pytest.mark.timing
def test_kill_9_of_everything_during_a_live_session(tmp_path: Path) -> None:
    data = tmp_path / "data"
    port = free_port()
    proc = serve_subprocess(data, port)
    try:
        password = first_admin_password(proc)
        wait_healthy(f"http://127.0.0.1:{port}", proc)
        c = admin_client(f"http://127.0.0.1:{port}", password)
        sid = _session_on(c, "CRASH-1")
        time.sleep(3.0)
        live = c.get(f"/api/v1/sessions/{sid}").json()["live"]
        t_seen, wall_seen = live["sim_t"], time.monotonic()
        kill_group(proc)  # the service and its runners, at once
        t_at_kill = t_seen + (time.monotonic() - wall_seen)  # the simulated clock follows the wall clock
        wall_kill = time.monotonic()
        c.close()
    finally:
        if proc.poll() is None:
            kill_group(proc)

    con = sqlite3.connect(data / "rehab.db")
    try:
        assert con.execute("SELECT state FROM sessions WHERE id = ?", (sid,)).fetchone()[0] == "running"
    finally:
        con.close()
    rows = _chunks(data / "rehab.db", sid)
    idx = _contiguous(rows)
    last_t = rows[-1][4]
    assert t_at_kill - 1.0 <= last_t <= t_at_kill + 0.1, (last_t, t_at_kill)

    # restart: once the lease has expired the session is interrupted; the log is readable; the store is intact
    port2 = free_port()
    proc2 = serve_subprocess(data, port2)
    try:
        wait_healthy(f"http://127.0.0.1:{port2}", proc2)
        c = admin_client(f"http://127.0.0.1:{port2}", password)
        s = _wait_state(c, sid, "interrupted", timeout=10)
        assert s["state"] == "interrupted" and s["sim_t"] == pytest.approx(last_t)
        assert time.monotonic() - wall_kill >= 3.0 - 0.5  # not before its lease (3 s) had expired
        assert "lease" in s["end_reason"]
        summ = c.get(f"/api/v1/sessions/{sid}/summary").json()
        assert summ["samples"] == idx and summ["rom_achieved"]["hip_flexion"]["max_deg"] > 10
        assert summ["repetitions"] == int(last_t // 4.0)  # 4 s cycles, no lead-in
        evs = c.get(f"/api/v1/sessions/{sid}/events").json()["items"]
        assert "interrupted" in evs[-1]["message"]
        assert c.get(f"/api/v1/sessions/{sid}/samples", params={"offset": idx - 10}).json()["n"] == 10
        assert c.post(f"/api/v1/sessions/{sid}/resume").status_code == 409
        c.close()
    finally:
        stop_gracefully(proc2)
    _chunks(data / "rehab.db", sid)


@pytest.mark.timing
def test_kill_9_of_the_service_process_its_runner_stops_the_leg(tmp_path: Path) -> None:
    data = tmp_path / "data"
    port = free_port()
    proc = serve_subprocess(data, port)
    try:
        password = first_admin_password(proc)
        wait_healthy(f"http://127.0.0.1:{port}", proc)
        c = admin_client(f"http://127.0.0.1:{port}", password)
        sid = _session_on(c, "CRASH-2")
        time.sleep(2.0)
        runner_pid = c.get(f"/api/v1/sessions/{sid}").json()["live"]["pid"]
        os.kill(proc.pid, signal.SIGKILL)  # the service process only
        proc.wait(10)
        killed = time.monotonic()
        c.close()
        # the runner notices within a tick or two, holds the leg for 1 s (controlled stop) and ends the session
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                os.kill(runner_pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.05)
        else:
            pytest.fail("the runner did not end after its station died")
        assert time.monotonic() - killed < 5.0
    finally:
        if proc.poll() is None:
            kill_group(proc)
    con = sqlite3.connect(data / "rehab.db")
    try:
        state, reason, sim_t = con.execute(
            "SELECT state, end_reason, sim_t FROM sessions WHERE id = ?", (sid,)
        ).fetchone()
        msgs = [
            m for (m,) in con.execute("SELECT message FROM session_events WHERE session_id = ? ORDER BY id", (sid,))
        ]
    finally:
        con.close()
    assert state == "interrupted" and reason == "the station process ended", (state, reason)
    assert "the station process ended: controlled stop" in msgs and msgs[-1].startswith("session interrupted")
    rows = _chunks(data / "rehab.db", sid)
    _contiguous(rows)
    assert rows[-1][4] == pytest.approx(sim_t, abs=0.002)  # every sample, to within one 1 kHz record, up to the end


@pytest.mark.timing
def test_a_crashed_runner_process_is_seen_at_once(srv: Server) -> None:
    c = srv.client
    crashed = new_session(c, period_s=4.0, repetitions=5)["id"]
    other = new_session(c, period_s=4.0, repetitions=5)["id"]
    for sid in (crashed, other):
        assert c.post(f"/api/v1/sessions/{sid}/start").status_code == 200
    time.sleep(0.6)
    pid = c.get(f"/api/v1/sessions/{crashed}").json()["live"]["pid"]
    os.kill(pid, signal.SIGKILL)
    t0 = time.monotonic()
    while c.get(f"/api/v1/sessions/{crashed}").json()["state"] != "interrupted":
        assert time.monotonic() - t0 < 1.0, "the station did not see its runner die within the watchdog time"
        time.sleep(0.02)
    s = c.get(f"/api/v1/sessions/{crashed}").json()
    assert "SIGKILL" in s["end_reason"] and s["sim_t"] > 0.2
    assert c.get(f"/api/v1/sessions/{crashed}/samples", params={"limit": 10}).json()["n"] == 10
    assert c.get(f"/api/v1/sessions/{other}").json()["state"] == "running"  # the other session goes on
    c.post(f"/api/v1/sessions/{other}/stop")
    wait_ended(srv, other)


@pytest.mark.timing
def test_a_hung_runner_process_is_killed_by_its_stations_watchdog(srv: Server) -> None:
    """Two runners frozen at once, at whatever point of their lease renewals (every 0.5 s) they were: each is
    killed and its session aborted by the station, with the watchdog's reason, after ``hard_watchdog_s``
    (2 s with the defaults) and before the earliest moment its lease could lapse (``lease - renewal`` after
    its last renewal, 2.5 s). Measured before the limit was bounded by the lease: the station killed at 3 s,
    and one hung runner in three had been marked interrupted by the lease reaper first ("station ... stopped
    renewing the lease"), while its process still lived."""
    c, settings = srv.client, srv.app.state.settings
    limit = hard_watchdog_s(settings)
    lease_may_lapse = settings.lease_s - settings.lease_renew_s
    assert settings.watchdog_s <= limit < lease_may_lapse, (limit, lease_may_lapse)
    hung = [new_session(c, period_s=4.0, repetitions=50)["id"] for _ in range(2)]
    other = new_session(c, period_s=4.0, repetitions=50)["id"]
    for sid in (*hung, other):
        assert c.post(f"/api/v1/sessions/{sid}/start").status_code == 200
    time.sleep(1.0)
    pids = [c.get(f"/api/v1/sessions/{sid}").json()["live"]["pid"] for sid in hung]
    frozen_at = utcnow()
    for pid in pids:
        os.kill(pid, signal.SIGSTOP)
    t0 = time.monotonic()
    while any(srv.hub.station.owns(sid) for sid in hung):
        assert time.monotonic() - t0 < limit + 10.0, "the station did not kill its hung runners"
        time.sleep(0.02)
    for sid in hung:
        s = c.get(f"/api/v1/sessions/{sid}").json()
        assert s["state"] == "aborted", s
        assert s["end_reason"].startswith(f"watchdog: the control loop of session {sid} did not beat for") and s[
            "end_reason"
        ].endswith("the station cut the drive"), s["end_reason"]
        with srv.store() as db:
            ended = (db.get(Session, sid).ended_at - frozen_at).total_seconds()
            causes = db.scalars(
                select(SessionEvent.cause).where(SessionEvent.session_id == sid, SessionEvent.kind == "safety")
            ).all()
        assert causes == ["watchdog"], causes
        # not before the limit (the loop's last beat was at most a tick before the freeze), and before the
        # hung runner's lease could lapse
        assert limit - 0.1 <= ended < lease_may_lapse, (ended, limit, lease_may_lapse)
        assert not srv.hub.station.owns(sid)
    assert c.get(f"/api/v1/sessions/{other}").json()["state"] == "running"  # the other session goes on
    c.post(f"/api/v1/sessions/{other}/stop")
    wait_ended(srv, other)
