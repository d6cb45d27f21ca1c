"""The runner keeps pace with the wall clock (no drift), alone and with twenty concurrent live sessions.

Each runner is its own process: its pace is read from the states it publishes (simulated time ``t``,
publish time ``wall``, and ``started_wall``, the wall time of its loop's start)."""

from __future__ import annotations

import time

import numpy as np

from app.live.runner import TICK_PER_SESSION_S
from tests.support.service import Server, new_patient, new_session, wait_ended


def _pace(srv: Server, sids: list[int], seconds: float) -> tuple[float, float, float]:
    """Sample every runner's lag (wall-clock minus simulated time since its start, before a tick's advance) and
    drift (the same at any instant) for ``seconds``: (worst lag, median lag, worst drift)."""
    lags: list[float] = []
    worst_drift = 0.0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for sid in sids:
            st = srv.last_state(sid)
            if st is None or not st.get("status"):
                continue
            lags.append(st["status"]["lag_s"])
            worst_drift = max(worst_drift, abs((st["wall"] - st["status"]["started_wall"]) - st["t"]))
        time.sleep(0.05)
    return max(lags), float(np.median(lags)), worst_drift


def test_one_session_keeps_pace(srv: Server) -> None:
    sid = new_session(srv.client, period_s=4.0, repetitions=2)["id"]
    srv.client.post(f"/api/v1/sessions/{sid}/start")
    lag, median, drift = _pace(srv, [sid], 4.0)
    live = srv.client.get(f"/api/v1/sessions/{sid}").json()["live"]
    assert live is not None and live["ticks"] > 150  # 50 Hz ticks
    assert median < 0.03 and lag < 0.2 and drift < 0.2, (lag, median, drift)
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
    lag, median, drift = _pace(srv, sids, 4.0)
    # every runner ticks in its own process, at 20 ms stretched by 2 ms per live session of the station (40 ms
    # for 20): the lag, read before a tick's advance, stays within about one tick and never accumulates
    tick = max(0.02, TICK_PER_SESSION_S * len(sids))
    assert median < 1.25 * tick and lag < 0.3 and drift < 0.3, (lag, median, drift, tick)
    for sid in sids:
        wait_ended(srv, sid, timeout=60)
    for sid in sids:
        s = c.get(f"/api/v1/sessions/{sid}").json()
        assert s["state"] == "completed", (
            s["end_reason"],
            c.get(f"/api/v1/sessions/{sid}/events").json()["items"][-4:],
        )
        # 8 s of exercise + 1 s settle, simulated in step with the wall clock
        assert 9.0 <= s["sim_t"] < 9.25  # completion is checked once per tick
