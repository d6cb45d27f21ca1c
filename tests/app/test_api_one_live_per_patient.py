"""A patient has at most one live session (issue 12, item 5): two starts of two sessions of one patient, raced
through two real ``rehab serve`` processes on one store, each with its own station: one runs, the other is a
409 naming the live session."""

from __future__ import annotations

import re
import threading
from pathlib import Path
from typing import Iterator

import httpx
import pytest

from tests.support.server import ServiceProcess
from tests.support.service import drop_database, fresh_database_url, hip_rom


@pytest.fixture
def two(tmp_path: Path) -> Iterator[tuple[ServiceProcess, ServiceProcess]]:
    url = fresh_database_url()
    a = ServiceProcess(tmp_path / "data", url)
    b = ServiceProcess(tmp_path / "data", url, password=a.password)
    yield a, b
    b.close()
    a.close()
    if url:
        drop_database(url)


def test_two_starts_of_one_patient_race_through_two_processes(two: tuple[ServiceProcess, ServiceProcess]) -> None:
    a, b = two
    rounds = 3
    for k in range(rounds):
        pid = a.c.post(
            "/api/v1/patients", json={"code": f"RACE-{k}", "leg_side": "left", "body_mass_kg": 70, "height_m": 1.7}
        ).json()["id"]
        sids = []
        for svc in (a, b):
            rx = svc.c.post("/api/v1/prescriptions", json=hip_rom(pid, repetitions=50)).json()["id"]
            sids.append(svc.c.post("/api/v1/sessions", json={"prescription_id": rx}).json()["id"])
        go = threading.Barrier(2)
        answers: dict[int, httpx.Response] = {}

        def start(svc: ServiceProcess, sid: int) -> None:
            go.wait()
            answers[sid] = svc.c.post(f"/api/v1/sessions/{sid}/start")

        threads = [threading.Thread(target=start, args=(svc, sid)) for svc, sid in zip((a, b), sids)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        codes = sorted(r.status_code for r in answers.values())
        assert codes == [200, 409], {s: (r.status_code, r.text) for s, r in answers.items()}
        won = next(s for s, r in answers.items() if r.status_code == 200)
        lost = answers[next(s for s in sids if s != won)]
        assert re.search(rf"already has a live session \({won}\b", lost.json()["detail"]), lost.text
        # exactly one live session of the patient, in both processes' view
        for svc in (a, b):
            live = svc.c.get("/api/v1/sessions", params={"patient_id": pid, "state": "running"}).json()
            assert [s["id"] for s in live["items"]] == [won]
        assert a.c.post(f"/api/v1/sessions/{won}/emergency-stop", json={"reason": "race test"}).status_code == 200
        assert a.c.post(f"/api/v1/sessions/{won}/reset").status_code == 200
