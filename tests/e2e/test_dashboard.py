"""The therapist's dashboard end to end: a real ``rehab serve`` and headless Chromium.

One flow walks the pages in the order a therapist does (log in, create a
patient, configure an exercise the server rejects and then one it accepts,
start it, watch the numbers change, emergency stop, read the log, export CSV,
compare controllers); the others check the keyboard emergency stop with a
dropped telemetry connection, the tablet layout and logout. Screenshots of
every page go to ``test-artifacts/``.
"""

from __future__ import annotations

import csv
import io
import re
import time
from pathlib import Path
from typing import Any

import pytest

from tests.support.browser import Service, login, new_context, wait_js, wait_ready

pytestmark = pytest.mark.e2e

# JavaScript: how many pixels of a canvas are drawn in (roughly) one of the given colours.
COUNT_COLOURED = """([sel, colours]) => {
  const out = [];
  for (const c of document.querySelectorAll(sel)) {
    const ctx = c.getContext('2d');
    const d = ctx.getImageData(0, 0, c.width, c.height).data;
    let n = 0, ink = 0;
    for (let i = 0; i < d.length; i += 4) {
      if (d[i + 3] < 40) continue;
      ink++;
      for (const [r, g, b] of colours) {
        if (Math.abs(d[i] - r) < 40 && Math.abs(d[i + 1] - g) < 40 && Math.abs(d[i + 2] - b) < 40) { n++; break; }
      }
    }
    out.push({w: c.width, h: c.height, ink, coloured: n});
  }
  return out;
}"""
# the joints' and the controllers' colours (app/vocabulary.py)
SERIES_RGB = [[31, 119, 180], [214, 39, 40], [44, 160, 44], [0, 114, 178], [213, 94, 0], [0, 158, 115]]


def watch_errors(page: Any) -> list[str]:
    """Collect the dashboard's own script errors (not those of the embedded viewer, another origin)."""
    errors: list[str] = []

    def on_console(m: Any) -> None:
        url = (m.location or {}).get("url", "")
        if m.type == "error" and "/static/" in url:
            errors.append(f"console {m.type}: {m.text} ({url})")

    def on_error(e: Any) -> None:
        stack = getattr(e, "stack", "") or ""
        if "/static/" in stack or not stack:
            errors.append(f"pageerror: {e} {stack[:300]}")

    page.on("pageerror", on_error)
    page.on("console", on_console)
    return errors


def real_errors(errors: list[str]) -> list[str]:
    """Console errors other than the 4xx answers the pages handle (401 before login, 422 rejections, 409)."""
    ignore = (
        "status of 401",
        "status of 422",
        "status of 409",
        "no session chosen",
        "ERR_CONNECTION_REFUSED",
        "net::ERR",
    )
    return [e for e in errors if not any(s in e for s in ignore)]


def shot(page: Any, artifacts: Path, name: str, full_page: bool = True) -> None:
    """Save a screenshot (live pages: the viewport, where the fixed stop bar really is)."""
    page.screenshot(path=str(artifacts / f"{name}.png"), full_page=full_page)


def cell_numbers(page: Any) -> list[str]:
    return page.eval_on_selector_all("#live-table td.num", "els => els.map(e => e.textContent.trim())")


def hip_session(service: Service, code: str, repetitions: int = 5, start: bool = True) -> tuple[int, int]:
    """(session id, prescription id) of a hip ROM session (0-30 deg, 8 s cycles) of a new patient ``code``,
    started unless ``start`` is False."""
    api = service.api()
    p = api.post("/patients", json={"code": code, "leg_side": "right", "body_mass_kg": 70, "height_m": 1.75}).json()
    rx = api.post(
        "/prescriptions",
        json={
            "patient_id": p["id"],
            "exercise_type": "hip_rom",
            "hip_flexion_min_deg": 0,
            "hip_flexion_max_deg": 30,
            "period_s": 8,
            "repetitions": repetitions,
        },
    ).json()
    sid = api.post("/sessions", json={"prescription_id": rx["id"]}).json()["id"]
    if start:
        api.post(f"/sessions/{sid}/start").raise_for_status()
    return sid, rx["id"]


def signed_in(browser: Any, service: Service) -> tuple[Any, Any, list[str]]:
    """(context, page, the page's script errors) of a therapist signed in, without the 3D view."""
    ctx = new_context(browser, viewer=False)
    page = ctx.new_page()
    errors = watch_errors(page)
    login(page, service)
    return ctx, page, errors


def test_therapist_flow(service: Service, browser: Any, artifacts: Path) -> None:
    ctx = new_context(browser)
    page = ctx.new_page()
    errors = watch_errors(page)

    # ---- login (a wrong password first)
    page.goto(service.base + "/")
    page.wait_for_url("**/static/login.html*")
    page.fill("#username", "therapist1")
    page.fill("#password", "not-the-password")
    page.click("#login-submit")
    page.wait_for_selector("#login-error:has-text('Wrong username or password')")
    shot(page, artifacts, "01-login")
    login(page, service)

    # ---- patients: create, then find by code
    page.wait_for_selector("#patient-form")
    page.fill("#code", "E2E-001")
    page.check("input[name=leg_side][value=left]")
    page.fill("#body_mass_kg", "72.5")
    page.fill("#height_cm", "178")
    page.fill("#knee_flexion_min_deg", "0")
    page.fill("#knee_flexion_max_deg", "90")
    page.click("#save-patient")
    page.wait_for_selector("#saved:has-text('Patient E2E-001 created')")
    page.fill("#search", "E2E")
    page.wait_for_selector("#patients-table tbody tr:has-text('E2E-001')")
    # a second patient, then the search narrows the list to one
    page.click("#new-patient")
    page.fill("#code", "OTHER-9")
    page.click("#save-patient")
    page.wait_for_selector("#saved:has-text('OTHER-9 created')")
    page.fill("#search", "E2E")
    wait_js(page, "document.querySelectorAll('#patients-table tbody tr').length === 1")
    page.click("#patients-table button.edit:has-text('E2E-001')")
    page.wait_for_selector("#form-h:has-text('Edit patient E2E-001')")
    assert page.input_value("#knee_flexion_max_deg") == "90"
    assert page.input_value("#body_mass_kg") == "72.5"
    page.fill("#body_mass_kg", "73")
    page.click("#save-patient")
    page.wait_for_selector("#saved:has-text('Patient E2E-001 saved')")
    page.wait_for_selector("#patients-table tbody tr:has-text('73.0')")
    shot(page, artifacts, "02-patients")
    pid = int(re.search(r"patient=(\d+)", page.url).group(1))

    # ---- exercise: knee ROM; the slider is bounded by the patient's limit
    page.click("#to-exercise")
    page.wait_for_url(f"**/exercise.html?patient={pid}")
    page.check("input[name=exercise_type][value=knee_rom]")
    assert page.get_attribute("#knee_flexion_max_r", "max") == "90"
    page.wait_for_selector("#preview-status:has-text('accepts')")
    # a period the server rejects: too fast for the speed limit; the message sits next to the period field
    page.fill("#knee_flexion_min_deg", "5")
    page.fill("#knee_flexion_max_deg", "60")
    page.fill("#period_s", "1")
    page.click("#save-rx")
    err = page.wait_for_selector("[data-err-for=period_s]:has-text('exceeds')")
    assert "°/s" in err.inner_text()
    assert page.locator("#period-field").evaluate("e => e.classList.contains('invalid')")
    assert page.locator("#period_s").get_attribute("aria-invalid") == "true"
    shot(page, artifacts, "03-exercise-rejected")
    # and a range beyond the patient's assessed limit, typed into the number box
    page.fill("#period_s", "8")
    page.fill("#knee_flexion_max_deg", "100")
    page.wait_for_selector('[data-err-for=knee_flexion_max_deg]:has-text("patient\'s assessed limit")')
    # gains the stability check rejects: the message sits next to the gains
    page.fill("#knee_flexion_max_deg", "60")
    page.click("#engineering summary")
    page.check("#custom-gains")
    page.fill("#gain-Kd", "4000")
    page.wait_for_selector("[data-err-for=gains]:has-text('stability check rejects')")
    page.uncheck("#custom-gains")
    page.click("#engineering summary")
    # an accepted one: the preview plot is drawn
    page.fill("#knee_flexion_max_deg", "60")
    page.fill("#repetitions", "4")
    page.wait_for_selector("#preview-status:has-text('accepts')")
    page.wait_for_selector("#derived:has-text('Total duration')")
    drawn = page.evaluate(COUNT_COLOURED, ["#preview-plot canvas", SERIES_RGB])
    assert drawn and drawn[0]["coloured"] > 100, drawn
    shot(page, artifacts, "04-exercise")
    page.click("#save-rx")
    page.wait_for_url("**/live.html?session=*")
    sid = int(re.search(r"session=(\d+)", page.url).group(1))

    # ---- live: start, numbers change, pause/resume, emergency stop, the event appears
    page.wait_for_selector("#btn-start:not([hidden])")
    # the viser view of this session: this headless Chromium draws WebGL in software, which would take the
    # page's own thread (the iframe is the same site), so the page offers the view in its own tab
    viewer_up = service.api().get("/dashboard/config").json()["viewer"]["running"]
    if viewer_up:
        tab = page.wait_for_selector("#viewer .viewer-separate a.viewer-tab")
        assert tab.get_attribute("href").endswith(f":{service.viewer_port}/?session={sid}")
        assert tab.get_attribute("rel") == "noopener" and tab.get_attribute("target") == "_blank"
        assert "software" in page.inner_text("#viewer .viewer-separate")
        assert not page.locator("#viewer iframe").count()
    else:  # the service says it runs without its viewer: the page must say so, and work on
        page.wait_for_selector("#viewer .viewer-missing")
    page.click("#btn-start")
    page.wait_for_selector("#conn-banner:has-text('telemetry connected')")
    wait_js(page, "document.querySelector('#kpi-reps').textContent.includes('/ 4')")
    wait_js(page, "document.querySelector('#live-table td.ang').textContent !== '–'")
    first = cell_numbers(page)
    time.sleep(1.5)
    second = cell_numbers(page)
    assert first != second, (first, second)
    knee_angle = float(page.inner_text("#live-table tr[data-j='1'] td.ang"))
    assert -5 < knee_angle < 65
    page.click("#btn-pause")
    page.wait_for_selector("#state-badge .badge.paused")
    page.wait_for_selector("#stop-slot button:has-text('(paused)')")
    page.click("#btn-resume")
    page.wait_for_selector("#state-badge .badge.running")
    # the stop bar's label follows at once (it said "(paused)" until its next beat, up to a second later)
    assert "(paused)" not in page.inner_text("#stop-slot"), page.inner_text("#stop-slot")
    time.sleep(0.8)
    # the exercise clock the page shows from the telemetry (m:ss.s) is past 1 s
    wait_js(
        page,
        "(() => { const m = /^(\\d+):(\\d+(?:\\.\\d+)?)$/.exec("
        "document.querySelector('#kpi-elapsed').textContent.trim()); "
        "return !!m && 60 * m[1] + +m[2] > 1; })()",
    )
    page.evaluate("window.scrollTo(0, 0)")
    shot(page, artifacts, "05-live", full_page=False)
    # the stop button is on screen at the top of the page (fixed bar) and after scrolling down
    box = page.locator("#estop").bounding_box()
    assert box and box["y"] + box["height"] <= 800 and box["height"] >= 50
    page.evaluate("window.scrollTo(0, document.body.scrollHeight)")
    box = page.locator("#estop").bounding_box()
    assert box and 0 <= box["y"] and box["y"] + box["height"] <= 800
    page.click("#estop")
    page.wait_for_selector("#estop-banner:not([hidden]):has-text('EMERGENCY STOP LATCHED')")
    page.wait_for_selector("#state-badge .badge.aborted")
    page.wait_for_selector("#events li.safety:has-text('emergency')", timeout=10000)
    page.wait_for_selector("#btn-reset:not([hidden])")
    page.evaluate("window.scrollTo(0, 0)")
    shot(page, artifacts, "06-live-estop", full_page=False)

    api = service.api()
    s = api.get(f"/sessions/{sid}").json()
    assert s["state"] == "aborted" and s["estop_latched"] is True

    # ---- the log: summary, events, plots drawn, CSV export with every sample
    page.click("#btn-log")
    page.wait_for_url(f"**/log.html?session={sid}")
    wait_ready(page)
    page.wait_for_selector("#summary:has-text('ROM achieved')")
    page.wait_for_selector("#events tbody tr:has-text('emergency stop')")  # the cause's label, not its code
    for sel in ("#plot-angles canvas", "#plot-error canvas", "#plot-torque canvas"):
        drawn = page.evaluate(COUNT_COLOURED, [sel, SERIES_RGB])
        assert drawn and drawn[0]["w"] > 200 and drawn[0]["coloured"] > 100, (sel, drawn)
    shot(page, artifacts, "07-log")
    total = api.get(f"/sessions/{sid}/samples", params={"limit": 1}).json()["total"]
    assert total > 1000
    with page.expect_download() as dl:
        page.click("#export-csv")
    rows = list(csv.reader(io.StringIO(Path(dl.value.path()).read_text())))
    assert rows[0][:2] == ["t", "q_hip"] and "knee_flexion_deg" in rows[0]
    assert len(rows) - 1 == total
    assert float(rows[-1][0]) > 1.0
    with page.expect_download() as dl:
        page.click("#export-json")
    assert '"samples"' in Path(dl.value.path()).read_text()[:100000] or Path(dl.value.path()).stat().st_size > 1000
    # the printable report hides the navigation and buttons
    page.emulate_media(media="print")
    assert not page.locator("header.top").is_visible()
    assert not page.locator("#export-csv").is_visible()
    assert page.locator("#plot-angles canvas").is_visible()
    shot(page, artifacts, "07-log-print")
    page.pdf(path=str(artifacts / "07-log-report.pdf"), format="A4")
    page.emulate_media(media="screen")

    # ---- history: filter by patient and date
    page.click("header.top nav a:has-text('History')")
    page.wait_for_selector("#sessions-table tbody tr")
    page.select_option("#f-patient", str(pid))
    today = time.strftime("%Y-%m-%d")
    page.fill("#f-from", today)
    page.fill("#f-to", today)
    page.click("#filter button[type=submit]")
    # the unfiltered list already holds E2E-001's row: wait for the filtered answer, not for that row
    wait_js(page, "document.querySelectorAll('#sessions-table tbody tr').length === 1")
    assert "E2E-001" in page.locator("#sessions-table tbody tr").inner_text()
    shot(page, artifacts, "08-history")
    page.fill("#f-from", "2001-01-01")
    page.fill("#f-to", "2001-01-02")
    page.click("#filter button[type=submit]")
    page.wait_for_selector("#sessions-table tbody tr:has-text('No sessions match')")

    # ---- comparison: the three controllers' metrics and plots
    page.click("header.top nav a:has-text('Compare')")
    page.wait_for_selector("#cmp-form")
    page.select_option("#c-patient", str(pid))
    page.select_option("#c-type", "hip_rom")
    page.fill("#c-max", "30")
    page.fill("#c-duration", "8")
    page.click("#run")
    page.wait_for_selector("#results:not([hidden])", timeout=60000)
    for c in ("cgpd", "idpd", "fuzzy"):
        txt = page.inner_text(f"#metrics td[data-ctrl={c}][data-metric=ise]")
        assert re.match(r"^-?[0-9.]+(e[-+]?\d+)?$", txt), (c, txt)
        assert page.inner_text(f"#metrics td[data-ctrl={c}][data-metric=rms_torque_nm]") not in ("", "–")
    assert page.locator("#metrics thead th").all_inner_texts()[1:] == ["CGPD", "IDPD", "Adaptive fuzzy"]
    drawn = page.evaluate(COUNT_COLOURED, ["#cp-angle canvas", SERIES_RGB])
    assert drawn and drawn[0]["coloured"] > 100, drawn
    page.check("input[name=joint][value='1']")
    page.wait_for_selector("#metrics caption:has-text('Knee flexion')")
    page.check("input[name=joint][value='0']")
    # the live comparison demo is embedded (viser's comparison view)
    if viewer_up:  # (offered in its own tab here, as on the live page)
        demo = page.wait_for_selector("#demo .viewer-separate a.viewer-tab")
        assert demo.get_attribute("href").endswith(f":{service.viewer_port}/?view=comparison")
    page.evaluate("window.scrollTo(0, 0)")
    shot(page, artifacts, "09-compare")
    # a rejected comparison shows the field message
    page.fill("#c-max", "200")
    page.click("#run")
    page.wait_for_selector("[data-err-for=range-max]:has-text('above')")
    # the stored prescription of this patient can be compared as it is (knee ROM 5-60)
    page.select_option("#c-rx", index=1)
    assert page.locator("#c-max").is_disabled()
    # the fields it fixes show its own numbers, not the ones typed for "define here" (200 was left there)
    assert page.input_value("#c-type") == "knee_rom" and page.input_value("#c-max") == "60", page.input_value("#c-max")
    page.click("#run")
    try:  # (a loaded 2-core CI machine once took over 60 s here; the page's status line says what it saw)
        page.wait_for_selector("#metrics caption:has-text('Knee flexion')", timeout=120000)
    except Exception as exc:
        raise AssertionError(
            f"stored comparison: {page.inner_text('#run-status')!r}, caption "
            f"{page.locator('#metrics caption').all_inner_texts()}"
        ) from exc

    assert not real_errors(errors), errors
    ctx.close()


def test_keyboard_estop_with_dropped_connection(service: Service, browser: Any, artifacts: Path) -> None:
    """The telemetry socket is cut: the page says so; Escape still stops the session over HTTP."""
    api = service.api()
    sid, rx_id = hip_session(service, "E2E-KEY")
    ctx, page, errors = signed_in(browser, service)
    sockets: list[Any] = []
    allow = {"on": True}

    def route_ws(ws: Any) -> None:
        if not allow["on"]:
            ws.close(code=1011, reason="test: connection refused")
            return
        server = ws.connect_to_server()
        sockets.append((ws, server))

    page.route_web_socket(re.compile(r".*/telemetry.*"), route_ws)
    page.goto(f"{service.base}/static/live.html?session={sid}")
    page.wait_for_selector("#conn-banner:has-text('telemetry connected')")
    wait_js(page, "document.querySelector('#live-table td.ang').textContent !== '–'")
    # drop the connection and refuse reconnection
    allow["on"] = False
    for ws, _ in sockets:
        ws.close(code=1011, reason="test: network drop")
    page.wait_for_selector("#conn-banner.bad:has-text('CONNECTION LOST')")
    page.wait_for_selector("#now-panel.stale")
    shot(page, artifacts, "10-live-connection-lost", full_page=False)
    # if the stop request itself cannot get through, the page says so loudly and stays armed
    page.route("**/emergency-stop", lambda route: route.abort())
    page.keyboard.press("Escape")
    page.wait_for_selector("#action-error.bad:has-text('EMERGENCY STOP COULD NOT BE SENT')")
    assert api.get(f"/sessions/{sid}").json()["state"] == "running"
    page.unroute("**/emergency-stop")
    # the emergency stop works from the keyboard, with focus anywhere
    page.focus("#btn-log")
    page.keyboard.press("Escape")
    page.wait_for_selector("#estop-banner:not([hidden])")
    assert api.get(f"/sessions/{sid}").json()["state"] == "aborted"
    # while it is latched, no new session of this patient starts; the page links to the latched one
    sid2 = api.post("/sessions", json={"prescription_id": rx_id}).json()["id"]
    page.goto(f"{service.base}/static/live.html?session={sid2}")
    page.click("#btn-start")
    page.wait_for_selector("#action-error:not([hidden]):has-text('latched')")
    page.click(f"#action-error a:has-text('Open session {sid}')")
    page.wait_for_url(f"**/live.html?session={sid}")
    page.wait_for_selector("#estop-banner:not([hidden])")
    # the reset button clears the latch (the session stays aborted)
    page.click("#btn-reset")
    page.wait_for_selector("#estop-banner", state="hidden")
    s = api.get(f"/sessions/{sid}").json()
    assert s["state"] == "aborted" and s["estop_latched"] is False
    assert not real_errors(errors), errors
    ctx.close()


def test_space_key_stops_and_tablet_layout(service: Service, browser: Any, artifacts: Path) -> None:
    """At 1024x768 every page fits its width and the stop button is on screen; Space presses a focused button,
    Esc stops the session."""
    api = service.api()
    p = api.post("/patients", json={"code": "E2E-TAB", "leg_side": "left", "body_mass_kg": 80, "height_m": 1.8}).json()
    rx = api.post(
        "/prescriptions",
        json={
            "patient_id": p["id"],
            "exercise_type": "ankle_rom",
            "ankle_dorsiflexion_min_deg": -15,
            "ankle_dorsiflexion_max_deg": 10,
            "period_s": 6,
            "repetitions": 5,
        },
    ).json()
    sid = api.post("/sessions", json={"prescription_id": rx["id"]}).json()["id"]
    ctx = new_context(browser, 1024, 768, viewer=False)
    page = ctx.new_page()
    errors = watch_errors(page)
    login(page, service)
    for name, path in [
        ("patients", "patients.html"),
        ("exercise", f"exercise.html?patient={p['id']}"),
        ("history", "history.html"),
        ("compare", "compare.html"),
        ("live", f"live.html?session={sid}"),
    ]:
        page.goto(f"{service.base}/static/{path}")
        page.wait_for_load_state("networkidle")
        overflow = page.evaluate("document.documentElement.scrollWidth - document.documentElement.clientWidth")
        assert overflow <= 1, (name, overflow)
        shot(page, artifacts, f"11-tablet-{name}")
    box = page.locator("#estop").bounding_box()
    assert box and box["y"] + box["height"] <= 768
    page.click("#btn-start")
    page.wait_for_selector("#conn-banner:has-text('telemetry connected')")
    # keyboard reachable: Tab reaches the emergency stop button
    for _ in range(60):
        page.keyboard.press("Tab")
        if page.evaluate("document.activeElement && document.activeElement.id") == "estop":
            break
    else:
        pytest.fail("Tab never reached the emergency stop")
    page.focus("#btn-pause")
    page.keyboard.press("Space")  # Space on a focused button presses it (issue 18): a pause, not a stop
    page.wait_for_selector("#btn-resume:visible")
    assert api.get(f"/sessions/{sid}").json()["state"] == "paused"
    page.keyboard.press("Escape")  # Esc is the stop key wherever the focus is
    page.wait_for_selector("#estop-banner:not([hidden])")
    assert api.get(f"/sessions/{sid}").json()["state"] == "aborted"
    shot(page, artifacts, "12-tablet-live-estop", full_page=False)
    # log out
    page.click("#logout")
    page.wait_for_url("**/login.html?bye=1")
    page.goto(f"{service.base}/static/patients.html")
    page.wait_for_url("**/login.html?next=*")
    assert not real_errors(errors), errors
    ctx.close()


def test_safety_trip_shown_as_it_happens(service: Service, browser: Any, artifacts: Path) -> None:
    """A torque pulse on the simulated knee trips the supervisor: the page shows the cause at once."""
    api = service.api()
    sid, _ = hip_session(service, "E2E-TRIP")
    ctx, page, errors = signed_in(browser, service)
    page.goto(f"{service.base}/static/live.html?session={sid}")
    page.wait_for_selector("#conn-banner:has-text('telemetry connected')")
    page.click("#disturb-box summary")
    page.select_option("#d-joint", "knee")
    page.fill("#d-mag", "80")
    page.click("#d-apply")
    page.wait_for_selector("#trip-banner:not([hidden]):has-text('SAFETY')")
    page.wait_for_selector("#events li.safety:has-text('knee')")  # the trip in clinical words: the joint, degrees
    page.wait_for_selector("#state-badge .badge.aborted")
    assert not page.locator("#estop-banner").is_visible()  # a supervisor trip, not an operator stop
    page.evaluate("window.scrollTo(0, 0)")
    shot(page, artifacts, "13-live-safety-trip", full_page=False)
    s = api.get(f"/sessions/{sid}").json()
    assert s["state"] == "aborted" and s["estop_latched"] is False
    assert not real_errors(errors), errors
    ctx.close()


def test_population_study_from_the_comparison_page(service: Service, browser: Any, artifacts: Path) -> None:
    """A researcher runs a population study from the comparison page: a bad count is refused next to its
    field; a small study is queued, its progress shown while the background worker runs it, and its table
    (median [5 %, 95 %] per controller and outcome, the share the drive cannot carry) appears when done."""
    ctx = new_context(browser, viewer=False)
    page = ctx.new_page()
    errors = watch_errors(page)
    login(page, service)
    page.goto(service.base + "/static/compare.html")
    page.wait_for_selector("#study-form")
    page.fill("#s-n", "0")
    page.click("#study-run")
    wait_js(page, "() => document.querySelector('[data-err-for=n]').textContent.length > 0")
    assert "1" in page.text_content("[data-err-for=n]")
    page.fill("#s-n", "2")
    page.uncheck("input[name=s-ctrl][value=fuzzy]")
    page.select_option("#s-exercise", "ankle-rom")
    page.click("#study-run")
    page.wait_for_selector("#study-results:not([hidden])", timeout=240000)
    cells = page.eval_on_selector_all(
        "#study-table td[data-outcome=rms_error_deg]", "els => els.map(e => e.textContent)"
    )
    assert len(cells) == 2 and all(re.match(r"^\d+\.\d+ \[\d+\.\d+, \d+\.\d+\]$", c.strip()) for c in cells), cells
    assert "cannot carry" in page.text_content("#study-infeasible")
    assert "done" in page.text_content("#study-status")
    shot(page, artifacts, "10-population-study")
    assert not real_errors(errors), errors
    ctx.close()


def test_live_page_without_a_session_offers_the_picker_and_no_state(
    service: Service, browser: Any, artifacts: Path
) -> None:
    """Opened from the menu, the live page lists sessions to choose from; the session's state label (top right)
    belongs to a chosen session and is not shown bare."""
    ctx, page, errors = signed_in(browser, service)
    page.goto(f"{service.base}/static/live.html")
    page.wait_for_selector("#picker:not([hidden]) #picker-table tbody tr")
    assert page.is_hidden("#state-wrap") and page.is_hidden("#session-view")
    page.screenshot(path=str(artifacts / "live_picker.png"))
    # a chosen session shows its state
    sid, _ = hip_session(service, "E2E-PICK", repetitions=2, start=False)
    page.goto(f"{service.base}/static/live.html?session={sid}")
    page.wait_for_selector("#state-wrap:not([hidden]) #state-badge:has-text('cheduled')")
    assert not [e for e in errors if "no session chosen" not in e], errors
    ctx.close()


#: A GPU's name for WebGL's unmasked renderer (what a clinic's PC reports), set before the page's scripts run.
HARDWARE_WEBGL = """(() => {
  for (const C of [WebGLRenderingContext, WebGL2RenderingContext]) {
    const get = C.prototype.getParameter;
    C.prototype.getParameter = function (p) {
      return p === 0x9246 ? "ANGLE (NVIDIA, NVIDIA GeForce RTX 3060 Direct3D11 vs_5_0 ps_5_0)" : get.call(this, p);
    };
  }
})();"""


def test_the_3d_view_is_embedded_only_where_webgl_has_hardware(service: Service, browser: Any) -> None:
    """The viewer's iframe is the same site, so Chromium runs it on the dashboard's thread: drawn in software
    (this Chromium: SwiftShader) it is offered in its own tab instead; with a GPU's renderer it is embedded."""
    if not service.api().get("/dashboard/config").json()["viewer"]["running"]:
        pytest.skip("the service runs without its viewer")
    for hardware in (False, True):
        ctx = new_context(browser)
        if hardware:
            ctx.add_init_script(HARDWARE_WEBGL)
        page = ctx.new_page()
        errors = watch_errors(page)
        login(page, service)
        page.goto(f"{service.base}/static/compare.html")
        if hardware:
            frame = page.wait_for_selector("#demo iframe.viewer-frame")
            assert frame.get_attribute("src").endswith(f":{service.viewer_port}/?view=comparison")
            assert not page.locator("#demo .viewer-separate").count()
        else:
            tab = page.wait_for_selector("#demo .viewer-separate a.viewer-tab")
            assert tab.get_attribute("rel") == "noopener"
            assert not page.locator("#demo iframe").count()
            # embedding anyway is a person's choice, remembered on this device
            page.click("#demo .viewer-embed")
            page.wait_for_selector("#demo iframe.viewer-frame")
            page.reload()
            page.wait_for_selector("#demo iframe.viewer-frame")
        assert not real_errors(errors), errors
        ctx.close()
