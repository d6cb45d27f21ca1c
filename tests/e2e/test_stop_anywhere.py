"""The stop from anywhere and supervision in a real browser (issue 18, items 1 and 2).

A real ``rehab serve`` (viewer on, ``REHAB_SUPERVISION_TIMEOUT_S`` = 5 s) and headless Chromium, with real
key events (Playwright's keyboard, not synthetic DOM events):

* while a session is live, every page shows its stop in the header, the third stop of the Tab key;
* every test at both sizes of the clinic's screens, 1280x800 and 1024x768;
* Esc and Space stop the session after a click into the 3D view's iframe (another origin);
* Space on a focused button does what the button does (Pause), never an emergency stop;
* a session started from the dashboard is supervised by that browser: it keeps running while its page is
  open, and pauses, holding the leg, when the page is closed or its network is cut, whatever other
  browsers show it; it never resumes on its own.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.test_clinic import SIZES, patient
from tests.e2e.test_dashboard import real_errors, watch_errors
from tests.support.browser import Service, login, new_context

pytestmark = pytest.mark.e2e
TIMEOUT_S = 5.0  # the service's default REHAB_SUPERVISION_TIMEOUT_S


def _scheduled(api: Any, code: str, repetitions: int = 40) -> int:
    p = patient(api, code)
    rx = api.post(
        "/prescriptions",
        json={
            "patient_id": p["id"],
            "exercise_type": "hip_rom",
            "hip_flexion_min_deg": 0,
            "hip_flexion_max_deg": 30,
            "period_s": 4,
            "repetitions": repetitions,
        },
    )
    rx.raise_for_status()
    r = api.post("/sessions", json={"prescription_id": rx.json()["id"]})
    r.raise_for_status()
    return r.json()["id"]


def _live(api: Any, code: str) -> int:
    """A session started by the API client (unsupervised on the test service)."""
    sid = _scheduled(api, code)
    api.post(f"/sessions/{sid}/start").raise_for_status()
    return sid


def _state(api: Any, sid: int) -> dict:
    return api.get(f"/sessions/{sid}").json()


def _wait(api: Any, sid: int, state: str, timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    s = _state(api, sid)
    while s["state"] != state and time.monotonic() < deadline:
        time.sleep(0.2)
        s = _state(api, sid)
    assert s["state"] == state, s
    return s


def _start_from_page(page: Any, service: Service, sid: int) -> None:
    page.goto(f"{service.base}/static/live.html?session={sid}")
    page.click("#btn-start")
    page.wait_for_selector("#btn-pause:visible")


@pytest.mark.parametrize("size", SIZES)
def test_every_page_shows_the_stop_within_three_tabs(
    service: Service, browser: Any, artifacts: Path, size: tuple[int, int]
) -> None:
    api = service.api()
    code = f"BAR-{size[0]}"
    sid = _live(api, code)
    ctx = new_context(browser, *size, viewer=False)
    page = ctx.new_page()
    errors = watch_errors(page)
    try:
        login(page, service)
        for name in (
            "patients",
            "history",
            "compare",
            "exercise",
            f"live.html?session={sid}",
            f"log.html?session={sid}",
        ):
            page.goto(f"{service.base}/static/{name if '?' in name else name + '.html'}")
            bar = page.wait_for_selector(f"header.top button.stop-bar[data-id='{sid}']")
            assert code in bar.inner_text()
            page.evaluate("document.activeElement && document.activeElement.blur()")
            page.keyboard.press("Tab")
            page.keyboard.press("Tab")
            page.keyboard.press("Tab")
            # the third Tab reaches the bar's first stop (other tests' sessions may be live too, before ours)
            assert page.evaluate("document.activeElement.classList.contains('stop-bar')"), name
        page.screenshot(path=str(artifacts / f"stop-bar-log-{size[0]}.png"))
        # the bar's stop is an emergency stop
        page.focus(f"header.top button.stop-bar[data-id='{sid}']")
        page.keyboard.press("Enter")
        s = _wait(api, sid, "aborted", 10)
        assert s["estop_latched"]
        page.wait_for_selector(f"header.top button.stop-bar[data-id='{sid}']", state="detached", timeout=10000)
    finally:
        ctx.close()
        api.post(f"/sessions/{sid}/reset")
    assert not real_errors(errors), errors


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("key", ["Escape", "Space"])
def test_the_stop_keys_stop_from_inside_the_3d_view(
    service: Service, browser: Any, artifacts: Path, size: tuple[int, int], key: str
) -> None:
    """Esc, and Space (no button has the focus: the iframe never keeps it), after a click into the 3D view."""
    api = service.api()
    sid = _live(api, f"KEY-{key}-{size[0]}")
    ctx = new_context(browser, *size, viewer=True)
    page = ctx.new_page()
    try:
        login(page, service)
        page.goto(f"{service.base}/static/live.html?session={sid}")
        frame = page.wait_for_selector("iframe.viewer-frame")
        page.wait_for_timeout(1500)  # the viewer's page has loaded
        box = frame.bounding_box()
        page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)  # into the 3D view
        page.wait_for_timeout(300)
        # the iframe never keeps the keyboard focus while a session is live
        assert page.evaluate("document.activeElement.tagName") != "IFRAME"
        page.keyboard.press(key)
        s = _wait(api, sid, "aborted", 10)
        assert s["estop_latched"] and f"key {key}" in (s["end_reason"] or ""), s
        page.screenshot(path=str(artifacts / f"stop-{key}-from-viewer-{size[0]}.png"))
    finally:
        ctx.close()
        api.post(f"/sessions/{sid}/reset")


@pytest.mark.parametrize("size", SIZES)
def test_space_on_a_focused_button_presses_the_button(service: Service, browser: Any, size: tuple[int, int]) -> None:
    api = service.api()
    sid = _live(api, f"SPACE-{size[0]}")
    ctx = new_context(browser, *size, viewer=False)
    page = ctx.new_page()
    try:
        login(page, service)
        page.goto(f"{service.base}/static/live.html?session={sid}")
        page.wait_for_selector("#btn-pause:visible")
        page.focus("#btn-pause")
        page.keyboard.press("Space")
        s = _wait(api, sid, "paused", 10)
        assert not s["estop_latched"]
        # Space with no control focused is a stop key
        page.evaluate("document.activeElement.blur()")
        page.keyboard.press("Space")
        s = _wait(api, sid, "aborted", 10)
        assert s["estop_latched"] and "key Space" in (s["end_reason"] or ""), s
    finally:
        ctx.close()
        api.post(f"/sessions/{sid}/reset")


@pytest.mark.timing
@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("how", ["closed", "offline"])
def test_a_session_nobody_supervises_pauses_and_stays_paused(
    service: Service, browser: Any, how: str, size: tuple[int, int]
) -> None:
    api = service.api()
    sid = _scheduled(api, f"SUP-{how}-{size[0]}")
    ctx = new_context(browser, *size, viewer=False)
    page = ctx.new_page()
    other = None
    try:
        login(page, service)
        _start_from_page(page, service, sid)
        assert _state(api, sid)["supervised"]
        other = new_context(browser, *size, viewer=False)  # another therapist's browser shows its stop
        watcher = other.new_page()
        login(watcher, service)
        watcher.wait_for_selector(f"header.top button.stop-bar[data-id='{sid}']")
        time.sleep(TIMEOUT_S + 2.0)  # the open page supervises it
        assert _state(api, sid)["state"] == "running"
        gone = time.monotonic()
        if how == "closed":
            page.close()
        else:
            ctx.set_offline(True)  # the dashboard's network is cut
        s = _wait(api, sid, "paused", TIMEOUT_S + 5.0)
        waited = time.monotonic() - gone
        assert TIMEOUT_S - 1.5 < waited < TIMEOUT_S + 4.0, waited
        ev = [e for e in api.get(f"/sessions/{sid}/events").json()["items"] if e.get("cause") == "supervision_lost"]
        assert ev and "holds the leg" in ev[0]["message"], ev
        live = s["live"] or {}
        assert live.get("mode") == "paused"
        if how == "offline":
            ctx.set_offline(False)  # the page is back: it does not resume it
        time.sleep(3.0)
        assert _state(api, sid)["state"] == "paused"
    finally:
        ctx.close()
        if other is not None:
            other.close()
        api.post(f"/sessions/{sid}/stop")
