"""Hostile input against the API (issue 12): the telemetry socket's Origin rule and its refusals (items 1, 8),
the security headers of every page and answer (item 6), datetime parameters at the calendar's edges
(item 3)."""

from __future__ import annotations

import asyncio
import json
import re
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import pytest
import websockets
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from app.api.schemas import DATETIME_MAX, DATETIME_MIN
from tests.support.service import Server, new_session

STATIC = Path(__file__).resolve().parents[2] / "static"


# ---------------------------------------------------------------------------------------------- telemetry
async def _first(url: str, **headers: str) -> tuple[str | None, int | None, str]:
    """The first message of a telemetry socket, or the close code and reason (the handshake must succeed:
    a refusal is a close frame, never an HTTP status)."""
    try:
        async with websockets.connect(url, additional_headers=headers or None) as ws:
            return await asyncio.wait_for(ws.recv(), 10), None, ""
    except websockets.exceptions.ConnectionClosed as exc:
        return None, exc.rcvd.code if exc.rcvd else None, exc.rcvd.reason if exc.rcvd else ""


def _ws(srv: Server, sid: int, query: str = "") -> str:
    return f"{srv.base.replace('http', 'ws')}/api/v1/sessions/{sid}/telemetry{query}"


def _hello(msg: str | None) -> bool:
    return msg is not None and json.loads(msg)["type"] == "hello"


def test_telemetry_origin_rule(srv: Server) -> None:
    sid = new_session(srv.client)["id"]
    cookie = f"rehab_session={srv.token}"
    own = srv.base  # http://127.0.0.1:<port>, the dashboard's origin
    # the dashboard's own page with its cookie
    msg, code, _ = asyncio.run(_first(_ws(srv, sid), Origin=own, Cookie=cookie))
    assert _hello(msg), code
    # another site's page (the viewer's XSS of the issue ran on the viewer's port): refused, even with a token
    for evil in ("http://127.0.0.1:8080", "http://evil.example", "null"):
        msg, code, reason = asyncio.run(_first(_ws(srv, sid), Origin=evil, Cookie=cookie))
        assert msg is None and code == 1008 and "origin" in reason, (evil, code, reason)
        msg, code, _ = asyncio.run(_first(_ws(srv, sid, f"?token={srv.token}"), Origin=evil))
        assert msg is None and code == 1008
    # a client without Origin (not a browser) must bring a bearer token: the cookie alone is refused
    msg, code, reason = asyncio.run(_first(_ws(srv, sid), Cookie=cookie))
    assert msg is None and code == 1008 and "bearer" in reason
    assert _hello(asyncio.run(_first(_ws(srv, sid, f"?token={srv.token}")))[0])
    assert _hello(asyncio.run(_first(_ws(srv, sid), Authorization=f"Bearer {srv.token}"))[0])
    # bad credentials and unknown sessions: accepted, then 1008 with the reason (what live.js shows)
    msg, code, reason = asyncio.run(_first(_ws(srv, sid, "?token=wrong")))
    assert (msg, code, reason) == (None, 1008, "not authenticated")
    msg, code, reason = asyncio.run(_first(_ws(srv, 424242, f"?token={srv.token}")))
    assert (msg, code, reason) == (None, 1008, "unknown session")


def test_allowed_origins_setting(make_server) -> None:
    srv = make_server(allowed_origins="https://clinic.example, http://10.0.0.5:8000/")
    sid = new_session(srv.client)["id"]
    cookie = f"rehab_session={srv.token}"
    for origin in ("https://clinic.example", "http://10.0.0.5:8000"):
        assert _hello(asyncio.run(_first(_ws(srv, sid), Origin=origin, Cookie=cookie))[0]), origin
    assert asyncio.run(_first(_ws(srv, sid), Origin="https://other.example", Cookie=cookie))[1] == 1008


# ---------------------------------------------------------------------------------------------- headers
def _csp(h: Any) -> dict[str, str]:
    return {
        d.split(" ", 1)[0]: d.split(" ", 1)[1] if " " in d else ""
        for d in (x.strip() for x in h["content-security-policy"].split(";"))
    }


def test_security_headers_on_every_page_and_answer(srv: Server) -> None:
    anon = srv.anon()
    pages = sorted(p.name for p in STATIC.glob("*.html"))
    assert "live.html" in pages
    answers = [anon.get(f"/static/{p}") for p in pages] + [
        anon.get("/static/js/api.js"),
        anon.get("/api/v1/health"),
        anon.get("/api/v1/sessions"),
        anon.get("/api/v1/nothing-here"),
        srv.client.get("/api/v1/sessions"),
        srv.client.post("/api/v1/patients", json={"code": "<x>"}),
        anon.get("/"),
    ]
    for r in answers:
        where = f"{r.request.method} {r.request.url.path} -> {r.status_code}"
        assert r.headers.get("x-content-type-options") == "nosniff", where
        assert r.headers.get("referrer-policy") == "same-origin", where
        csp = _csp(r.headers)
        assert csp["script-src"] == "'self'", where  # no 'unsafe-inline', no eval, no other host
        assert csp["frame-ancestors"] == "'self'" and csp["object-src"] == "'none'", where
    csp = _csp(anon.get("/static/live.html").headers)
    # the service runs without a viewer here: nothing may be framed; with one, its origin (below)
    assert csp["frame-src"] == "'none'"


def test_the_viewer_origin_is_the_only_frame(make_server) -> None:
    from tests.support.service import free_port

    port = free_port()
    srv = make_server(viewer=True, viewer_port=port)
    csp = _csp(srv.anon().get("/static/live.html", headers={"Host": "clinic-pc:8000"}).headers)
    assert csp["frame-src"] == f"http://clinic-pc:{port}"
    assert f"http://clinic-pc:{port}" in csp["connect-src"].split()
    # a Host header that is not a host name does not reach the header
    r = srv.anon().get("/static/live.html", headers={"Host": "a'b;script-src *"})
    assert "script-src *" not in r.headers["content-security-policy"]


def test_no_inline_script_in_the_pages() -> None:
    """The CSP forbids inline scripts: every page's scripts are files, and no element has an event handler."""
    for page in STATIC.glob("*.html"):
        html = page.read_text()
        for tag in re.findall(r"<script\b[^>]*>", html, flags=re.I):
            assert "src=" in tag, (page.name, tag)
        assert not re.search(r"<[^>]+\son[a-z]+\s*=", html, flags=re.I), page.name
        assert "javascript:" not in html.lower(), page.name


# ---------------------------------------------------------------------------------------------- datetimes
def _datetime_query_params(srv: Server) -> list[tuple[str, str]]:
    """Every (path, query parameter) of the API that is a datetime, from the service's own OpenAPI."""
    spec = srv.client.get("/openapi.json").json()
    out = []
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            if method != "get" or "{" in path:
                continue
            for p in op.get("parameters", []):
                schemas = [p.get("schema", {})] + p.get("schema", {}).get("anyOf", [])
                if p["in"] == "query" and any(s.get("format") == "date-time" for s in schemas):
                    out.append((path, p["name"]))
    return out


def test_every_datetime_parameter_is_found(srv: Server) -> None:
    assert ("/api/v1/sessions", "date_from") in _datetime_query_params(srv)
    assert ("/api/v1/sessions", "date_to") in _datetime_query_params(srv)


OFFSETS = st.builds(lambda m: timezone(timedelta(minutes=m)), st.integers(-23 * 60 - 59, 23 * 60 + 59))
EDGES = st.one_of(
    st.datetimes(min_value=datetime(1, 1, 1), max_value=datetime(1, 1, 3), timezones=OFFSETS),
    st.datetimes(
        min_value=datetime(9999, 12, 29), max_value=datetime(9999, 12, 31, 23, 59, 59, 999999), timezones=OFFSETS
    ),
    st.datetimes(min_value=datetime(1899, 12, 30), max_value=datetime(1900, 1, 2), timezones=OFFSETS),
    st.datetimes(timezones=OFFSETS),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(d=EDGES)
@example(d=datetime(9999, 12, 31, 23, 59, 59, tzinfo=timezone(timedelta(hours=-14))))
@example(d=datetime(1, 1, 1, 0, 0, 0, tzinfo=timezone(timedelta(hours=14))))
def test_datetime_parameters_at_the_calendars_edges(srv: Server, d: datetime) -> None:
    try:
        utc = d.astimezone(timezone.utc).replace(tzinfo=None)
        in_range = DATETIME_MIN <= utc <= DATETIME_MAX
    except OverflowError:
        in_range = False
    for path, name in _PARAMS:
        r = srv.client.get(path, params={name: d.isoformat()})
        assert r.status_code == (200 if in_range else 422), (path, name, d.isoformat(), r.text)
        if r.status_code == 422:
            err = r.json()["detail"][0]
            assert err["loc"] == ["query", name] and "1900-01-01" in err["msg"] and "9999-12-30" in err["msg"]


_PARAMS = [("/api/v1/sessions", "date_from"), ("/api/v1/sessions", "date_to")]


@pytest.fixture(autouse=True, scope="module")
def _all_datetime_params(srv: Server) -> None:
    """The hypothesis test covers whatever datetime parameters the API has, not a list written here."""
    _PARAMS[:] = _datetime_query_params(srv)
