"""A stop arriving while a start is in flight wins: the session never runs after an emergency stop was accepted.

Fifty times, a start and an emergency stop of the same scheduled session race. A start first validates the
prescription (a few hundred ms), then writes ``running`` and has its station fork the runner, which takes
the session's lease only if it is still live. The stop is sent after a delay drawn over the whole of a
start (0 to 1.2 times its measured length), so both orders happen: before the start's write (the start
answers 409), between it and the runner's first tick, and while it runs. Whichever the store saw first, the
stop answers 200, the session ends ``aborted`` and latched, its runner (if it got that far) ends, and its
simulated time never runs past the stop by more than 0.25 s.
"""

from __future__ import annotations

import random
import threading
import time

import httpx
import pytest

from tests.support.service import Server, hip_rom, new_patient, wait_ended

pytestmark = pytest.mark.slow


def _runner_and_ack(srv: Server, sid: int, wait_s: float = 10.0) -> tuple[bool, dict]:
    """Whether a runner took the session's lease, and its answer to the emergency stop. The runner may answer
    after the session shows ended: when the stop reached it down the pipe before the API stored the command,
    it cut the drive, ended, and marks the command by its token once the row is there (app.live.runner
    ``_ack``), so a runner's answer is waited for (its process waits for it too, ``ACK_WAIT_S``)."""
    from app.store.models import Session, SessionCommand

    deadline = time.monotonic() + wait_s
    while True:
        with srv.store() as db:
            runner = db.get(Session, sid).runner_pid is not None
            estop = db.query(SessionCommand).filter_by(session_id=sid, kind="estop").one()
            result = estop.result or {}
        if not runner or result or time.monotonic() > deadline:
            return runner, result
        time.sleep(0.05)


def test_an_emergency_stop_during_a_start_always_wins(srv: Server) -> None:
    c = srv.client
    rng = random.Random(11)
    outcomes = {"start_won": 0, "stop_won": 0}
    with httpx.Client(base_url=srv.base, timeout=60, headers=dict(c.headers)) as starter:
        trial = new_patient(c, code="RACE-TRIAL")["id"]
        rx = c.post("/api/v1/prescriptions", json=hip_rom(trial, repetitions=10)).json()["id"]
        sid = c.post("/api/v1/sessions", json={"prescription_id": rx}).json()["id"]
        t0 = time.monotonic()
        assert c.post(f"/api/v1/sessions/{sid}/start").status_code == 200
        start_s = time.monotonic() - t0
        c.post(f"/api/v1/sessions/{sid}/stop")
        wait_ended(srv, sid)
        for i in range(50):
            p = new_patient(c, code=f"RACE-{i}")["id"]
            rx = c.post("/api/v1/prescriptions", json=hip_rom(p, repetitions=10)).json()["id"]
            sid = c.post("/api/v1/sessions", json={"prescription_id": rx}).json()["id"]
            started: list[httpx.Response] = []
            th = threading.Thread(target=lambda: started.append(starter.post(f"/api/v1/sessions/{sid}/start")))
            th.start()
            time.sleep(rng.uniform(0.0, 1.2 * start_s))
            t_stop = time.time()
            r = c.post(f"/api/v1/sessions/{sid}/emergency-stop", json={"reason": f"race {i}"})
            th.join(60)
            assert r.status_code == 200, r.text
            assert started and started[0].status_code in (200, 409), started[0].text if started else "no answer"
            wait_ended(srv, sid, timeout=30)
            s = c.get(f"/api/v1/sessions/{sid}").json()
            assert s["state"] == "aborted" and s["estop_latched"] and s["live"] is None, s
            if started[0].status_code == 200:
                outcomes["start_won"] += 1
            else:
                outcomes["stop_won"] += 1
                assert "aborted" in started[0].json()["detail"] or "emergency" in started[0].json()["detail"]
            # the runner's loop never runs past the stop by more than 0.25 s (its simulated time follows the wall
            # clock from started_wall); a runner that never took the lease simulated nothing
            runner, result = _runner_and_ack(srv, sid)
            if runner:  # a runner acted: it cut the drive at most 0.25 s after the stop was sent
                assert result, "a runner took the lease but never acknowledged the emergency stop"
                assert result.get("drive_cut") and result["drive_cut_wall"] - t_stop < 0.25, result
                # (sim_t is the time of the cut; the leg's motion on its brakes after it is stored too)
                end_wall = result["status"]["started_wall"] + s["sim_t"]
                assert end_wall - t_stop < 0.25, (end_wall - t_stop, s)
            else:  # no runner took the lease: it simulated (and stored) nothing
                assert s["sim_t"] == 0.0 and c.get(f"/api/v1/sessions/{sid}/samples").json()["total"] == 0, s
    # both orders happened: the test exercised the race, not one side of it
    assert outcomes["start_won"] and outcomes["stop_won"], outcomes
