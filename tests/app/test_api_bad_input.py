"""Hostile input: malformed JSON, wrong types, huge numbers, NaN/inf, oversized bodies, unknown ids -> 4xx, never 500,
and nothing changes."""

from __future__ import annotations

import re

import pytest

from tests.support.service import Server, new_patient

GARBAGE = [
    b"{",
    b"not json",
    b"[]",
    b"null",
    b"42",
    b'"str"',
    b'{"code": }',
    b"\xff\xfe\x00garbage",
    b'{"a": NaN}',
    b'{"a": Infinity}',
    b'{"a": 1e400}',
    b"[" * 5000 + b"]" * 5000,
]


def _count(srv: Server) -> tuple[int, int, int]:
    c = srv.client
    return (
        c.get("/api/v1/patients").json()["total"],
        c.get("/api/v1/prescriptions").json()["total"],
        c.get("/api/v1/sessions").json()["total"],
    )


def test_garbage_bodies_on_every_route(srv: Server) -> None:
    new_patient(srv.client, "BAD-1")
    before = _count(srv)
    spec = srv.client.get("/openapi.json").json()
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            if method not in ("post", "patch", "put") or path.endswith("/logout"):
                continue
            url = re.sub(r"\{[^}]+\}", "1", path)
            for body in GARBAGE:
                r = srv.client.request(method.upper(), url, content=body, headers={"Content-Type": "application/json"})
                msg = f"{method} {url} {body[:20]!r} -> {r.status_code} {r.text[:200]}"
                if "requestBody" in op:
                    assert 400 <= r.status_code < 500, msg
                else:
                    assert r.status_code < 500, msg
    assert _count(srv) == before


@pytest.mark.parametrize(
    "field,value",
    [
        ("body_mass_kg", "heavy"),
        ("body_mass_kg", 1e308),
        ("body_mass_kg", -1),
        ("body_mass_kg", None),
        ("height_m", 1e30),
        ("height_m", [1.7]),
        ("leg_side", "middle"),
        ("leg_side", 3),
        ("code", ""),
        ("code", "x" * 1000),
        ("code", "bad code!"),
        ("hip_flexion_max_deg", 1e9),
        ("unknown_field", 1),
        ("knee_flexion_min_deg", {"a": 1}),
    ],
)
def test_patient_bad_fields(srv: Server, field: str, value: object) -> None:
    body = {"code": "OK-CODE", "leg_side": "right", "body_mass_kg": 70, "height_m": 1.7, field: value}
    if value is None:
        body.pop(field)
    r = srv.client.post("/api/v1/patients", json=body)
    assert r.status_code == 422, r.text
    assert any(field in map(str, e["loc"]) for e in r.json()["detail"]), r.json()
    assert srv.client.get("/api/v1/patients", params={"q": "OK-CODE"}).json()["total"] == 0


def test_nan_and_infinity_literals_rejected(srv: Server) -> None:
    for lit in (b"NaN", b"Infinity", b"-Infinity", b"1e999"):
        body = b'{"code": "NAN-1", "leg_side": "right", "body_mass_kg": ' + lit + b', "height_m": 1.7}'
        r = srv.client.post("/api/v1/patients", content=body, headers={"Content-Type": "application/json"})
        assert r.status_code == 422, (lit, r.text)
    p = new_patient(srv.client)
    body = (
        b'{"patient_id": %d, "exercise_type": "hip_rom", "hip_flexion_min_deg": 0, "hip_flexion_max_deg": NaN,'
        b' "period_s": 5, "repetitions": 1}' % p["id"]
    )
    r = srv.client.post("/api/v1/prescriptions", content=body, headers={"Content-Type": "application/json"})
    assert r.status_code == 422
    body = (
        b'{"patient_id": %d, "exercise_type": "hip_rom", "hip_flexion_min_deg": 0, "hip_flexion_max_deg": 40,'
        b' "period_s": 5, "repetitions": 1, "gains": {"Kp": 1e400}}' % p["id"]
    )
    r = srv.client.post("/api/v1/prescriptions", content=body, headers={"Content-Type": "application/json"})
    assert r.status_code == 422
    assert srv.client.get("/api/v1/prescriptions", params={"patient_id": p["id"]}).json()["total"] == 0


def test_oversized_body(srv: Server) -> None:
    before = _count(srv)
    big = b'{"code": "BIG", "notes": "' + b"x" * (2 << 20) + b'"}'
    r = srv.client.post("/api/v1/patients", content=big, headers={"Content-Type": "application/json"})
    assert r.status_code == 413
    # streamed without Content-Length

    def gen():
        for _ in range(40):
            yield b"x" * 65536

    r = srv.client.post("/api/v1/patients", content=gen(), headers={"Content-Type": "application/json"})
    assert r.status_code == 413
    assert _count(srv) == before


def test_unknown_ids_and_bad_queries(srv: Server) -> None:
    c = srv.client
    for url in (
        "/api/v1/patients/424242",
        "/api/v1/prescriptions/424242",
        "/api/v1/sessions/424242",
        "/api/v1/sessions/424242/summary",
        "/api/v1/sessions/424242/events",
        "/api/v1/sessions/424242/samples",
        "/api/v1/sessions/424242/export.csv",
        "/api/v1/comparisons/424242",
    ):
        assert c.get(url).status_code == 404, url
    for action in ("start", "pause", "resume", "stop", "emergency-stop", "reset"):
        assert c.post(f"/api/v1/sessions/424242/{action}").status_code == 404
    for url in (
        "/api/v1/patients/0",
        "/api/v1/patients/-1",
        "/api/v1/patients/abc",
        "/api/v1/patients/1e3",
        "/api/v1/patients/99999999999999999999999",
        "/api/v1/patients?limit=0",
        "/api/v1/patients?limit=100000",
        "/api/v1/patients?offset=-1",
        "/api/v1/sessions?date_from=yesterday",
        "/api/v1/sessions?state=flying",
        "/api/v1/sessions/1/samples?decimate=0",
        "/api/v1/sessions/1/samples?t_from=nan",
        "/api/v1/sessions/1/samples?limit=10000000",
    ):
        r = c.get(url)
        assert r.status_code in (404, 422), (url, r.status_code, r.text)
    assert c.post("/api/v1/sessions", json={"prescription_id": 424242}).status_code == 404
    assert c.post("/api/v1/sessions", json={"prescription_id": "x"}).status_code == 422
