"""With two robots (stations) running, the live page asks which one the patient is on (docs/deployment.md).

The e2e service (an all-in-one ``rehab serve``: one station) and a second ``rehab serve --role station`` on
the same store: the live page of a scheduled session offers both, refuses to start before one is chosen,
and starts the session on the chosen one.
"""

from __future__ import annotations

import time
from typing import Any

import pytest

from tests.e2e.test_clinic import patient
from tests.support.browser import Service, login, new_context
from tests.support.server import free_port, serve_subprocess, stop_gracefully

pytestmark = pytest.mark.e2e


def test_the_live_page_offers_the_running_robots(service: Service, browser: Any) -> None:
    api = service.api()
    robot2 = serve_subprocess(service.data_dir, free_port(), "--role", "station", "--station", "robot-2")
    try:
        deadline = time.monotonic() + 60
        # registered, with its runners ready (a start on it is refused before)
        while "robot-2" not in {s["name"] for s in api.get("/stations").json() if s["runners"] == "ready"}:
            assert time.monotonic() < deadline and robot2.poll() is None, "the second station is not ready"
            time.sleep(0.3)
        p = patient(api, "ROBOT-CHOICE")
        rx = api.post(
            "/prescriptions",
            json={
                "patient_id": p["id"],
                "exercise_type": "hip_rom",
                "hip_flexion_min_deg": 0,
                "hip_flexion_max_deg": 30,
                "period_s": 4,
                "repetitions": 3,
            },
        ).json()
        sid = api.post("/sessions", json={"prescription_id": rx["id"]}).json()["id"]
        ctx = new_context(browser, viewer=False)
        page = ctx.new_page()
        try:
            login(page, service)
            page.goto(f"{service.base}/static/live.html?session={sid}")
            page.wait_for_selector("#station-field:visible")
            options = page.eval_on_selector_all("#station option", "os => os.map(o => o.value).filter(Boolean)")
            assert "robot-2" in options and len(options) == 2, options
            page.click("#btn-start")
            page.wait_for_selector("#action-error:has-text('choose the one the patient is on')")
            assert api.get(f"/sessions/{sid}").json()["state"] == "scheduled"
            page.select_option("#station", "robot-2")
            page.click("#btn-start")
            page.wait_for_selector("#btn-pause:visible")
            s = api.get(f"/sessions/{sid}").json()
            assert s["state"] == "running" and s["station"] == "robot-2", s
            page.click("#btn-stop")
        finally:
            ctx.close()
    finally:
        stop_gracefully(robot2)
