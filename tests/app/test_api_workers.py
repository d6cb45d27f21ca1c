"""``rehab serve --workers 2``: the API in two uvicorn worker processes, the station (and the viewer) in the
``rehab serve`` process itself.

Requests land on either worker; every one of them reaches the station's runners: a session starts, its live
status is answered, its telemetry WebSocket streams states (they reach the workers through the store), and an
emergency stop cuts its drive.
"""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import pytest
import websockets

from tests.support.server import (
    admin_client,
    first_admin_password,
    free_port,
    serve_subprocess,
    stop_gracefully,
    wait_healthy,
)
from tests.support.service import hip_rom

pytestmark = pytest.mark.slow


async def _states(url: str, seconds: float) -> list[dict]:
    out = []
    async with websockets.connect(url) as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                msg = json.loads(await asyncio.wait_for(ws.recv(), timeout=max(0.01, end - time.monotonic())))
            except asyncio.TimeoutError:
                break
            if msg.get("type") == "state":
                out.append(msg)
    return out


def test_two_api_workers_reach_the_station(tmp_path: Path) -> None:
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc = serve_subprocess(tmp_path / "data", port, "--workers", "2")
    try:
        password = first_admin_password(proc)
        wait_healthy(base, proc)
        c = admin_client(base, password)
        # two API processes answer (each registered under its own name), one station
        deadline = time.monotonic() + 30
        while True:
            procs = c.get("/api/v1/stations").json()
            apis = [p for p in procs if "api" in p["roles"]]
            stations = [p for p in procs if "station" in p["roles"]]
            if len(apis) == 2 and len(stations) == 1 or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        assert len(apis) == 2 and len(stations) == 1, procs
        assert {a["pid"] for a in apis}.isdisjoint({stations[0]["pid"]})
        p = c.post(
            "/api/v1/patients", json={"code": "W-1", "leg_side": "right", "body_mass_kg": 70, "height_m": 1.7}
        ).json()["id"]
        rx = c.post("/api/v1/prescriptions", json=hip_rom(p, repetitions=20)).json()["id"]
        sid = c.post("/api/v1/sessions", json={"prescription_id": rx}).json()["id"]
        r = c.post(f"/api/v1/sessions/{sid}/start")
        assert r.status_code == 200 and r.json()["station"] == stations[0]["name"], r.text
        time.sleep(1.0)
        lives = [c.get(f"/api/v1/sessions/{sid}").json()["live"] for _ in range(8)]  # both workers answer
        assert all(live and live["mode"] == "running" for live in lives), lives
        token = c.headers["Authorization"].split()[1]
        ws = base.replace("http", "ws") + f"/api/v1/sessions/{sid}/telemetry?token={token}"
        states = asyncio.run(_states(ws, 2.0))
        assert len(states) >= 20, len(states)  # 20 Hz through the store (REHAB_STORE_TELEMETRY_HZ)
        assert states[-1]["t"] > states[0]["t"] and states[-1]["info"]["patient"]["code"] == "W-1"
        r = c.post(f"/api/v1/sessions/{sid}/emergency-stop").json()
        assert r["state"] == "aborted" and r["command"]["drive_cut"], r
        assert r["command"]["latency_ms"] < 200, r["command"]
        c.close()
    finally:
        stop_gracefully(proc)
