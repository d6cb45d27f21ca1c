"""The therapist's product in a real browser (issue 18, items 4-9), at 1280x800 and at 1024x768.

A real ``rehab serve`` (its viewer on) and headless Chromium: the clinical words (decimal commas, height in
cm, messages without field names, one speed limit, a therapist's stop as a normal end, the trip formatter),
the CPM-like prescription (pauses added to the cycle, warm-up before and apart, speed as a share of the
limit, remaining time), protocols with a progression capped at the assessed limit, "Repeat last session"
and cancelling a scheduled session, the engineering settings closed by default, the clinical record and the
patient's progress (screen and print), and the 3D view (hiding it gives its space back, the tablet layout).
Screenshots go to ``test-artifacts/clinic/``; with ``REHAB_DOCS_SHOTS=1`` the ones the docs show are
written to ``docs/screenshots/`` too.
"""

from __future__ import annotations

import os
import re
import shutil
import time
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.test_dashboard import COUNT_COLOURED, real_errors, watch_errors
from tests.support.browser import ROOT, Service, login, new_context, wait_ready

pytestmark = pytest.mark.e2e
SIZES = [pytest.param((1280, 800), id="1280x800"), pytest.param((1024, 768), id="1024x768")]
#: what must never reach the page: internal field names and regular expressions
INTERNAL = re.compile(r"\b\w+_(deg|s|m|kg|hz|nm|pct)\b|\^\[|spec_version|patient_id")
DATE_TZ = re.compile(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d UTC([+−]\d\d:\d\d)?")
DISMISS_WEBGL_NOTICE = """() => { for (const el of document.querySelectorAll('div, p, span')) {
  if (el.textContent !== 'Software WebGL rendering detected') continue;
  let n = el; for (let i = 0; i < 8 && n; i++, n = n.parentElement) {
    const b = n.querySelector && n.querySelector('button'); if (b) { b.click(); return true; } } } return false; }"""


def shot(
    page: Any, artifacts: Path, name: str, size: tuple[int, int], *, full_page: bool = True, docs: int | None = None
) -> None:
    """A screenshot in test-artifacts/clinic/; with REHAB_DOCS_SHOTS=1 the one of width ``docs`` (the one
    docs/clinic.md shows) in docs/screenshots/ too."""
    out = artifacts / "clinic"
    out.mkdir(exist_ok=True)
    path = out / f"{name}-{size[0]}.png"
    page.screenshot(path=str(path), full_page=full_page)
    if docs == size[0] and os.environ.get("REHAB_DOCS_SHOTS"):
        shutil.copy(path, ROOT / "docs" / "screenshots" / path.name)


def page_for(browser: Any, service: Service, size: tuple[int, int], viewer: bool = False) -> tuple[Any, Any, list]:
    ctx = new_context(browser, *size, viewer=viewer)
    page = ctx.new_page()
    errors = watch_errors(page)
    login(page, service)
    return ctx, page, errors


def patient(api: Any, code: str, **kw: Any) -> dict:
    r = api.post("/patients", json={"code": code, "leg_side": "right", "body_mass_kg": 70, "height_m": 1.7, **kw})
    r.raise_for_status()
    return r.json()


def wait_final(api: Any, sid: int, timeout: float = 60) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = api.get(f"/sessions/{sid}").json()
        if s["state"] in ("completed", "stopped", "aborted", "interrupted") and s.get("live") is None:
            return s
        time.sleep(0.2)
    raise AssertionError(f"session {sid} did not end: {s}")


def visible_text(page: Any) -> str:
    return page.evaluate("document.body.innerText")


# ---------------------------------------------------------------- item 4: clinical words
@pytest.mark.parametrize("size", SIZES)
def test_clinical_words(service: Service, browser: Any, artifacts: Path, size: tuple[int, int]) -> None:
    api = service.api()
    ctx, page, errors = page_for(browser, service, size)
    code = f"WORDS-{size[0]}"
    # the patient's form: a decimal comma, the height in centimetres ("1,76" is metres: did you mean cm?)
    page.goto(service.base + "/static/patients.html")
    wait_ready(page)
    page.fill("#code", "Jane Doe")
    page.fill("#body_mass_kg", "72,5")
    page.fill("#height_cm", "1,76")
    page.click("#save-patient")
    page.wait_for_selector("[data-err-for=height_cm]:has-text('did you mean 176 cm')")
    page.fill("#height_cm", "176")
    page.click("#save-patient")
    err = page.wait_for_selector("[data-err-for=code]:not(:empty)")
    assert "letters, digits" in err.inner_text() and "^[" not in visible_text(page)
    page.fill("#code", code)
    page.fill("#knee_flexion_max_deg", "95,5")
    page.click("#save-patient")
    page.wait_for_selector(f"#saved:has-text('Patient {code} created')")
    p = next(x for x in api.get("/patients", params={"q": code}).json()["items"])
    assert (p["body_mass_kg"], p["height_m"], p["knee_flexion_max_deg"]) == (72.5, 1.76, 95.5)
    # the exercise form: 7,5 s is 7.5 s (not 75); a word is not a number; rejections in clinical words
    page.goto(f"{service.base}/static/exercise.html?patient={p['id']}")
    page.wait_for_selector("#preview-status:has-text('accepts')")
    page.fill("#period_s", "7,5")
    page.wait_for_selector("#d-cycle:has-text('7.5 s')")
    page.fill("#repetitions", "three")
    page.wait_for_selector("[data-err-for=repetitions]:has-text('Type a number')")
    page.fill("#repetitions", "2")
    all_messages = ".err, .form-error"
    page.fill("#hip_flexion_max_deg", "130")
    page.wait_for_selector("[data-err-for=hip_flexion_max_deg]:has-text('above')")
    messages = page.eval_on_selector_all(all_messages, "els => els.map(e => e.textContent).join(' | ')")
    assert "Hip flexion to 130° is above" in messages
    page.fill("#hip_flexion_max_deg", "40")
    page.fill("#period_s", "0,6")
    page.wait_for_selector("[data-err-for=period_s]:has-text('°/s')")
    messages += page.eval_on_selector_all(all_messages, "els => els.map(e => e.textContent).join(' | ')")
    assert "hip flexion speed" in messages and not INTERNAL.search(messages), messages
    # one speed limit, the service's: 90 deg/s on the exercise page and on the live page (not the trip's 113)
    assert "Speed limit: 90 °/s" in page.inner_text("#speed-limit-hint")
    shot(page, artifacts, "words-exercise-rejected", size, docs=1280)
    page.fill("#period_s", "8")
    page.wait_for_selector("#preview-status:has-text('accepts')")
    page.click("#save-rx")
    page.wait_for_url("**/live.html?session=*")
    sid = int(re.search(r"session=(\d+)", page.url).group(1))
    page.wait_for_selector("#btn-start:not([hidden])")
    assert "Speed limit 90 °/s" in page.inner_text("#plan")
    assert "113" not in visible_text(page)
    page.click("#btn-start")
    page.wait_for_selector("#conn-banner:has-text('telemetry connected')")
    # a therapist's stop is a normal end, not an alarm
    page.click("#btn-stop")
    page.wait_for_selector("#trip-banner.ended:has-text('ended by the therapist')")
    assert not page.locator("#trip-banner.bad").count() and not page.locator("#estop-banner").is_visible()
    assert page.locator("#state-badge .badge.stopped").inner_text().lower() == "ended by the therapist"
    shot(page, artifacts, "words-live-ended", size, full_page=False, docs=1024)
    wait_final(api, sid)
    # the log page: one date format with the time zone, to the second
    page.goto(f"{service.base}/static/log.html?session={sid}")
    wait_ready(page)
    assert DATE_TZ.fullmatch(page.inner_text("#when").split(" – ")[0]), page.inner_text("#when")
    assert all(
        DATE_TZ.fullmatch(t)
        for t in page.eval_on_selector_all("#events tbody td:nth-child(2)", "els => els.map(e => e.textContent)")
    )
    assert not real_errors(errors), errors
    ctx.close()


def test_trip_messages_prefer_the_clinical_message(service: Service, browser: Any, artifacts: Path) -> None:
    """A trip event carrying a clinical message (joint and motion, degrees, deg/s, what happened, what to do)
    is shown with it, the engineer's message kept in the export; without one, its message."""
    from app.store import crud
    from app.store.db import make_engine, make_sessionmaker
    from tests.support.records import store_session

    clinical = (
        "Knee flexion moved at 118 °/s, above the safety limit of 113 °/s: the drive stopped the leg. "
        "Check the patient, then restart at a lower speed."
    )
    engine = make_engine(f"sqlite:///{service.data_dir / 'rehab.db'}")
    sm = make_sessionmaker(engine)
    trip = {
        "kind": "safety",
        "cause": "velocity",
        "t": 5.0,
        "message": "velocity trip at the knee at t=5.000 s: 2.06 beyond limit 1.96",
        "data": {"cause": "velocity", "joint": 1, "clinical_message": clinical},
    }
    plain = {"kind": "safety", "cause": "tracking_error", "t": 6.0, "message": "tracking error 15.2° above 15°"}
    sid = store_session(sm, 8.0, code="TRIP-WORDS", state="aborted", events=[trip, plain])
    with sm() as db:
        crud.set_session_fields(db, sid, end_reason="velocity trip at the knee")
    engine.dispose()
    for size in ((1280, 800), (1024, 768)):
        ctx, page, errors = page_for(browser, service, size)
        page.goto(f"{service.base}/static/log.html?session={sid}")
        wait_ready(page)
        stops = page.inner_text("#stops")
        assert clinical in stops and "2.06 beyond" not in stops and "tracking error 15.2° above 15°" in stops
        assert clinical in page.inner_text("#events")
        shot(page, artifacts, "words-trip-record", size)
        assert not real_errors(errors), errors
        ctx.close()


def test_the_record_flags_motion_beyond_the_assessed_limits(service: Service, browser: Any, artifacts: Path) -> None:
    """Issue 18, item 3: a leg that went past the patient's assessed range (a drive cut, a spasm) is flagged on the
    record with the joint, the motion, degrees and when, at both sizes; here the stored samples put the knee 0.2 rad
    (11.5°) into extension for 0.1 s at 10.1 s, past the assessed 0°, and the record's own summary finds it."""
    from app.store.db import make_engine, make_sessionmaker
    from tests.support.records import CHUNK, store_session

    at = 10_100  # sample index (1 kHz)

    def hyperextend(first: int, t: Any, arrays: dict) -> None:
        lo = at - first
        if 0 <= lo < len(t):
            arrays["q"][lo : lo + 100, 1] = 0.2  # joint coordinates: the knee's sign is flipped

    engine = make_engine(f"sqlite:///{service.data_dir / 'rehab.db'}")
    sid = store_session(make_sessionmaker(engine), 20.0, code="BEYOND-1", state="aborted", edit=hyperextend)
    engine.dispose()
    assert at % CHUNK + 100 <= CHUNK  # (one chunk holds the whole excursion)
    for size in SIZES:
        ctx, page, errors = page_for(browser, service, size.values[0])
        page.goto(f"{service.base}/static/log.html?session={sid}")
        wait_ready(page)
        flag = page.locator("#beyond")
        assert flag.is_visible()
        text = flag.inner_text()
        assert "knee extension reached -11.5°" in text and "11.5° beyond the assessed limit of 0°" in text, text
        assert "at 10.1 s" in text, text
        shot(page, artifacts, "record-beyond-assessed", size.values[0])
        assert not real_errors(errors), errors
        ctx.close()


# ---------------------------------------------------------------- item 5: the CPM-like prescription
@pytest.mark.parametrize("size", SIZES)
def test_cpm_prescription(service: Service, browser: Any, artifacts: Path, size: tuple[int, int]) -> None:
    api = service.api()
    p = patient(api, f"CPM-{size[0]}", treated_joint="knee")
    ctx, page, errors = page_for(browser, service, size)
    page.goto(f"{service.base}/static/exercise.html?patient={p['id']}")
    page.wait_for_selector("#preview-status:has-text('accepts')")
    # the case: knee 10 -> 80 deg, 10 s and 3 s pauses at each end: added to the cycle (26 deg/s, 16 s)
    page.fill("#knee_flexion_min_deg", "10")
    page.fill("#knee_flexion_max_deg", "80")
    page.fill("#period_s", "10")
    page.fill("#hold_flexion_s", "3")
    page.fill("#hold_extension_s", "3")
    page.wait_for_selector("#d-cycle:has-text('16.0 s')")
    assert "motion 10.0 s + pauses 3.0 s and 3.0 s" in page.inner_text("#d-cycle")
    assert re.match(r"0\.0 / 26\.[23] / 0\.0 °/s", page.inner_text("#d-speed")), page.inner_text("#d-speed")
    # the speed as a share of the limit: 50 % of 90 deg/s
    page.check("input[name=pace][value=percent]")
    page.fill("#speed_percent", "50")
    page.wait_for_selector("#d-speed:has-text('45.0')")
    # warm-up cycles before and apart from the repetitions: a short session to run
    page.check("input[name=pace][value=period]")
    page.fill("#knee_flexion_max_deg", "30")
    page.fill("#period_s", "2")
    page.fill("#hold_flexion_s", "0,5")
    page.fill("#hold_extension_s", "0")
    page.fill("#warmup_cycles", "1")
    page.fill("#repetitions", "2")
    page.wait_for_selector("#d-reps:has-text('2 + 1 warm-up')")
    shot(page, artifacts, "cpm-exercise", size, docs=1280)
    page.click("#save-rx")
    page.wait_for_url("**/live.html?session=*")
    sid = int(re.search(r"session=(\d+)", page.url).group(1))
    page.wait_for_selector("#btn-start:not([hidden])")
    page.click("#btn-start")
    # moving to the start of the range, then the warm-up, which is not a repetition
    page.wait_for_selector("#kpi-phase:has-text('warm-up 1 of 1')", timeout=20000)
    assert page.inner_text("#kpi-reps").startswith("0 / 2")
    rem1 = page.inner_text("#kpi-remaining")
    time.sleep(1.0)
    rem2 = page.inner_text("#kpi-remaining")
    assert rem2 < rem1, (rem1, rem2)  # m:ss.s strings of the same width: counting down
    shot(page, artifacts, "cpm-live-warmup", size, full_page=False, docs=1024)
    page.wait_for_selector("#trip-banner.ended:has-text('Session completed')", timeout=30000)
    assert page.inner_text("#kpi-reps").startswith("2 / 2")
    s = wait_final(api, sid)
    assert s["state"] == "completed"
    assert not real_errors(errors), errors
    ctx.close()


# ---------------------------------------------------------------- item 6: protocols, progression, repeat, cancel
@pytest.mark.parametrize("size", SIZES)
def test_protocols_progression_repeat_and_cancel(
    service: Service, browser: Any, artifacts: Path, size: tuple[int, int]
) -> None:
    api = service.api()
    p = patient(api, f"PROTO-{size[0]}", treated_joint="knee", knee_flexion_max_deg=70)
    ctx, page, errors = page_for(browser, service, size)
    # the exercise page opens on the patient's treated joint
    page.goto(f"{service.base}/static/exercise.html?patient={p['id']}")
    page.wait_for_selector("#preview-status:has-text('accepts')")
    assert page.is_checked("input[name=exercise_type][value=knee_rom]")
    page.fill("#knee_flexion_min_deg", "10")
    page.fill("#knee_flexion_max_deg", "50")
    page.fill("#period_s", "3")
    page.fill("#repetitions", "1")
    page.wait_for_selector("#preview-status:has-text('accepts')")
    page.click("#protocol-box summary")
    page.fill("#protocol-name", "Knee CPM")
    page.fill("#progression_deg", "15")
    page.click("#save-protocol")
    page.wait_for_selector("#protocol-saved:has-text('Knee CPM')")
    maxima = []
    for _ in range(3):
        page.goto(f"{service.base}/static/patients.html?patient={p['id']}")
        wait_ready(page)
        page.click("#protocols a:has-text('Next session')")
        page.wait_for_selector("#protocol-banner:not([hidden])")
        page.wait_for_selector("#preview-status:has-text('accepts')")
        maxima.append(page.input_value("#knee_flexion_max_deg"))
        if len(maxima) == 3:
            break
        page.click("#save-rx")
        page.wait_for_url("**/live.html?session=*")
        sid = int(re.search(r"session=(\d+)", page.url).group(1))
        page.wait_for_selector("#btn-start:not([hidden])")
        page.click("#btn-start")
        page.wait_for_selector("#trip-banner.ended:has-text('Session completed')", timeout=30000)
        wait_final(api, sid)
    # +15 deg per completed session, capped at the assessed 70 deg and said so
    assert maxima == ["50", "65", "70"]
    assert "capped" in page.inner_text("#protocol-banner") and "session 3" in page.inner_text("#protocol-banner")
    shot(page, artifacts, "protocol-next-session", size, docs=1024)
    # repeat last session: a new session of the last prescription (65 deg)
    page.goto(f"{service.base}/static/patients.html?patient={p['id']}")
    wait_ready(page)
    page.click("#repeat-last")
    page.wait_for_url("**/live.html?session=*")
    page.wait_for_selector("#btn-cancel:not([hidden])")
    assert "Knee flexion 10…65°" in page.inner_text("#plan")
    # cancel a scheduled session (from the live page, and from the patient's page)
    page.click("#btn-cancel")
    page.wait_for_selector("#trip-banner.ended:has-text('cancelled before it started')")
    rx = api.get("/prescriptions", params={"patient_id": p["id"]}).json()["items"][0]
    sid2 = api.post("/sessions", json={"prescription_id": rx["id"]}).json()["id"]
    page.goto(f"{service.base}/static/patients.html?patient={p['id']}")
    wait_ready(page)
    page.wait_for_selector(f"#scheduled li[data-session='{sid2}']")
    shot(page, artifacts, "patient-treatment", size, docs=1280)
    page.click(f"#scheduled button:has-text('Cancel session {sid2}')")
    page.wait_for_selector(f"#scheduled li[data-session='{sid2}']", state="detached")
    assert api.get(f"/sessions/{sid2}").json()["state"] == "stopped"
    page.goto(f"{service.base}/static/history.html?patient={p['id']}")
    page.wait_for_selector("#sessions-table .badge.cancelled")
    assert page.locator("#sessions-table .badge.cancelled").count() == 2
    assert not real_errors(errors), errors
    ctx.close()


# ---------------------------------------------------------------- item 7: engineering behind a closed section
@pytest.mark.parametrize("size", SIZES)
def test_engineering_settings_are_closed_by_default(
    service: Service, browser: Any, artifacts: Path, size: tuple[int, int]
) -> None:
    api = service.api()
    p = patient(api, f"ROLE-{size[0]}")
    ctx, page, errors = page_for(browser, service, size)
    page.goto(f"{service.base}/static/exercise.html?patient={p['id']}")
    page.wait_for_selector("#preview-status:has-text('accepts')")
    assert page.evaluate("document.querySelector('#engineering').open") is False
    for sel in ("input[name=controller]", "#plant", "#custom-gains", "#control_rate_hz", "#engineering-derived"):
        assert not page.locator(sel).first.is_visible(), sel
    text = visible_text(page)
    assert "spectral radius" not in text and "CGPD" not in text and "Kp" not in text
    shot(page, artifacts, "roles-exercise", size)
    page.click("#engineering summary")
    assert page.locator("#plant").is_visible() and page.locator("input[name=controller]").first.is_visible()
    assert "stability" in page.inner_text("#engineering-derived").lower()
    # the live page: the plan in clinical words, the controller and plant in closed engineering details
    rx = api.post(
        "/prescriptions",
        json={
            "patient_id": p["id"],
            "exercise_type": "hip_rom",
            "hip_flexion_min_deg": 0,
            "hip_flexion_max_deg": 30,
            "period_s": 8,
            "repetitions": 2,
        },
    ).json()
    sid = api.post("/sessions", json={"prescription_id": rx["id"]}).json()["id"]
    page.goto(f"{service.base}/static/live.html?session={sid}")
    page.wait_for_selector("#btn-start:not([hidden])")
    assert page.evaluate("document.querySelector('#engineering-details').open") is False
    assert not page.locator("#engineering-text").is_visible() and "CGPD" not in page.inner_text("#now-panel")
    assert not real_errors(errors), errors
    ctx.close()


# ---------------------------------------------------------------- item 8: the clinical record and the progress
@pytest.mark.parametrize("size", SIZES)
def test_clinical_record_and_progress(service: Service, browser: Any, artifacts: Path, size: tuple[int, int]) -> None:
    api = service.api()
    p = patient(
        api,
        f"REC-{size[0]}",
        leg_side="left",
        knee_flexion_max_deg=80,
        treated_joint="knee",
        notes="Total knee arthroplasty, left, day 5",
    )
    rx = api.post(
        "/prescriptions",
        json={
            "patient_id": p["id"],
            "exercise_type": "knee_rom",
            "knee_flexion_min_deg": 20,
            "knee_flexion_max_deg": 50,
            "period_s": 3,
            "repetitions": 2,
        },
    ).json()
    done = []
    for stop in (False, True):
        sid = api.post("/sessions", json={"prescription_id": rx["id"]}).json()["id"]
        api.post(f"/sessions/{sid}/start").raise_for_status()
        if stop:
            api.post(f"/sessions/{sid}/pause", json={"reason": "pain"}).raise_for_status()
            api.post(f"/sessions/{sid}/stop", json={"reason": "patient tired"}).raise_for_status()
        done.append(wait_final(api, sid)["id"])
    ctx, page, errors = page_for(browser, service, size)
    page.goto(f"{service.base}/static/log.html?session={done[0]}")
    wait_ready(page)
    facts = page.inner_text("#facts")
    assert p["code"] in facts and "left leg" in facts and "Total knee arthroplasty" in facts
    assert page.input_value("#therapist") == "therapist1"
    # achieved within the exercise: the lead-in from rest (0 deg) is not counted
    knee = page.inner_text("#rom-table tbody tr:nth-child(2)")
    lo = float(re.search(r"(-?[\d.]+) … (-?[\d.]+)\s+\d+ %", knee).group(1))
    assert 18 < lo < 22, knee
    assert "ran to its end" in page.inner_text("#stops")
    page.fill("#therapist", "A. Physio, PT")
    page.fill("#comments", "Tolerated well; no pain at 50°.")
    page.click("#save-note")
    page.wait_for_selector("#note-status:has-text('Saved')")
    page.reload()
    wait_ready(page)
    assert page.input_value("#therapist") == "A. Physio, PT"
    assert page.input_value("#comments") == "Tolerated well; no pain at 50°."
    shot(page, artifacts, "record-log", size, docs=1280)
    # print: comments as text, the sign-off line, the appendix; legends with their colours, without values
    page.emulate_media(media="print")
    assert page.locator("#comments-print").inner_text() == "Tolerated well; no pain at 50°."
    assert not page.locator("#comments").is_visible() and page.locator(".signoff").is_visible()
    assert page.locator("#appendix").is_visible() and not page.locator("#exports").is_visible()
    legend = page.evaluate("""() => [...document.querySelectorAll('#plot-angles .u-legend .u-series')].map(s => ({
        label: s.querySelector('.u-label') && s.querySelector('.u-label').textContent,
        value: s.querySelector('.u-value') ? getComputedStyle(s.querySelector('.u-value')).display : 'none',
        exact: getComputedStyle(s).printColorAdjust || getComputedStyle(s).webkitPrintColorAdjust}))""")
    assert [x["label"] for x in legend][1:4] == ["hip", "hip ref", "knee"], legend
    assert all(x["value"] == "none" and x["exact"] == "exact" for x in legend), legend
    shot(page, artifacts, "record-print", size, docs=1024)
    page.pdf(path=str(artifacts / "clinic" / f"record-report-{size[0]}.pdf"), format="A4")
    page.emulate_media(media="screen")
    # the stopped one: the pause and the stop with their reasons
    page.goto(f"{service.base}/static/log.html?session={done[1]}")
    wait_ready(page)
    stops = page.inner_text("#stops")
    assert "Paused" in stops and "patient tired" in stops and "therapist1" in stops
    # the patient's page: range of motion across sessions against the assessed limits, and its print view
    page.goto(f"{service.base}/static/patients.html?patient={p['id']}")
    wait_ready(page)
    page.wait_for_selector("#prog-knee_flexion canvas")
    assert page.locator("#progress-table tbody tr").count() == 2
    drawn = page.evaluate(COUNT_COLOURED, ["#prog-knee_flexion canvas", [[214, 39, 40], [179, 20, 27]]])
    assert drawn and drawn[0]["coloured"] > 100, drawn
    shot(page, artifacts, "progress", size, docs=1280)
    page.emulate_media(media="print")
    assert page.locator("#progress").is_visible() and page.locator("#prog-knee_flexion canvas").is_visible()
    assert not page.locator("#patient-form").is_visible() and not page.locator("#treatment").is_visible()
    assert p["code"] in page.inner_text("#progress-head")
    shot(page, artifacts, "progress-print", size, docs=1024)
    page.emulate_media(media="screen")
    assert not real_errors(errors), errors
    ctx.close()


# ---------------------------------------------------------------- item 9: the 3D view
@pytest.mark.parametrize("size", SIZES)
def test_3d_view_layout_and_hiding(service: Service, browser: Any, artifacts: Path, size: tuple[int, int]) -> None:
    api = service.api()
    p = patient(api, f"VIEW-{size[0]}", leg_side="left")
    rx = api.post(
        "/prescriptions",
        json={
            "patient_id": p["id"],
            "exercise_type": "knee_rom",
            "knee_flexion_min_deg": 10,
            "knee_flexion_max_deg": 60,
            "period_s": 6,
            "repetitions": 20,
        },
    ).json()
    sid = api.post("/sessions", json={"prescription_id": rx["id"]}).json()["id"]
    api.post(f"/sessions/{sid}/start").raise_for_status()
    ctx, page, errors = page_for(browser, service, size, viewer=True)
    try:
        page.goto(f"{service.base}/static/live.html?session={sid}")
        frame_el = page.wait_for_selector("#viewer iframe.viewer-frame")
        main_w = page.evaluate("document.querySelector('#main').clientWidth")
        iframe_w = frame_el.bounding_box()["width"]
        if size[0] <= 1100:
            # the tablet layout: the 3D view takes the whole width (the viewer's panel then docks beside the leg
            # instead of covering it: viser switches to its narrow layout below 768 px)
            assert iframe_w > 0.85 * main_w and iframe_w > 768, (iframe_w, main_w)
        frame = frame_el.content_frame()
        frame.wait_for_selector("canvas", timeout=30000)
        time.sleep(4)
        frame.evaluate(DISMISS_WEBGL_NOTICE)
        frame.wait_for_function("document.body.innerText.includes('seen from the patient')", timeout=20000)
        assert "left leg" in frame.evaluate("document.body.innerText")
        shot(page, artifacts, "view-left-leg", size, full_page=False, docs=1280)
        # hiding the view gives its space back: one line, and the numbers take the width
        now_before = page.locator("#now-panel").bounding_box()["width"]
        page.click(".viewer-toggle")
        page.wait_for_selector("#viewer .viewer-hidden")
        viewer_box = page.locator("section.viewer-panel").bounding_box()
        now_after = page.locator("#now-panel").bounding_box()["width"]
        assert viewer_box["height"] < 90, viewer_box
        assert now_after > 0.9 * main_w and now_after >= now_before, (now_before, now_after, main_w)
        assert page.locator("#now-panel").bounding_box()["y"] < viewer_box["y"] + viewer_box["height"] + 40
        shot(page, artifacts, "view-hidden", size, full_page=False, docs=1024)
        # shown again on this device, which draws WebGL in software: offered in its own tab, until a person
        # embeds it anyway
        page.click(".viewer-toggle")
        tab = page.wait_for_selector("#viewer .viewer-separate a.viewer-tab")
        assert tab.get_attribute("href").endswith(f":{service.viewer_port}/?session={sid}")
        page.click("#viewer .viewer-embed")
        page.wait_for_selector("#viewer iframe.viewer-frame")
        assert not page.locator("section.viewer-panel.viewer-off").count()
    finally:
        api.post(f"/sessions/{sid}/stop")
    assert not real_errors(errors), errors
    ctx.close()
