"""``WS /sessions/{id}/telemetry``: a live session's stream for the browser."""

from __future__ import annotations

import asyncio
import math
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from app.api.deps import COOKIE_NAME, AuditDep, LiveDep, SessionmakerDep, SettingsDep
from app.api.security import origin_allowed
from app.api.schemas import SessionOut
from app.live import states
from app.store import crud, leases
from app.store.models import Session as SessionRow

router = APIRouter(tags=["sessions"])


def _bearer_header(websocket: WebSocket) -> str | None:
    auth = websocket.headers.get("authorization", "")
    return auth[7:].strip() or None if auth[:7].lower() == "bearer " else None


@router.websocket("/sessions/{session_id}/telemetry")
async def telemetry(
    websocket: WebSocket,
    session_id: int,
    settings: SettingsDep,
    sessionmaker: SessionmakerDep,
    audit: AuditDep,
    hub: LiveDep,
    token: str | None = None,
    rate_hz: float = 30.0,
) -> None:
    """Live stream of a session for the browser (WebSocket, JSON text messages).

    Authenticate with ``?token=<bearer token>`` or the session cookie. Sends
    ``{"type": "hello", "session": {...}}`` first, then ``state`` messages (at
    most ``rate_hz``, default 30 Hz; the latest state only, never a backlog),
    ``event`` messages (safety trips, notes) and ``status`` messages (state
    changes); closes after the session has ended (code 1000). Refused (no or bad credentials, an unknown
    session, a browser ``Origin`` that is not the dashboard's own nor in ``REHAB_ALLOWED_ORIGINS``, no
    ``Origin`` without a bearer token): accepted, then closed with 1008 and the reason, before any message.
    A bearer token may come as ``?token=`` or an ``Authorization: Bearer`` header.
    """
    bearer = token or _bearer_header(websocket)
    tok = bearer or websocket.cookies.get(COOKIE_NAME)
    # refusals are close frames after the handshake (code 1008, a reason), never an HTTP status a browser
    # script cannot read
    await websocket.accept()
    ok, why = origin_allowed(websocket.headers.get("origin"), websocket.scope, settings.origin_list, bearer is not None)
    if not ok:
        await websocket.close(code=1008, reason=why)
        return
    with sessionmaker() as db:
        user = crud.user_for_token(db, tok) if tok and len(tok) < 512 else None
        if user is None:
            await websocket.close(code=1008, reason="not authenticated")
            return
        try:
            s = crud.get_session(db, session_id)
        except Exception:  # noqa: BLE001 - unknown id
            await websocket.close(code=1008, reason="unknown session")
            return
        audit.read(user, "watch", "session", session_id)
        hello = SessionOut.model_validate(s).model_dump(mode="json")
    sub = hub.bus.subscribe(session_id)
    period = 1.0 / min(max(rate_hz, 1.0), 60.0) if math.isfinite(rate_hz) else 1.0 / 30.0
    gone = asyncio.Event()

    async def reader() -> None:
        try:
            while True:
                msg = await websocket.receive_text()
                if msg == "ping":
                    await websocket.send_json({"type": "pong"})
        except Exception:  # noqa: BLE001 - disconnect or garbage: stop streaming
            gone.set()

    task = asyncio.create_task(reader())
    try:
        await websocket.send_json({"type": "hello", "session": hello})
        last_sent = None
        last_db_check = 0.0
        ended = False
        while not gone.is_set():
            for ev in sub.events():
                await websocket.send_json(ev)
                if ev.get("type") == "status" and ev.get("state") == "ended":
                    ended = True
            st = sub.latest(session_id)
            if st is not None and st is not last_sent:
                await websocket.send_json(st)
                last_sent = st
            now = time.monotonic()
            if ended or now - last_db_check > 0.5:
                # over when its state is final and no runner holds it any more (the runner may live elsewhere)
                last_db_check = now
                with sessionmaker() as db:
                    cur = db.get(SessionRow, session_id)
                    state_now = cur.state if cur else None
                    driving = cur is not None and leases.drive_may_be_on(cur)
                if state_now in states.FINAL and not driving:
                    if not ended:
                        await asyncio.sleep(0.2)  # let the runner's last messages arrive
                    for ev in sub.events():
                        await websocket.send_json(ev)
                    await websocket.send_json(
                        {"type": "status", "session_id": session_id, "state": state_now, "final": True}
                    )
                    await websocket.close(code=1000)
                    return
            await asyncio.sleep(period)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        task.cancel()
        sub.close()
