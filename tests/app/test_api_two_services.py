"""Two all-in-one ``rehab serve`` processes on one store (the same data directory, or one database URL).

Each owns the sessions started through it (its station). Neither one's start, restart or ``kill -9``
touches the other's sessions (only expired leases are interrupted), and an emergency stop sent through
either process reaches the other's runner: its simulated time stops within 0.2 s and its state is
``aborted``, answered with 200.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Iterator

import pytest

from tests.support.server import ServiceProcess as Service
from tests.support.server import kill_group
from tests.support.service import drop_database, fresh_database_url

# The stop's 0.2 s of simulated time is about 5x its measured p99 from another process (docs/service.md).
pytestmark = [pytest.mark.slow, pytest.mark.timing]


@pytest.fixture
def store(tmp_path: Path) -> Iterator[tuple[Path, str | None]]:
    url = fresh_database_url()
    yield tmp_path / "data", url
    if url:
        drop_database(url)


def _sim_t(svc: Service, sid: int) -> float:
    s = svc.get(sid)
    return (s["live"] or {}).get("sim_t", s["sim_t"])


def _estop_stops(through: Service, owner: Service, sid: int) -> None:
    """An emergency stop through ``through`` of a session ``owner`` runs: aborted, simulated time stopped."""
    before = owner.get(sid)
    assert before["state"] == "running" and before["live"], (before["state"], before["end_reason"], before["live"])
    started = before["live"]["started_wall"]
    wall = time.time()
    r = through.c.post(f"/api/v1/sessions/{sid}/emergency-stop", json={"reason": "test"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["state"] == "aborted" and body["estop_latched"], body
    assert body["command"]["acknowledged"] and body["command"]["drive_cut"], body["command"]
    t_request = wall - started  # simulated time when the stop was asked for
    deadline = time.monotonic() + 5
    while owner.get(sid)["live"] is not None and time.monotonic() < deadline:
        time.sleep(0.05)
    final = owner.get(sid)
    assert final["state"] == "aborted" and final["live"] is None
    assert final["sim_t"] - t_request < 0.2, (final["sim_t"], t_request)
    evs = through.c.get(f"/api/v1/sessions/{sid}/events", params={"kind": "safety"}).json()["items"]
    assert any(e["cause"] == "emergency_stop" for e in evs)


def test_each_service_keeps_its_sessions_and_stops_the_others(store: tuple[Path, str | None]) -> None:
    data, url = store
    a = Service(data, url)
    b = Service(data, url, password=a.password)
    try:
        assert a.station != b.station
        sa1, sa2 = a.session("A-1"), a.session("A-2")
        sb = b.session("B-1")
        assert b.get(sa1)["station"] == a.station and a.get(sb)["station"] == b.station

        # b restarts gracefully: its own session ends interrupted, a's keep running
        b.close()
        assert a.get(sb)["state"] == "interrupted"
        b = Service(data, url, password=a.password)
        time.sleep(0.5)
        assert a.get(sa1)["state"] == "running" and a.get(sa2)["state"] == "running"
        t0 = _sim_t(a, sa1)

        # b is killed with everything it runs: a's sessions go on (their leases are renewed by a's runners)
        sb2 = b.session("B-2")
        kill_group(b.proc)
        b.c.close()
        time.sleep(4.5)  # longer than a lease (3 s)
        assert a.get(sa1)["state"] == "running" and _sim_t(a, sa1) > t0 + 4.0
        assert a.get(sb2)["state"] == "interrupted"  # ... while b's expired lease was reaped by a

        # an emergency stop through one process reaches the other's runner
        b = Service(data, url, password=a.password)
        _estop_stops(b, a, sa1)
        sb3 = b.session("B-3")
        _estop_stops(a, b, sb3)
        assert a.get(sa2)["state"] == "running"  # the other session of a is untouched
        a.c.post(f"/api/v1/sessions/{sa2}/stop")
    finally:
        for svc in (a, b):
            if svc.proc.poll() is None:
                svc.close()


def test_a_service_that_dies_leaves_the_other_running(store: tuple[Path, str | None]) -> None:
    """kill -9 of one service process alone (its runners survive it and stop the leg themselves)."""
    data, url = store
    a = Service(data, url)
    b = Service(data, url, password=a.password)
    try:
        sa, sb = a.session("A-9"), b.session("B-9")
        os.kill(b.proc.pid, signal.SIGKILL)
        b.proc.wait(10)
        deadline = time.monotonic() + 10
        while a.get(sb)["state"] != "interrupted" and time.monotonic() < deadline:
            time.sleep(0.1)
        s = a.get(sb)
        assert s["state"] == "interrupted" and s["end_reason"] == "the station process ended", s
        assert a.get(sa)["state"] == "running"
        a.c.post(f"/api/v1/sessions/{sa}/stop")
    finally:
        for svc in (a, b):
            if svc.proc.poll() is None:
                svc.close(kill=True)
        kill_group(b.proc)
