"""A cold start: a session started while the runners' forkserver still loads (on a fresh install: compiles)
the simulation kernels.

``REHAB_PRELOAD_DELAY_S`` makes a real ``rehab serve``'s forkserver take that much longer to be ready, as an
empty numba cache does (measured: 3.6 min on the 2-core machine), without the compiler. Before this was
handled, such a start showed the session ``running`` with nothing moving for 30 s, then answered 503 "did not
start within 30 s" with the session spent (interrupted), and ``/health`` said ok throughout. Now, while the
runners are prepared: stdout and ``/health`` say so, a start is refused at once (503, ``Retry-After``)
naming why, nothing is written (the session stays scheduled), and an emergency stop acts; once they are
ready, stdout and ``/health`` say so and the same session starts.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import httpx
import pytest

from tests.support.server import (
    admin_client,
    first_admin_password,
    free_port,
    hip_rom_session,
    serve_subprocess,
    stop_gracefully,
)

#: The preparing window [s]: every check made during it takes a few seconds, even on a loaded machine.
DELAY_S = 40.0


def _health(base: str, proc: object, timeout: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.output.text()
        try:
            r = httpx.get(base + "/api/v1/health", timeout=2)
            if r.status_code == 200:
                return r.json()
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise AssertionError(f"no healthy answer within {timeout} s")


# it waits for a forkserver made slow on purpose, and bounds how long a refusal takes (generously)
@pytest.mark.slow
@pytest.mark.timing
def test_a_start_before_the_runners_are_ready_is_refused_and_changes_nothing(tmp_path: Path) -> None:
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc = serve_subprocess(tmp_path / "data", port, env={"REHAB_PRELOAD_DELAY_S": str(DELAY_S)})
    try:
        password = first_admin_password(proc)
        h = _health(base, proc)
        assert h["status"] == "ok" and h["runners"]["state"] == "preparing", h  # the API works meanwhile
        assert "not ready yet" in h["runners"]["message"]
        assert "preparing the runner processes" in proc.output.text()
        c = admin_client(base, password)
        sid = hip_rom_session(c, "COLD-1", start=False)
        other = hip_rom_session(c, "COLD-2", start=False)
        events = c.get(f"/api/v1/sessions/{sid}/events").json()["items"]

        t0 = time.monotonic()
        r = c.post(f"/api/v1/sessions/{sid}/start")
        took = time.monotonic() - t0
        assert r.status_code == 503, r.text
        detail = r.json()["detail"]
        assert "not ready yet" in detail and "preparing its runner processes" in detail, detail
        assert "still scheduled" in detail and int(r.headers["Retry-After"]) > 0
        assert took < 15.0, took  # at once, not after the start's timeout (30 s)
        # nothing was written: the session is as it was, and can be started later
        s = c.get(f"/api/v1/sessions/{sid}").json()
        assert s["state"] == "scheduled" and s["started_at"] is None and s["station"] is None, s
        assert c.get(f"/api/v1/sessions/{sid}/events").json()["items"] == events
        station = [p for p in c.get("/api/v1/stations").json() if p["name"] == h["station"]]
        assert station and station[0]["runners"] == "preparing", station

        # an emergency stop acts meanwhile (a scheduled session: aborted and latched)
        r = c.post(f"/api/v1/sessions/{other}/emergency-stop", json={"reason": "cold start test"})
        assert r.status_code == 200 and r.json()["state"] == "aborted" and r.json()["estop_latched"], r.text

        # ready: said on stdout and in /health, after at least the injected delay
        deadline = time.monotonic() + DELAY_S + 180
        while (h := _health(base, proc))["runners"]["state"] != "ready":
            assert h["runners"]["state"] == "preparing", h
            assert time.monotonic() < deadline, h
            time.sleep(0.2)
        assert h["runners"]["for_s"] >= DELAY_S and h["runners"]["message"] is None, h
        assert "runner processes ready after" in proc.output.text()
        # (the station list reads the heartbeat row, written every REHAB_LEASE_RENEW_S)
        while [p["runners"] for p in c.get("/api/v1/stations").json() if p["name"] == h["station"]] != ["ready"]:
            assert time.monotonic() < deadline, c.get("/api/v1/stations").json()
            time.sleep(0.1)

        # the same session starts now, and its emergency stop cuts the drive
        r = c.post(f"/api/v1/sessions/{sid}/start")
        assert r.status_code == 200 and r.json()["state"] == "running", r.text
        r = c.post(f"/api/v1/sessions/{sid}/emergency-stop", json={"reason": "end of test"})
        assert r.status_code == 200 and r.json()["command"]["drive_cut"], r.text
        c.close()
    finally:
        stop_gracefully(proc)


def test_runners_that_cannot_be_prepared_are_reported_failed() -> None:
    """A forkserver whose preload does not import (multiprocessing hides the ImportError and forks anyway):
    the station's probe finds the module missing, and the station reports its runners failed with the cause,
    refusing starts (a fresh interpreter: the forkserver is one per process)."""
    script = textwrap.dedent("""
        import json
        import app.live.station as station
        from app.settings import Settings
        station.PRELOAD[:] = ["app.no_such_module"]
        st = station.Station(Settings(data_dir="/nonexistent-unused", viewer=False), None, None, None, "probe-test")
        st._ctx.set_forkserver_preload(station.PRELOAD)
        st._warm()                       # what Station.start runs in its thread
        print(json.dumps(st.readiness()))
    """)
    out = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert "preparing the runner processes" in lines[0]
    assert "could not be prepared" in lines[1] and "app.no_such_module" in lines[1], lines
    ready = json.loads(lines[-1])
    assert ready["state"] == "failed" and "cannot run sessions" in ready["message"], ready
    assert "app.no_such_module" in ready["message"]
