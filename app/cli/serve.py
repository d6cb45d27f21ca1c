"""``rehab serve``: the clinic service. By default everything in one command: the API, the dashboard, the
viewer, and a station whose runner processes (one per live session) are its children.

Roles (``--role``, ``REHAB_ROLE``), for deployments with several processes on one store (PostgreSQL, or
one SQLite file on one machine; see docs/deployment.md):

* ``all`` (default): API + dashboard + viewer + station;
* ``api``: API + dashboard + viewer only; sessions run on stations elsewhere;
* ``station``: a station only (runner processes for the sessions started on it), no HTTP.

``--workers N`` runs the API in N uvicorn worker processes; this process then migrates the store, stores the
emergency stops journaled while the store could not take them, prints the first password and runs the
station (role ``all``) and the viewer.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from app.settings import Settings


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``serve``."""
    p = sub.add_parser(
        "serve",
        help="run the clinic service (API on 127.0.0.1:8000, viewer on :8080)",
        description="Run the API, the dashboard, the viser viewer and a station (the runner "
        "processes of live sessions). Flags override the environment variables "
        "REHAB_HOST, REHAB_PORT, REHAB_VIEWER_PORT, REHAB_DATA_DIR, REHAB_ROLE, "
        "REHAB_STATION, REHAB_WORKERS (DATABASE_URL selects another database).",
    )
    p.add_argument("--host", help="bind address (REHAB_HOST, default 127.0.0.1)")
    p.add_argument("--port", type=int, help="API port (REHAB_PORT, default 8000)")
    p.add_argument("--viewer-port", type=int, help="viser port (REHAB_VIEWER_PORT, default 8080)")
    p.add_argument("--data-dir", help="data directory (REHAB_DATA_DIR, default ./sessions)")
    p.add_argument("--no-viewer", action="store_true", help="do not start the 3D viewer")
    p.add_argument(
        "--role",
        choices=["all", "api", "station"],
        help="what this process runs (REHAB_ROLE, default all: API, viewer and station)",
    )
    p.add_argument(
        "--station",
        help="this process's name in the store, the owner of the sessions it runs "
        "(REHAB_STATION, default <host name>:<port>)",
    )
    p.add_argument("--workers", type=int, help="API worker processes (REHAB_WORKERS, default 1)")
    p.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    p.set_defaults(func=run)


def _fail(message: str) -> int:
    print(f"rehab serve: {message}", file=sys.stderr)
    return 1


def run(args: argparse.Namespace) -> int:
    """Start what ``--role`` asks for; returns when it stops."""
    from pydantic import ValidationError

    from app.errors import Conflict
    from app.settings import get_settings

    overrides = {
        "host": args.host,
        "port": args.port,
        "viewer_port": args.viewer_port,
        "data_dir": args.data_dir,
        "role": args.role,
        "station": args.station,
        "workers": args.workers,
    }
    if args.no_viewer:
        overrides["viewer"] = False
    try:
        settings = get_settings(**overrides)
    except ValidationError as exc:
        e = exc.errors()[0]
        return _fail(f"{'.'.join(str(x) for x in e['loc'])}: {e['msg']}")
    problem = preflight(settings)
    if problem is not None:
        return _fail(problem)
    try:
        if settings.role == "station":
            return _station(settings)
        if settings.workers > 1:
            return _workers(settings, args.log_level)
        return _single(settings, args.log_level)
    except Conflict as exc:
        return _fail(str(exc))


def preflight(settings: Settings) -> str | None:
    """What would stop the service from starting, in one line naming the cause and the fix (else ``None``):
    a data directory that cannot be created or written, a database that does not answer, a port in use."""
    import errno
    import socket
    import tempfile

    from sqlalchemy.exc import SQLAlchemyError

    from app.store.db import make_engine, sqlite_path

    d = settings.data_dir
    try:
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=d, prefix=".write-test-"):
            pass
    except OSError as exc:
        why = "is read-only" if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM) else "cannot be used"
        return (
            f"the data directory {d.resolve()} {why} ({exc.strerror}): make it writable by this user, or "
            "choose another with --data-dir / REHAB_DATA_DIR"
        )
    if sqlite_path(settings.db_url) is None:
        where = settings.db_url.split("@")[-1]
        try:
            engine = make_engine(settings.db_url)
            try:
                with engine.connect():
                    pass
            finally:
                engine.dispose()
        except (SQLAlchemyError, OSError) as exc:
            cause = " ".join(str(getattr(exc, "orig", None) or exc).split())[:200]
            return f"the database {where} does not answer ({cause}): start it, or fix DATABASE_URL"
    if settings.role != "station":
        ports = [("API", settings.port, "--port / REHAB_PORT")]
        if settings.viewer:
            ports.append(("viewer", settings.viewer_port, "--viewer-port / REHAB_VIEWER_PORT, or --no-viewer"))
        for what, port, flag in ports:
            if port == 0:
                continue
            host = settings.host if what == "API" else "127.0.0.1"
            with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as sock:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                try:
                    sock.bind((host, port))
                except OSError as exc:
                    return (
                        f"the {what} port {port} on {host} is in use ({exc.strerror}; another rehab serve?): "
                        f"stop that process, or choose another port with {flag}"
                    )
    return None


def proxy_options(settings: Settings) -> dict[str, object]:
    """uvicorn's proxy options: ``X-Forwarded-For`` / ``-Proto`` are believed only from the proxies of
    ``REHAB_FORWARDED_ALLOW_IPS`` (default none; uvicorn's own default trusts loopback, so that any local
    client could pick the address the login throttle counts)."""
    allow = settings.forwarded_allow_ips.strip()
    return {"proxy_headers": bool(allow), "forwarded_allow_ips": allow or None}


def _single(settings: Settings, log_level: str) -> int:
    import uvicorn

    from app.api.main import create_app
    from app.logs import uvicorn_log_config

    app = create_app(settings)
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        log_level=log_level,
        ws="websockets-sansio",
        log_config=uvicorn_log_config(),
        **proxy_options(settings),
    )
    return 0


def _wait_for_signal() -> None:
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    done.wait()


def _station(settings: Settings) -> int:
    """``--role station``: the runners of the sessions started on this station; no HTTP."""
    from app.live.hub import LiveHub
    from app.store.db import make_engine, make_sessionmaker, migrate
    from app.store.guard import StoreGuard

    engine = make_engine(settings.db_url)
    migrate(engine)
    sm = make_sessionmaker(engine)
    guard = StoreGuard(engine)  # the SQLite file deleted or replaced: no writes, no new empty file
    guard.install(sm)
    hub = LiveHub.for_process(settings, engine, sm, api=False, station=True, store_identity=guard.identity).start()
    print(f"station {hub.name!r} is running on {settings.db_url.split('@')[-1]}; stop it with Ctrl-C", flush=True)
    try:
        _wait_for_signal()
    finally:
        hub.stop()
        engine.dispose()
    return 0


def _workers(settings: Settings, log_level: str) -> int:
    """API in N uvicorn workers; this process migrates, replays the emergency-stop journal, prints the password,
    runs the station and the viewer."""
    import uvicorn

    from app.api.main import bootstrap_admin, open_store
    from app.live.hub import LiveHub
    from app.live.gc_pause import freeze_startup_objects
    from app.logs import uvicorn_log_config
    from app.viewer import hook

    s = settings
    # the workers build their settings from the environment: hand them exactly this process's
    for key, value in s.model_dump(mode="json").items():
        if value is None or key == "database_url":
            continue
        # complex values (tuples, lists) as JSON, which is how pydantic-settings reads them back
        os.environ[f"REHAB_{key.upper()}"] = json.dumps(value) if isinstance(value, (list, dict)) else str(value)
    if s.database_url:
        os.environ["DATABASE_URL"] = s.database_url
    os.environ["REHAB_STATION"] = s.station_name
    # migrated, and the emergency stops journaled while the store could not take them stored, before any worker
    # serves (the workers only journal)
    engine, sm, guard, _journal = open_store(s, first=True)
    bootstrap_admin(sm)
    hub = LiveHub.for_process(
        s, engine, sm, api=False, station=s.role == "all", viewer=s.viewer, store_identity=guard.identity
    ).start()
    viewer = hook.start_viewer(s, hub.bus, hub)
    freeze_startup_objects()
    try:
        uvicorn.run(
            "app.api.main:create_worker_app",
            factory=True,
            workers=s.workers,
            host=s.host,
            port=s.port,
            log_level=log_level,
            ws="websockets-sansio",
            log_config=uvicorn_log_config(),
            **proxy_options(s),
        )
    finally:
        hook.stop_viewer(viewer)
        hub.stop()
        engine.dispose()
    return 0
