"""The live telemetry WebSocket (a real websockets client against the real server) and the state bus."""

from __future__ import annotations

import asyncio
import json
import threading
import time

import pytest
import websockets

from app.live.bus import StateBus
from app.live.messages import problems
from tests.support.service import Server, new_session, wait_ended


async def _collect(url: str, seconds: float, on_open=None) -> tuple[list[dict], int | None]:
    msgs: list[dict] = []
    code = None
    async with websockets.connect(url) as ws:
        if on_open:
            await on_open(ws)
        end = time.monotonic() + seconds
        try:
            while time.monotonic() < end:
                try:
                    raw = await asyncio.wait_for(ws.recv(), timeout=max(0.01, end - time.monotonic()))
                except asyncio.TimeoutError:
                    break
                msgs.append(json.loads(raw))
        except websockets.exceptions.ConnectionClosed as exc:
            code = exc.rcvd.code if exc.rcvd else None
    return msgs, code


@pytest.mark.parametrize(
    "mode", [{}, {"mode": "assist_as_needed", "patient_strength_pct": 50.0}], ids=["passive", "assist_as_needed"]
)
def test_stream_of_a_live_session(srv: Server, mode: dict) -> None:
    c = srv.client
    sid = new_session(c, period_s=2.0, repetitions=1, **mode)["id"]
    url = srv.base.replace("http", "ws") + f"/api/v1/sessions/{sid}/telemetry?token={srv.token}"

    async def main() -> tuple[list[dict], int | None]:
        async def go(ws) -> None:
            first = json.loads(await ws.recv())
            assert first["type"] == "hello" and first["session"]["state"] == "scheduled"
            await asyncio.to_thread(c.post, f"/api/v1/sessions/{sid}/start")

        return await _collect(url, 10.0, go)

    msgs, code = asyncio.run(main())
    # everything the runner published, as it reached the socket, is a message of the bus's one schema
    bus = [m for m in msgs if m["type"] not in ("hello", "pong")]
    assert {m["type"] for m in bus} >= {"state", "status"}
    # a therapy mode's states carry the interaction once it is measured (the first, before the loop's first
    # step, has none), the passive mode's never
    carry = ["interaction_nm" in m for m in bus if m["type"] == "state"]
    assert (any(carry) and all(carry[carry.index(True) :])) if mode else not any(carry), carry
    assert not [p for m in bus for p in problems(m)], [p for m in bus for p in problems(m)][:5]
    states = [m for m in msgs if m["type"] == "state"]
    assert len(states) > 30  # about 2 s of exercise + 1 s settle at up to 30 Hz
    ts = [m["t"] for m in states]
    assert all(b >= a for a, b in zip(ts, ts[1:])) and ts[-1] > 2.5
    m = states[len(states) // 2]
    for key in ("q", "q_ref", "tau", "error", "clinical_deg", "clinical_ref_deg"):
        assert len(m[key]) == 3
    assert max(s["clinical_ref_deg"][0] for s in states) > 35
    # the rate is bounded (latest state only, no backlog)
    wall = [m["wall"] for m in states]
    assert len(states) / (wall[-1] - wall[0]) < 45
    finals = [m for m in msgs if m["type"] == "status" and m.get("final")]
    assert finals and finals[-1]["state"] == "completed"
    assert code == 1000


def test_stream_shows_safety_events(srv: Server) -> None:
    c = srv.client
    sid = new_session(c, period_s=4.0, repetitions=2)["id"]
    c.post(f"/api/v1/sessions/{sid}/start")
    url = srv.base.replace("http", "ws") + f"/api/v1/sessions/{sid}/telemetry?token={srv.token}"

    async def main() -> tuple[list[dict], int | None]:
        async def go(ws) -> None:
            await asyncio.sleep(0.5)
            await asyncio.to_thread(c.post, f"/api/v1/sessions/{sid}/emergency-stop")

        return await _collect(url, 5.0, go)

    msgs, code = asyncio.run(main())
    evs = [m for m in msgs if m["type"] == "event" and m["kind"] == "safety"]
    assert evs and evs[0]["cause"] == "emergency_stop"
    assert [m for m in msgs if m["type"] == "status" and m.get("final") and m["state"] == "aborted"]
    wait_ended(srv, sid)


def test_bus_never_blocks_and_late_joiners_see_the_present() -> None:
    bus = StateBus()
    stuck = bus.subscribe(None)  # never reads
    for i in range(20000):
        bus.publish({"type": "event", "session_id": 1, "i": i})
    t0 = time.perf_counter()
    for i in range(10000):
        bus.publish({"type": "state", "session_id": 1, "t": i * 0.001})
    per_call = (time.perf_counter() - t0) / 10000
    assert per_call < 1e-4  # fan-out costs microseconds, whatever the subscriber does
    assert stuck.dropped > 0 and len(stuck.events()) == 1000  # bounded queue: old events dropped
    assert stuck.latest(1)["t"] == 9.999  # only the latest state is kept
    late = bus.subscribe(1)
    assert late.latest()["t"] == 9.999
    # wait() wakes up on publish
    seen = late.wait(0.0)
    th = threading.Timer(0.05, lambda: bus.publish({"type": "state", "session_id": 1, "t": 42.0}))
    th.start()
    late.wait(2.0, seen)
    assert late.latest()["t"] == 42.0
    late.close()
    assert bus.subscriber_count == 1


def test_stream_bad_parameters(srv: Server) -> None:
    ws_base = srv.base.replace("http", "ws") + "/api/v1/sessions"

    async def first(url: str) -> tuple[str | None, int | None]:
        try:
            async with websockets.connect(url) as ws:
                return await asyncio.wait_for(ws.recv(), 5), None
        except websockets.exceptions.ConnectionClosed as exc:
            return None, exc.rcvd.code if exc.rcvd else None
        except websockets.exceptions.InvalidStatus as exc:
            return None, exc.response.status_code

    for sid in ("424242", "99999999999999999999999999", "abc", "-1"):
        msg, code = asyncio.run(first(f"{ws_base}/{sid}/telemetry?token={srv.token}"))
        assert msg is None, (sid, msg, code)  # refused or closed before any message, never a crash
    sid = new_session(srv.client)["id"]
    msg, _ = asyncio.run(first(f"{ws_base}/{sid}/telemetry?token={srv.token}&rate_hz=nan"))
    assert msg is not None and json.loads(msg)["type"] == "hello"
    assert srv.client.get("/api/v1/health").status_code == 200


def test_tokens_never_reach_the_logs() -> None:
    import logging

    from app.logs import RedactTokens, uvicorn_log_config

    rec = logging.LogRecord(
        "uvicorn.access",
        logging.INFO,
        __file__,
        1,
        '%s - "%s %s HTTP/%s" %d',
        ("127.0.0.1:1", "GET", "/api/v1/sessions/1/telemetry?token=abc.DEF-123&rate_hz=5", "1.1", 200),
        None,
    )
    assert RedactTokens().filter(rec)
    assert "abc.DEF-123" not in rec.getMessage() and "token=***&rate_hz=5" in rec.getMessage()
    cfg = uvicorn_log_config()
    assert all("redact_tokens" in h["filters"] for h in cfg["handlers"].values())
