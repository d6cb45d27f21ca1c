"""The FastAPI application: ``create_app(settings)``.

The lifespan migrates the store (Alembic), creates the first administrator
on an empty store (printing its random password once), starts this process's
:class:`app.live.hub.LiveHub` (its registration, the lease reaper, which
interrupts sessions whose runner's lease expired, and with the ``all`` role
its station, which runs each live session in a runner process of its own)
and the viewer; on shutdown it stops this station's live sessions (a
controlled stop; they end interrupted) and the viewer.

The lifespan also stores the emergency stops journaled while the store could
not take them (:func:`open_store`). With several API workers (``rehab serve
--workers N``), the ``rehab serve`` process itself migrates, stores those
journaled stops, prints the password and runs the station and the viewer,
all before it starts the workers; each worker is built by
:func:`create_worker_app` and only serves the API (and journals).
"""

from __future__ import annotations

import logging
import math
import sys
import time
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any, AsyncIterator

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, RedirectResponse
from sqlalchemy import Engine
from sqlalchemy.exc import IntegrityError, SQLAlchemyError
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.store import crud
from app.viewer import hook
from app.api.routes import (
    auth,
    clinical,
    comparisons,
    dashboard,
    health,
    patients,
    protocols,
    records,
    sessions,
    stations,
    studies,
    supervision,
    telemetry,
)
from app.store.audit import ReadAudit
from app.store.db import make_engine, make_sessionmaker, migrate
from app.store.guard import EstopJournal, StoreGuard, store_error_text
from app.errors import Conflict, FieldError, NotFound, Unavailable
from app.live.gc_pause import freeze_startup_objects
from app.live.hub import LiveHub
from app.api.messages import clinical_message
from app.api.schemas import error_responses
from app.api.security import SecurityHeadersMiddleware
from app.api.throttle import LoginRateLimiter, StoreCounts
from app.store.credentials import random_password
from app.settings import Settings, get_settings

log = logging.getLogger("rehab")
API = "/api/v1"
STATIC_DIR = Path(__file__).resolve().parents[2] / "static"


def bootstrap_admin(sessionmaker: Any, out: Any = None) -> str | None:
    """On an empty store create ``admin`` with a random password, print it once and return it."""
    with sessionmaker() as db:
        if crud.count_users(db) > 0:
            return None
        password = random_password()
        crud.create_user(db, "admin", password, is_admin=True)
    stream = out or sys.stdout
    print(
        f"Created the first administrator: username 'admin', password '{password}' "
        "(shown only this once; add accounts with `rehab user add`)",
        file=stream,
        flush=True,
    )
    return password


def open_store(settings: Settings, *, first: bool) -> tuple[Engine, Any, StoreGuard, EstopJournal]:
    """The store as a service process opens it at start: its engine, its sessionmaker (guarded against a SQLite
    file deleted or replaced, :class:`StoreGuard`) and its emergency-stop journal, whose space is reserved.

    ``first``: the process that opens the store before anything of this service serves (the all-in-one
    ``rehab serve``, an ``--role api`` process, or the parent of ``--workers N``, before it starts the
    workers): it migrates the schema and stores the emergency stops journaled while the store could not
    take them (:meth:`EstopJournal.replay`: the latch holds, the event is recorded), so that no deployment
    starts serving with a journaled stop unlatched. The workers (``first=False``) only journal.
    """
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    engine = make_engine(settings.db_url)
    if first:
        migrate(engine)
    sm = make_sessionmaker(engine)
    guard = StoreGuard(engine)  # the SQLite file deleted or replaced: no writes, no new empty file
    guard.install(sm)
    journal = EstopJournal(engine, settings.data_dir)
    if first:
        journal.replay(sm)  # stops the store could not take last time: latch them now
    journal.reserve()
    return engine, sm, guard, journal


class BodyTooLarge(Exception):
    """The request body exceeded ``REHAB_MAX_BODY_BYTES``."""


class BodyLimitMiddleware:
    """Refuse bodies above ``limit`` bytes with 413 (by Content-Length, or while streaming)."""

    def __init__(self, app: Any, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for k, v in scope.get("headers", []):
            if k == b"content-length":
                try:
                    too_big = int(v) > self.limit
                except ValueError:
                    too_big = True
                if too_big:
                    await self._reject(send)
                    return
        seen = 0
        started = False
        rejected = False

        async def recv() -> dict:
            nonlocal seen, rejected
            if rejected:
                return {"type": "http.disconnect"}
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > self.limit:
                    rejected = True
                    if not started:
                        await self._reject(send)
                    return {"type": "http.disconnect"}
            return msg

        async def snd(msg: dict) -> None:
            nonlocal started
            if rejected:
                return  # the 413 has been sent; drop whatever the app says
            if msg["type"] == "http.response.start":
                started = True
            await send(msg)

        try:
            await self.app(scope, recv, snd)
        except BodyTooLarge:  # pragma: no cover - kept for apps that raise it themselves
            if not started:
                await self._reject(send)

    async def _reject(self, send: Any) -> None:
        body = b'{"detail":"request body too large"}'
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
            }
        )
        await send({"type": "http.response.body", "body": body})


def _safe(v: Any, depth: int = 0) -> Any:
    """Make validation-error details JSON-safe and short (no NaN, no huge echoes)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else str(v)
    if isinstance(v, (int, bool)) or v is None:
        return v if not isinstance(v, int) or abs(v) < 10**15 else str(v)[:40]
    if isinstance(v, str):
        return v[:200]
    if isinstance(v, dict) and depth < 2:
        return {str(k)[:64]: _safe(x, depth + 1) for k, x in list(v.items())[:20]}
    if isinstance(v, (list, tuple)) and depth < 2:
        return [_safe(x, depth + 1) for x in list(v)[:20]]
    return str(v)[:200]


async def warm_routes(app: FastAPI) -> None:
    """Have FastAPI build its route tables now, not in the first request (which could be an emergency stop).

    FastAPI builds each included router's table when a request first reaches it (measured: ~150 ms); a
    request for a path that matches nothing walks every router, so one such request, sent through the ASGI
    app before the server accepts traffic, builds them all.
    """
    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "GET",
        "scheme": "http",
        "path": f"{API}/__warm-up__",
        "raw_path": f"{API}/__warm-up__".encode(),
        "query_string": b"",
        "root_path": "",
        "headers": [],
        "client": ("127.0.0.1", 0),
        "server": ("127.0.0.1", 0),
        "state": {},
    }

    async def receive() -> dict:
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(_: dict) -> None:
        return None

    try:
        await app(scope, receive, send)
    except Exception:  # noqa: BLE001 - an optimisation: the first request will build them instead
        log.debug("route warm-up failed", exc_info=True)


def _viewer_ports(app: FastAPI, settings: Settings) -> list[int]:
    """The ports the dashboard's pages may frame: the running viewer's (and its demo's), else the configured
    one; none without a viewer."""
    if not settings.viewer:
        return []
    handle = getattr(app.state, "viewer", None)
    ports = [int(getattr(handle, "port", None) or settings.viewer_port)]
    demo = getattr(handle, "demo_port", None)
    return ports + [demo] if isinstance(demo, int) and demo not in ports else ports


def create_app(settings: Settings | None = None, *, worker: bool = False) -> FastAPI:
    """Build the application (nothing starts until the lifespan runs).

    ``worker``: one of several API worker processes; the ``rehab serve`` process that started them has
    migrated the store, stored the journaled emergency stops, printed the password and runs the station and
    the viewer.
    """
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        engine, sm, app.state.store_guard, app.state.estop_journal = open_store(settings, first=not worker)
        app.state.initial_admin_password = None if worker else bootstrap_admin(sm)
        app.state.engine = engine
        app.state.sessionmaker = sm
        app.state.limiter = LoginRateLimiter(
            settings.login_max_failures,
            settings.login_window_s,
            settings.login_max_failures_per_address,
            clock=time.time,
            counts=StoreCounts(sm),
        )
        app.state.read_audit = ReadAudit(sm)
        app.state.read_audit.start()
        hub = LiveHub.for_process(
            settings,
            engine,
            sm,
            api=True,
            station=settings.role == "all" and not worker,
            worker=worker,
            store_identity=app.state.store_guard.identity,
        )
        hub.start()
        app.state.live = hub
        app.state.viewer = None if worker else hook.start_viewer(settings, hub.bus, hub)
        await warm_routes(app)
        freeze_startup_objects()  # after everything long-lived exists (viewer included)
        try:
            yield
        finally:
            hook.stop_viewer(app.state.viewer)
            hub.stop()
            app.state.read_audit.stop()
            engine.dispose()

    app = FastAPI(
        title="Rehabilitation robot service",
        version="0.1.0",
        lifespan=lifespan,
        description="Passive-exercise sessions on a simulated 3-DOF lower-limb rehabilitation robot: "
        "patients, prescriptions, live sessions with a safety supervisor, session logs, "
        "controller comparisons. Every route except health and login needs a therapist's "
        "bearer token (or the dashboard's session cookie).",
    )
    app.state.settings = settings
    app.state.limiter = None  # the lifespan counts failed logins in the store, shared by every API process
    app.state.live = None
    # the rest of what the lifespan sets (the routes get them through app.api.deps): none before it has run
    app.state.store_guard = app.state.estop_journal = app.state.sessionmaker = app.state.read_audit = None
    app.state.viewer = None
    app.add_middleware(BodyLimitMiddleware, limit=settings.max_body_bytes)
    app.add_middleware(SecurityHeadersMiddleware, viewer_ports=lambda: _viewer_ports(app, settings))

    @app.exception_handler(FieldError)
    async def _field_error(_: Request, exc: FieldError) -> JSONResponse:
        return JSONResponse({"detail": exc.errors}, status_code=422)

    @app.exception_handler(Conflict)
    async def _conflict(_: Request, exc: Conflict) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=409)

    @app.exception_handler(NotFound)
    async def _not_found(_: Request, exc: NotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(Unavailable)
    async def _unavailable(_: Request, exc: Unavailable) -> JSONResponse:
        headers = {"Retry-After": str(exc.retry_after)} if exc.retry_after is not None else None
        return JSONResponse({"detail": str(exc)}, status_code=503, headers=headers)

    @app.exception_handler(SQLAlchemyError)
    async def _store_failed(request: Request, exc: SQLAlchemyError) -> JSONResponse:
        if isinstance(exc, IntegrityError):  # a constraint no route expected: a conflict with stored data
            log.warning("integrity error on %s", request.url.path, exc_info=exc)
            return JSONResponse({"detail": "the request conflicts with stored data"}, status_code=409)
        # a full disk, a read-only or lost file, a database that does not answer: nothing was stored
        log.error("store failure on %s %s: %s", request.method, request.url.path, exc)
        return JSONResponse({"detail": f"not stored: {store_error_text(exc)}"}, status_code=503)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        errs = []
        for e in exc.errors()[:50]:
            # msg in the reader's words (app.api.messages); the pattern, the limit and the field stay in ctx/loc
            d = {
                "type": e.get("type"),
                "loc": [str(x)[:64] for x in e.get("loc", ())],
                "msg": clinical_message(e)[:500],
            }
            if "ctx" in e:
                d["ctx"] = _safe(e["ctx"])
            if "input" in e:
                d["input"] = _safe(e["input"])
            errs.append(d)
        return JSONResponse({"detail": errs}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 400 and exc.detail == "There was an error parsing the body":
            # FastAPI's answer to a body it cannot decode (e.g. not UTF-8): bad input, so 422 like the rest
            return JSONResponse(
                {"detail": [{"type": "json_invalid", "loc": ["body"], "msg": "the body could not be decoded"}]},
                status_code=422,
            )
        return JSONResponse({"detail": exc.detail}, status_code=exc.status_code, headers=getattr(exc, "headers", None))

    @app.exception_handler(Exception)
    async def _unexpected(_: Request, exc: Exception) -> JSONResponse:  # pragma: no cover - a bug
        log.exception("unhandled error", exc_info=exc)
        return JSONResponse({"detail": "internal error"}, status_code=500)

    app.include_router(health.router, prefix=API)
    for r in (
        auth.router,
        patients.router,
        protocols.router,
        sessions.router,
        records.router,
        clinical.router,
        telemetry.router,
        stations.router,
        comparisons.router,
        dashboard.router,
        studies.router,
        supervision.router,
    ):
        app.include_router(r, prefix=API, responses=error_responses(401, 403, 404, 409, 413))

    if STATIC_DIR.is_dir():
        from fastapi.staticfiles import StaticFiles

        app.mount("/static", StaticFiles(directory=STATIC_DIR, html=True), name="static")

        @app.get("/", include_in_schema=False)
        def _root() -> RedirectResponse:
            return RedirectResponse("/static/index.html")

    return app


def create_worker_app() -> FastAPI:
    """The app of one of several API workers (``uvicorn --factory``); settings from the environment."""
    return create_app(get_settings(), worker=True)
