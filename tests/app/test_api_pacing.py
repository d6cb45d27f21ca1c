"""The runner keeps pace with the wall clock (no drift), alone and with twenty concurrent live sessions."""

from __future__ import annotations

import time

from conftest import Server, new_patient, new_session, wait_ended


def _pace(srv: Server, sids: list[int], seconds: float) -> tuple[float, float]:
    """Sample every runner's lag and drift (simulated minus wall-clock time since start) for ``seconds``."""
    worst_lag = 0.0
    worst_drift = 0.0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for sid in sids:
            r = srv.manager.get(sid)
            if r is None or r.wall0 == 0.0:
                continue
            worst_lag = max(worst_lag, r.lag)
            worst_drift = max(worst_drift, abs((time.monotonic() - r.wall0) - r.sim.t))
        time.sleep(0.05)
    return worst_lag, worst_drift


def test_one_session_keeps_pace(srv: Server) -> None:
    sid = new_session(srv.client, period_s=4.0, repetitions=2)["id"]
    srv.client.post(f"/api/v1/sessions/{sid}/start")
    lag, drift = _pace(srv, [sid], 4.0)
    r = srv.manager.get(sid)
    assert r is not None and r.ticks > 150  # 50 Hz ticks
    assert lag < 0.06 and drift < 0.08, (lag, drift)
    srv.client.post(f"/api/v1/sessions/{sid}/stop")
    wait_ended(srv, sid)


def test_twenty_concurrent_sessions_keep_pace(srv: Server) -> None:
    c = srv.client
    sids = []
    for _ in range(20):
        p = new_patient(c)
        sids.append(new_session(c, p["id"], period_s=4.0, repetitions=2)["id"])
    for sid in sids:
        assert c.post(f"/api/v1/sessions/{sid}/start").status_code == 200
    lag, drift = _pace(srv, sids, 4.0)
    # the tick is 40 ms with twenty sessions: the lag stays about one tick and does not grow
    assert lag < 0.15 and drift < 0.2, (lag, drift)
    for sid in sids:
        wait_ended(srv, sid, timeout=60)
    for sid in sids:
        s = c.get(f"/api/v1/sessions/{sid}").json()
        assert s["state"] == "completed", s
