"""Hostile text in the 3D view (issue 12, item 1): nothing a request or a message carries reaches viser's
HTML or markdown elements as markup.

viser renders ``add_html`` as HTML and ``add_markdown`` with raw HTML passed through, so a tag that reaches
either runs in the viewer's tab and in the dashboard's iframe. The tests send an HTML payload in every text
field the viewer shows and look at every markdown and HTML element a (headless) browser was sent. Dropdown
options and scene labels are rendered by viser as text nodes, not markup, and are not sinks.
"""

from __future__ import annotations

import time
from typing import Any, Iterator

import pytest

from app.live.bus import StateBus
from app.viewer.server import Viewer
from tests.app.test_viewer_ws import state
from tests.support.service import free_port, new_patient, new_session
from tests.support.viewer_probe import ViserProbe

PAYLOAD = "<img src=x onerror=alert(1)>"
TAGS = ("<img", "<script", "<svg", "<iframe")


def markup_sinks(p: ViserProbe) -> list[str]:
    """Every string a markdown or HTML element was ever given (its creation and every later update)."""
    kinds = {p.gui[u]["type"] for u in p.gui}
    sinks = {u for u in p.gui if "Markdown" in p.gui[u]["type"] or "Html" in p.gui[u]["type"]}
    assert sinks, kinds
    out: list[str] = []
    for _, m in p.messages:
        uuid = m.get("uuid")
        if uuid not in sinks:
            continue
        for field in ("props", "updates"):
            for v in (m.get(field) or {}).values():
                if isinstance(v, str):
                    out.append(v)
    return out


def raw_tags(texts: list[str]) -> list[str]:
    return [t for t in texts if any(tag in t.lower() for tag in TAGS)]


@pytest.fixture
def viewer() -> Iterator[tuple[Viewer, StateBus]]:
    bus = StateBus()
    v = Viewer(host="127.0.0.1", port=0, bus=bus, comparison=False).start()
    yield v, bus
    v.stop()


def test_every_text_field_of_the_messages_is_escaped(viewer: tuple[Viewer, StateBus]) -> None:
    v, bus = viewer
    sid = 31
    info: dict[str, Any] = {
        "patient": {"code": PAYLOAD, "leg_side": PAYLOAD, "body_mass_kg": 70.0, "height_m": 1.7},
        "plant": PAYLOAD,
        "controller": PAYLOAD,
        "exercise_type": PAYLOAD,
    }
    bus.publish({"type": "session", "action": "created", "session_id": sid, **info})
    bus.publish(state(sid, 0.0, [0.3, -0.4, 1.5], info=info))
    with ViserProbe(v.url, url_params={"session": str(sid)}) as p:
        assert p.wait_for(lambda s: any("SESSION" in t.upper() and "alert" in t for t in s.texts()), 15), p.texts()
        bus.publish({"type": "status", "session_id": sid, "state": PAYLOAD})
        bus.publish(
            {
                "type": "event",
                "session_id": sid,
                "kind": "safety",
                "cause": PAYLOAD,
                "message": PAYLOAD,
                "t": 1.0,
                "data": {"clinical_message": PAYLOAD},
            }
        )
        bus.publish(
            state(
                sid,
                1.1,
                [0.3, -0.4, 1.5],
                tripped=True,
                state="stopping",
                info=info,
                interaction_nm=[PAYLOAD, 1.0, 2.0],
                patient_nm=[3.0, PAYLOAD, 1.0],
                patient_capacity_nm=PAYLOAD,
                guidance_pct=PAYLOAD,
                participation_pct=PAYLOAD,
                status={"therapy_mode": PAYLOAD, "guidance_pct": PAYLOAD},
            )
        )
        assert p.wait_for(lambda s: any("SAFETY TRIP" in t for t in s.texts()), 10)
        # a therapy mode's fields (the mode's name, the torques) in the status panel
        assert p.wait_for(lambda s: any("Patient's effort" in t and "&lt;img" in t for t in s.texts()), 10), p.texts()
        time.sleep(0.5)  # the status panel refreshes every 0.2 s
        texts = markup_sinks(p)
    # the payload reached the view (as text) ...
    assert sum("&lt;img" in t for t in texts) >= 3, texts
    # ... and never as a tag
    assert raw_tags(texts) == []


def test_an_emergency_stop_reason_and_notes_through_the_service(make_server) -> None:
    """The attack of the issue, end to end: a stop reason, the patient's notes and the session's note carry
    the payload; the real runner's trip message reaches the viewer as text."""
    port = free_port()
    srv = make_server(viewer=True, viewer_port=port)
    c = srv.client
    pid = new_patient(c, notes=PAYLOAD)["id"]
    sid = new_session(c, patient_id=pid, period_s=2.0, repetitions=20)["id"]
    assert c.put(f"/api/v1/sessions/{sid}/note", json={"therapist": "T", "comments": PAYLOAD}).status_code == 200
    r = c.post(f"/api/v1/sessions/{sid}/start")
    assert r.status_code == 200, r.text
    with ViserProbe(f"http://127.0.0.1:{port}", url_params={"session": str(sid)}) as p:
        assert p.wait_for(lambda s: "/session/leg/hip" in s.scene, 20)
        r = c.post(f"/api/v1/sessions/{sid}/emergency-stop", json={"reason": PAYLOAD})
        assert r.status_code == 200, r.text
        assert p.wait_for(lambda s: any("SAFETY TRIP" in t and "&lt;img" in t for t in s.texts()), 10), p.texts()
        texts = markup_sinks(p)
    assert raw_tags(texts) == []
