"""A runner that loses its session's lease brings the leg to rest with a controlled stop and ends the session
*interrupted*, saying why (issue 11, "Ownership and leases").

The lease is taken from under a live runner as another process would take it: the session's row in the store
names another runner (``runner_pid``) or another station (``station``). The runner's next renewal
(``REHAB_LEASE_RENEW_S``) fails (:func:`app.store.leases.renew_lease` matches neither), and its lease holder
(``app.live.runner.LeaseHolder``) asks for the controlled stop. A real service, a real runner process.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from sqlalchemy import update

from app.live.reactions import AT_REST, SETTLE_S
from app.store.models import Session
from tests.support.service import Server, new_session

#: What the runner says of a lease it no longer holds (the session's end reason and its event).
LOST = "this runner no longer holds the session's lease"


@pytest.mark.timing
@pytest.mark.parametrize("taken_by", ["runner_pid", "station"])
def test_a_runner_that_loses_its_lease_stops_the_leg_with_a_controlled_stop(srv: Server, taken_by: str) -> None:
    c = srv.client
    sid = new_session(c, period_s=4.0, repetitions=50)["id"]
    assert c.post(f"/api/v1/sessions/{sid}/start").status_code == 200
    time.sleep(1.5)  # mid-motion: the hip is moving
    live = c.get(f"/api/v1/sessions/{sid}").json()["live"]
    assert live and live["mode"] == "running", live
    with srv.store() as db:
        s = db.get(Session, sid)
        other = {"runner_pid": s.runner_pid + 100_000} if taken_by == "runner_pid" else {"station": "elsewhere"}
        db.execute(update(Session).where(Session.id == sid).values(**other))
        db.commit()
    taken = time.monotonic()
    # the next renewal (0.5 s) fails; the controlled stop holds the leg for SETTLE_S; then the runner ends
    while srv.hub.station.owns(sid):
        assert time.monotonic() - taken < 15.0, "the runner kept driving the leg after its lease was taken"
        time.sleep(0.05)
    ended_after = time.monotonic() - taken
    s = c.get(f"/api/v1/sessions/{sid}").json()
    assert s["state"] == "interrupted" and s["end_reason"] == LOST, s
    assert not s["estop_latched"]
    msgs = [e["message"] for e in c.get(f"/api/v1/sessions/{sid}/events").json()["items"]]
    assert f"{LOST}: controlled stop" in msgs, msgs
    assert AT_REST in msgs, msgs  # the controlled stop finished: not a drive cut
    summ = c.get(f"/api/v1/sessions/{sid}/summary").json()
    assert summ["drive_cut_t"] is None and summ["safety_events"] == 0, summ
    # the hip, taken mid-motion (up to 0.5 rad/s), is at rest and held at the end: its last 0.2 s barely move
    smp = c.get(f"/api/v1/sessions/{sid}/samples", params={"t_from": s["sim_t"] - 0.2}).json()
    hip_qd = np.abs(np.asarray(smp["qd"])[:, 0])
    assert smp["n"] > 100 and float(hip_qd.max()) < np.radians(1.0), hip_qd.max()
    # the stop began at the renewal after the lease was taken, not before, and took its hold
    assert SETTLE_S - 0.1 < ended_after, ended_after
