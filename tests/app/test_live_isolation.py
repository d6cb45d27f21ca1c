"""Web traffic cannot stop a control loop: live sessions keep pace while the API is flooded.

A real ``rehab serve`` (SQLite, viewer off) runs 5 live sessions (hip ROM, patient plant, CGPD at 1 kHz,
every sample stored) while 30 client threads, half listing sessions and half downloading a session's
CSV export, and 2 more sending fuzzy-controller previews (the exercise page's request on every edit)
hammer its API for 20 s. In the single-process design this aborted 5 of 5 sessions (watchdog: "control
loop stalled", lag up to 300 ms). Each runner is now a process of its own: none may abort and no runner
may lag more than 100 ms behind the wall clock (its own measurement, reported in its live status).

The flood's client threads run in this test process, on the same two cores. Clients are browsers on
other machines in a clinic: here they run at a lower scheduling priority (nice 10) so that they load
the API process under test without standing in for load the runners would never meet.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import httpx
import pytest

from app.live.priority import RUNNER_NICENESS
from tests.support.server import (
    admin_client,
    first_admin_password,
    free_port,
    serve_subprocess,
    stop_gracefully,
    wait_healthy,
)
from tests.support.service import hip_rom

pytestmark = [pytest.mark.slow, pytest.mark.timing]

SESSIONS, LISTERS, EXPORTERS, PREVIEWERS, SECONDS = 5, 15, 15, 2, 20.0


def _flood(
    base: str, token: str, path: str, stop: threading.Event, counts: dict, method: str = "GET", body: dict | None = None
) -> None:
    os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 10)  # this thread only (Linux: per thread)
    with httpx.Client(base_url=base, timeout=60, headers={"Authorization": f"Bearer {token}"}) as c:
        while not stop.is_set():
            try:
                r = c.request(method, path, json=body)
                counts[r.status_code] = counts.get(r.status_code, 0) + 1
            except httpx.HTTPError:
                counts["error"] = counts.get("error", 0) + 1


def test_live_sessions_keep_pace_under_a_flood_of_requests(tmp_path: Path) -> None:
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc = serve_subprocess(tmp_path / "data", port)
    try:
        password = first_admin_password(proc)
        wait_healthy(base, proc)
        c = admin_client(base, password, timeout=60)
        token = c.headers["Authorization"].split()[1]
        sids, pids = [], []
        for i in range(SESSIONS):
            p = c.post(
                "/api/v1/patients",
                json={"code": f"FLOOD-{i}", "leg_side": "right", "body_mass_kg": 75, "height_m": 1.75},
            ).json()["id"]
            pids.append(p)
            rx = c.post(
                "/api/v1/prescriptions",
                json=hip_rom(p, repetitions=40, plant="patient", controller="cgpd", control_rate_hz=1000.0),
            ).json()["id"]
            sid = c.post("/api/v1/sessions", json={"prescription_id": rx}).json()["id"]
            assert c.post(f"/api/v1/sessions/{sid}/start").status_code == 200
            sids.append(sid)
        time.sleep(1.0)
        # the runners go before the API on the cores where the system lets them (root here, as in CI)
        pid = c.get(f"/api/v1/sessions/{sids[0]}").json()["live"]["pid"]
        if os.geteuid() == 0:
            assert os.getpriority(os.PRIO_PROCESS, pid) == RUNNER_NICENESS
        preview = hip_rom(pids[0], repetitions=3, controller="fuzzy", plant="patient", control_rate_hz=1000.0)
        stop, counts = threading.Event(), {}
        threads = [
            threading.Thread(target=_flood, args=(base, token, "/api/v1/sessions?limit=50", stop, counts))
            for _ in range(LISTERS)
        ]
        threads += [
            threading.Thread(target=_flood, args=(base, token, f"/api/v1/sessions/{sids[0]}/export.csv", stop, counts))
            for _ in range(EXPORTERS)
        ]
        threads += [
            threading.Thread(
                target=_flood, args=(base, token, "/api/v1/prescriptions/preview", stop, counts, "POST", preview)
            )
            for _ in range(PREVIEWERS)
        ]
        for th in threads:
            th.start()
        time.sleep(SECONDS)
        stop.set()
        for th in threads:
            th.join(timeout=120)
        assert sum(v for k, v in counts.items() if k == 200) > 100, counts  # the flood was real
        states = {sid: c.get(f"/api/v1/sessions/{sid}").json() for sid in sids}
        assert all(s["state"] == "running" for s in states.values()), {
            sid: (s["state"], s["end_reason"]) for sid, s in states.items()
        }
        lags = {sid: s["live"]["max_lag_s"] for sid, s in states.items()}
        print(f"flood: {counts}; worst runner lag per session [s]: {lags}")
        assert max(lags.values()) < 0.100, lags
        for sid in sids:
            c.post(f"/api/v1/sessions/{sid}/stop")
        c.close()
    finally:
        stop_gracefully(proc)
