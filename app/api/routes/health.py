"""``GET /api/v1/health`` - no authentication."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from app.api.deps import AuditDep, LiveIfStartedDep, SessionmakerDep, StoreGuardDep
from app.live.station import FAILED

router = APIRouter(tags=["health"])


@router.get("/health", response_model=None)
def health(
    hub: LiveIfStartedDep, guard: StoreGuardDep, sessionmaker: SessionmakerDep, audit: AuditDep
) -> dict | JSONResponse:
    """200 once the service is ready (store migrated, this process registered) and its store works: the
    SQLite file is the one opened at start, and this process's heartbeat row is written and read back. 503
    with the reason otherwise (``store``); ``audit`` says when read audit entries wait for the store.

    A process with a station (or an API worker of one) also reports its runner processes (``runners``:
    ``state`` ``preparing``, ``ready`` or ``failed``, ``for_s``, and ``message``: why a start is refused
    now). While they are being prepared (seconds; minutes after a fresh install, when the kernels are
    compiled) the answer is 200: the API works and an emergency stop acts, but a start is refused with 503
    until they are ready. Runners that could not be prepared make it 503 (``status``: ``runners failed``):
    restart the service."""
    if hub is None:
        return {"status": "starting", "live_sessions": 0}
    body = {
        "status": "ok",
        "live_sessions": hub.live_count(),
        "process": hub.name,
        "roles": list(hub.roles),
        "station": hub.local_station,
    }
    problem = guard.probe(sessionmaker, hub.housekeeper.process_name, hub.housekeeper.pid)
    if hub.station is not None or (hub.home_station is not None and problem is None):
        with sessionmaker() as db:
            runners = hub.runners(db)
        if runners is not None:
            body["runners"] = runners
    if audit.failing_since is not None:
        body["audit"] = f"{audit.pending()} read audit entries wait for the store ({audit.last_error})"
    if problem is not None:
        return JSONResponse({**body, "status": "store failing", "store": problem}, status_code=503)
    if body.get("runners", {}).get("state") == FAILED:
        return JSONResponse({**body, "status": "runners failed"}, status_code=503)
    return body
