"""Population studies through the API: queued, run by a low-priority worker process, polled, stored."""

from __future__ import annotations

import os
import time
from datetime import timedelta

import pytest

from tests.support.service import Server


def _studies(c) -> int:
    return c.get("/api/v1/studies").json()["total"]


BAD = {
    "no-patients": ({"n": 0}, ["body", "n"], 1),
    "too-many": ({"n": 100000}, ["body", "n"], 5000),
    "unknown-controller": ({"controllers": ["pid"]}, ["body", "controllers", "0"], None),
    "repeated-controller": ({"controllers": ["cgpd", "cgpd"]}, ["body", "controllers"], None),
    "no-controller": ({"controllers": []}, ["body", "controllers"], None),
    "unknown-exercise": ({"exercise": "dance"}, ["body", "exercise"], None),
    "negative-seed": ({"seed": -1}, ["body", "seed"], 0),
    "unknown-field": ({"patients": 3}, ["body", "patients"], None),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_bad_study_is_refused_naming_the_field_and_stores_nothing(srv: Server, case: str) -> None:
    body, loc, limit = BAD[case]
    before = _studies(srv.client)
    r = srv.client.post("/api/v1/studies", json=body)
    assert r.status_code == 422, r.text
    err = r.json()["detail"][0]
    assert err["loc"] == loc
    if limit is not None:
        assert list(err["ctx"].values())[0] == limit
    assert _studies(srv.client) == before


def test_study_runs_in_a_low_priority_worker_and_stores_the_core_summary(srv: Server) -> None:
    from app.studies import worker
    from core.population import run_population, summarise

    c = srv.client
    body = {"controllers": ["cgpd", "idpd"], "n": 3, "exercise": "ankle-rom", "seed": 7}
    r = c.post("/api/v1/studies", json=body)
    assert r.status_code == 202, r.text
    sid = r.json()["id"]
    assert r.json()["state"] in ("queued", "running") and r.json()["request"] == body
    proc = worker._process
    assert proc is not None and proc.pid != os.getpid()
    seen_running = False
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        s = c.get(f"/api/v1/studies/{sid}").json()
        if s["state"] == "running" and proc.is_alive():
            try:
                assert os.getpriority(os.PRIO_PROCESS, proc.pid) == 19  # never competes with control loops
                seen_running = True
            except ProcessLookupError:
                pass
        assert s["state"] in ("queued", "running", "done"), s
        if s["state"] == "done":
            break
        time.sleep(0.5)
    assert s["state"] == "done", s
    assert seen_running
    assert s["progress"] == 1.0 and s["finished_at"] is not None
    expected = summarise(run_population(["cgpd", "idpd"], 3, "ankle-rom", seed=7))
    assert s["summary"] == expected  # the same seed, the same code: the same numbers
    listed = c.get("/api/v1/studies").json()
    assert listed["items"][0]["id"] == sid and listed["items"][0]["summary"] == s["summary"]
    assert c.get("/api/v1/studies/999999").status_code == 404


def test_a_study_whose_worker_died_is_reported_interrupted(srv: Server) -> None:
    from app.store.models import utcnow
    from app.studies.models import Study

    with srv.app.state.sessionmaker() as db:
        s = Study(
            state="running",
            request={"controllers": ["cgpd"], "n": 1, "exercise": "step", "seed": 0},
            progress=0.4,
            heartbeat_at=utcnow() - timedelta(minutes=5),
        )
        db.add(s)
        db.commit()
        sid = s.id
    got = srv.client.get(f"/api/v1/studies/{sid}").json()
    assert got["state"] == "interrupted" and "worker stopped" in got["message"]
