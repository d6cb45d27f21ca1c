"""A deployment of several processes: one API (``rehab serve --role api``) and two stations
(``rehab serve --role station``), on one store: PostgreSQL when ``TEST_DATABASE_URL`` names a server
(as CI does), else one SQLite file.

* A session starts on the station the request names; with two running, a start that names none is a 422
  naming ``station``.
* Pause, resume and stop, sent to the API, reach the runner in its station process.
* ``kill -9`` of station 1 with its runners: its sessions are interrupted within the lease plus 1 s (by
  the surviving processes' reapers), station 2's session goes on, and the samples are intact.
* ``kill -9`` of the API process: the stations' sessions run on without it (longer than a lease: nobody
  reaps them, their runners renew), and an API process started again shows them live and reaches them.
"""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path
from typing import Iterator

import pytest

from app.settings import Settings
from app.store.db import make_engine, make_sessionmaker
from app.store.models import Session, utcnow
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
from tests.support.service import drop_database, fresh_database_url, hip_rom

LEASE_S = 3.0


@pytest.fixture
def deployment(tmp_path: Path) -> Iterator[dict]:
    url = fresh_database_url()
    data = tmp_path / "data"
    port = free_port()
    api = serve_subprocess(data, port, "--role", "api", database_url=url)
    procs = [api]
    try:
        password = first_admin_password(api)
        wait_healthy(f"http://127.0.0.1:{port}", api)
        for name in ("s1", "s2"):
            procs.append(serve_subprocess(data, free_port(), "--role", "station", "--station", name, database_url=url))
        c = admin_client(f"http://127.0.0.1:{port}", password)
        deadline = time.monotonic() + 60
        # registered, and their runners ready (a start is refused before)
        while {"s1", "s2"} - {s["name"] for s in c.get("/api/v1/stations").json() if s["runners"] == "ready"}:
            assert time.monotonic() < deadline, "the stations did not register, or their runners are not ready"
            assert all(p.poll() is None for p in procs), [p.stdout.read() for p in procs if p.poll() is not None]
            time.sleep(0.2)
        yield {"c": c, "api": api, "s1": procs[1], "s2": procs[2], "data": data, "url": url, "password": password}
        c.close()
    finally:
        for p in procs:
            stop_gracefully(p)
        if url:
            drop_database(url)


def _session(c, code: str, station: str | None) -> tuple[int, object]:
    p = c.post(
        "/api/v1/patients", json={"code": code, "leg_side": "right", "body_mass_kg": 70, "height_m": 1.7}
    ).json()["id"]
    rx = c.post("/api/v1/prescriptions", json=hip_rom(p, repetitions=50)).json()["id"]
    sid = c.post("/api/v1/sessions", json={"prescription_id": rx}).json()["id"]
    return sid, c.post(f"/api/v1/sessions/{sid}/start", json={"station": station} if station else None)


@pytest.mark.timing
def test_one_api_two_stations(deployment: dict) -> None:
    c = deployment["c"]
    stations = {s["name"]: s for s in c.get("/api/v1/stations").json()}
    assert stations["s1"]["roles"] == ["station"] and "api" in [r for s in stations.values() for r in s["roles"]]

    sid, r = _session(c, "NONE", None)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "station"], r.text
    assert c.get(f"/api/v1/sessions/{sid}").json()["state"] == "scheduled"  # nothing changed
    r = c.post(f"/api/v1/sessions/{sid}/start", json={"station": "s9"})
    assert r.status_code == 422 and "not running" in r.json()["detail"][0]["msg"]

    a1, r = _session(c, "S1-A", "s1")
    assert r.status_code == 200 and r.json()["station"] == "s1", r.text
    a2, _ = _session(c, "S1-B", "s1")
    b1, r = _session(c, "S2-A", "s2")
    assert r.json()["station"] == "s2"
    assert c.get("/api/v1/stations").json() and {
        s["name"]: s["live_sessions"] for s in c.get("/api/v1/stations").json() if s["name"] in ("s1", "s2")
    } == {"s1": 2, "s2": 1}

    # commands through the API reach the runner in station 1's process
    time.sleep(0.5)
    r = c.post(f"/api/v1/sessions/{a2}/pause").json()
    assert r["state"] == "paused" and r["command"]["acknowledged"] and r["command"]["applied"], r
    assert r["live"]["mode"] == "paused"
    t_paused = r["live"]["exercise_t"]
    time.sleep(0.5)
    live = c.get(f"/api/v1/sessions/{a2}").json()["live"]
    assert live["mode"] == "paused" and abs(live["exercise_t"] - t_paused) < 0.05 and live["sim_t"] > t_paused + 0.3
    r = c.post(f"/api/v1/sessions/{a2}/resume").json()
    assert r["state"] == "running" and r["command"]["applied"] and r["live"]["mode"] == "running"
    r = c.post(f"/api/v1/sessions/{a2}/stop").json()
    assert r["state"] == "stopped" and r["command"]["applied"]
    assert r["command"]["latency_ms"] < 500

    # station 1 dies with its runners: its sessions are interrupted once the lease expired, no sooner
    t_kill = time.monotonic()
    kill_group(deployment["s1"])
    while c.get(f"/api/v1/sessions/{a1}").json()["state"] != "interrupted":
        assert time.monotonic() - t_kill < LEASE_S + 1.0, "station 1's session was not interrupted in time"
        time.sleep(0.05)
    assert time.monotonic() - t_kill > LEASE_S - 1.0
    s = c.get(f"/api/v1/sessions/{a1}").json()
    assert "lease" in s["end_reason"] and "s1" in s["end_reason"]
    assert c.get(f"/api/v1/sessions/{b1}").json()["state"] == "running"  # station 2 is untouched
    assert c.get(f"/api/v1/sessions/{b1}").json()["live"]["mode"] == "running"

    # the samples of the killed session are whole: contiguous, decodable, up to its end
    n = c.get(f"/api/v1/sessions/{a1}/summary").json()["samples"]
    got = c.get(f"/api/v1/sessions/{a1}/samples", params={"limit": 20000}).json()
    assert got["total"] == n > 1000 and got["index"] == list(range(min(n, 20000)))
    if deployment["url"] is None:
        con = sqlite3.connect(deployment["data"] / "rehab.db")
        try:
            assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
            idx = 0
            for first, cnt, blob in con.execute(
                "SELECT first_index, n, data FROM sample_chunks WHERE session_id = ? ORDER BY seq", (a1,)
            ):
                assert first == idx and decode(blob)[0].size == cnt
                idx += cnt
        finally:
            con.close()
    c.post(f"/api/v1/sessions/{b1}/stop")


def test_the_api_process_dies_and_the_stations_sessions_run_on(deployment: dict) -> None:
    c = deployment["c"]
    sid, r = _session(c, "API-DIES", "s1")
    assert r.status_code == 200 and r.json()["station"] == "s1", r.text
    time.sleep(1.0)
    kill_group(deployment["api"])  # the API process, alone: the stations are processes of their own
    # the store, as any process sees it (the runner renews its lease there with its live status)
    engine = make_engine(Settings(data_dir=deployment["data"], database_url=deployment["url"]).db_url)
    sm = make_sessionmaker(engine)

    def stored() -> tuple[str, float, object]:
        with sm() as db:
            s = db.get(Session, sid)
            return s.state, float((s.live or {}).get("sim_t") or 0.0), s.lease_expires_at

    try:
        state0, t0, _ = stored()
        wall0 = time.monotonic()
        time.sleep(LEASE_S + 1.0)  # longer than a lease, and than a reaper's pass after it
        state1, t1, lease1 = stored()
        ran = time.monotonic() - wall0
        assert state0 == state1 == "running", (state0, state1)
        assert t1 - t0 > 0.5 * ran, (t0, t1, ran)  # the simulated clock follows the wall clock: it ran on
        assert lease1 is not None and lease1 > utcnow(), lease1  # and its runner renews its lease
        # the API restarted (on another port: a new process name): the session is shown live and reached
        port = free_port()
        base = f"http://127.0.0.1:{port}"
        api2 = serve_subprocess(deployment["data"], port, "--role", "api", database_url=deployment["url"])
        try:
            wait_healthy(base, api2)
            c2 = admin_client(base, deployment["password"])
            s = c2.get(f"/api/v1/sessions/{sid}").json()
            assert s["state"] == "running" and s["station"] == "s1", s
            assert s["live"] and s["live"]["mode"] == "running" and s["live"]["sim_t"] >= t1, s["live"]
            time.sleep(0.5)
            assert c2.get(f"/api/v1/sessions/{sid}").json()["live"]["sim_t"] > s["live"]["sim_t"]
            r = c2.post(f"/api/v1/sessions/{sid}/stop").json()
            assert r["state"] == "stopped" and r["command"]["applied"], r
            c2.close()
        finally:
            stop_gracefully(api2)
    finally:
        engine.dispose()
