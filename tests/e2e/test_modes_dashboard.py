"""The therapy modes in a real browser (issue 13, item 6): the exercise page's mode with its plain-language
explanation, the guidance slider and the simulated patient's effort; the live page's guidance changed live,
the participation gauge and the interaction torque per joint; the log's participation over the repetitions;
the stop bar still there. Screenshots go to ``test-artifacts/modes/``."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.test_clinic import INTERNAL, page_for, patient, wait_final
from tests.e2e.test_dashboard import real_errors
from tests.support.browser import Service, wait_js

pytestmark = pytest.mark.e2e


def test_assist_as_needed_from_the_dashboard(service: Service, browser: Any, artifacts: Path) -> None:
    api = service.api()
    p = patient(api, "MODES-1", treated_joint="hip")
    ctx, page, errors = page_for(browser, service, (1280, 800))
    out = artifacts / "modes"
    out.mkdir(exist_ok=True)
    page.goto(f"{service.base}/static/exercise.html?patient={p['id']}")
    page.wait_for_selector("#preview-status:has-text('accepts')")
    assert page.is_hidden("#effort-field") and "need not help" in page.inner_text("#mode-explanation")
    # transparent with a passive leg is refused next to the effort, in words
    page.check("input[name=mode][value=transparent]")
    assert "carries only itself" in page.inner_text("#mode-explanation")
    page.fill("#patient_strength_pct", "0")
    page.wait_for_selector("[data-err-for=patient_strength_pct]:has-text('needs some effort')")
    assert not INTERNAL.search(page.inner_text("[data-err-for=patient_strength_pct]"))
    # assist as needed, an able simulated patient, 80 % guidance to start with
    page.check("input[name=mode][value=assist_as_needed]")
    assert page.is_visible("#guidance-field") and "helps only as much as needed" in page.inner_text("#mode-explanation")
    page.fill("#hip_flexion_min_deg", "0")
    page.fill("#hip_flexion_max_deg", "40")
    page.fill("#period_s", "2")
    page.fill("#repetitions", "4")
    page.fill("#patient_strength_pct", "80")
    page.fill("#guidance_pct", "80")
    page.wait_for_selector("#d-mode:has-text('guidance 80 %')")
    assert "80 % effort" in page.inner_text("#d-mode")
    page.screenshot(path=str(out / "exercise.png"), full_page=True)
    page.click("#save-rx")
    page.wait_for_url("**/live.html?session=*")
    sid = int(re.search(r"session=(\d+)", page.url).group(1))
    page.wait_for_selector("#btn-start:not([hidden])")
    page.wait_for_selector("#therapy:not([hidden])")
    assert page.inner_text("#therapy-mode") == "Assist as needed"
    page.click("#btn-start")
    # live: the interaction torque per joint and the guidance arrive with the state
    wait_js(page, "document.querySelector('#interaction-table tr[data-j=\"0\"] .int').textContent !== '–'", 20000)
    page.wait_for_selector("#kpi-guidance:has-text('80')")
    page.eval_on_selector("#guidance-live", "el => { el.value = 60; el.dispatchEvent(new Event('input')); }")
    page.click("#btn-guidance")
    page.wait_for_selector("#kpi-guidance:has-text('60')")
    wait_js(page, "Number(document.querySelector('#participation-gauge').value) > 0", 20000)
    page.wait_for_selector(f"button.stop-bar[data-id='{sid}']", timeout=5000)  # the stop bar still stops this session
    page.screenshot(path=str(out / "live.png"), full_page=False)
    s = wait_final(api, sid)
    assert s["state"] == "completed"
    events = api.get(f"/sessions/{sid}/events").json()["items"]
    assert any(e["message"].startswith("Guidance set to 60 %") for e in events)
    # the log: participation and guidance per repetition, as a plot
    page.goto(f"{service.base}/static/log.html?session={sid}")
    page.wait_for_selector("#participation-plot-box:not([hidden]) #plot-participation .uplot")
    assert "%" in page.inner_text("#participation") and "not measured" not in page.inner_text("#participation")
    page.screenshot(path=str(out / "log.png"), full_page=True)
    assert not real_errors(errors), errors
    ctx.close()


def test_a_mode_without_guidance_shows_no_guidance(service: Service, browser: Any, artifacts: Path) -> None:
    """Resistive: the robot resists the patient, it does not guide him. The live page shows no guidance tile and
    no slider (they read '0 %' before, which a therapist would take for a setting), but the participation."""
    api = service.api()
    p = patient(api, "MODES-R", treated_joint="hip")
    rx = api.post(
        "/prescriptions",
        json={
            "patient_id": p["id"],
            "exercise_type": "hip_rom",
            "hip_flexion_min_deg": 0,
            "hip_flexion_max_deg": 30,
            "period_s": 4,
            "repetitions": 2,
            "mode": "resistive",
            "patient_strength_pct": 80,
        },
    )
    assert rx.status_code == 201, rx.text
    sid = api.post("/sessions", json={"prescription_id": rx.json()["id"]}).json()["id"]
    ctx, page, errors = page_for(browser, service, (1280, 800))
    page.goto(f"{service.base}/static/live.html?session={sid}")
    page.wait_for_selector("#therapy:not([hidden])")
    assert page.inner_text("#therapy-mode") == "Resistive"
    assert page.is_hidden("#kpi-guidance") and page.is_hidden("#live-guidance")
    assert page.is_visible("#kpi-participation")
    # the engineering details: the assessed range where the patient moves the leg, the served trip factor
    page.click("#engineering-details summary")
    text = page.inner_text("#engineering-text")
    assert "assessed range where he moves the leg" in text and "1.25 × the speed limit" in text, text
    out = artifacts / "modes"
    out.mkdir(exist_ok=True)
    page.screenshot(path=str(out / "live-resistive.png"), full_page=False)
    assert not real_errors(errors), errors
    ctx.close()
