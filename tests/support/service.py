"""A real service for the tests: uvicorn in a thread on a free port with a temporary data directory (or a
fresh PostgreSQL database), an httpx client logged in as the bootstrap administrator, and the requests
that set up patients, prescriptions and sessions."""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from typing import Any

import httpx
import uvicorn

from tests.support.server import free_port, run_uvicorn  # noqa: F401 - free_port is re-exported to the tests
from app.api.main import create_app
from app.settings import Settings


@dataclass
class Server:
    """A running service: the app, its base URL and an authenticated client."""

    app: Any
    server: uvicorn.Server
    thread: threading.Thread
    base: str
    client: httpx.Client
    token: str
    password: str
    db_url: str | None = None

    @property
    def hub(self) -> Any:
        """The service's :class:`app.live.hub.LiveHub` (its bus, its station)."""
        return self.app.state.live

    def store(self) -> Any:
        """A store session on the service's database (the tests act as another process on the store)."""
        return self.app.state.sessionmaker()

    def inject_fault(self, sid: int, kind: str, **args: Any) -> int:
        """Send a fault-injection command to the session's runner (the service runs with
        ``REHAB_FAULT_INJECTION``): ``nan``, ``reference`` (``pose``, ``move_s``), ``stall`` (``seconds``),
        ``disturb`` (``joint``, ``magnitude``, ``duration``)."""
        from app.store import commands

        with self.store() as db:
            return commands.add_command(db, sid, "fault", {"kind": kind, **args}).id

    def last_state(self, sid: int) -> dict | None:
        """The latest state the session's runner published (as this process's bus has it)."""
        return self.hub.bus.last_state(sid)

    def anon(self) -> httpx.Client:
        """A client without credentials."""
        return httpx.Client(base_url=self.base, timeout=30)

    def stop(self) -> None:
        self.client.close()
        self.server.should_exit = True
        self.thread.join(timeout=30)
        if self.db_url:
            drop_database(self.db_url)


def login(client: httpx.Client, username: str, password: str) -> str:
    r = client.post("/api/v1/auth/token", data={"username": username, "password": password})
    assert r.status_code == 200, r.text
    return r.json()["access_token"]


def fresh_database_url() -> str | None:
    """With ``TEST_DATABASE_URL`` (a PostgreSQL server): a new empty database on it, else ``None`` (SQLite)."""
    base = os.environ.get("TEST_DATABASE_URL")
    if not base:
        return None
    import uuid

    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    name = f"rehab_test_{uuid.uuid4().hex[:12]}"
    engine = create_engine(base, isolation_level="AUTOCOMMIT")
    with engine.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    engine.dispose()
    return make_url(base).set(database=name).render_as_string(hide_password=False)


def drop_database(url: str) -> None:
    """Drop a database made by :func:`fresh_database_url`."""
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    name = make_url(url).database
    engine = create_engine(os.environ["TEST_DATABASE_URL"], isolation_level="AUTOCOMMIT")
    with engine.connect() as conn:
        conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    engine.dispose()


def start_server(data_dir: Any, login_as: tuple[str, str] | None = None, **overrides: Any) -> Server:
    """Start the service in a thread and wait until it answers health.

    Runs on SQLite in ``data_dir``, or on a fresh PostgreSQL database when
    ``TEST_DATABASE_URL`` names a server (``postgresql+psycopg://user@host:port/db``).
    """
    db_url = fresh_database_url()
    port = free_port()
    # (api_nice 0: this is the test process itself, which must not slow down test after test)
    kw: dict[str, Any] = {
        "data_dir": data_dir,
        "viewer": False,
        "port": port,
        "station": f"test-{port}",
        "fault_injection": True,
        "api_nice": 0,
        "allow_unsupervised": True,
        **overrides,
    }
    if db_url:
        kw["database_url"] = db_url
    settings = Settings(**kw)
    app = create_app(settings)
    server, th, base = run_uvicorn(app, port=port, ws="websockets-sansio", lifespan="on")
    client = httpx.Client(base_url=base, timeout=60)
    assert client.get("/api/v1/health").status_code == 200
    station = app.state.live.station
    if station is not None:  # a start is refused until its runners are ready (their kernels loaded)
        deadline = time.monotonic() + 300
        while station.runners == "preparing" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert station.ready.is_set(), station.readiness()
    username, password = login_as or ("admin", app.state.initial_admin_password)
    token = login(client, username, password)
    client.headers["Authorization"] = f"Bearer {token}"
    return Server(app, server, th, base, client, token, password, db_url)


def new_patient(client: httpx.Client, code: str | None = None, **kw: Any) -> dict:
    """Create a patient (defaults: 75 kg, 1.75 m, right leg, norms as limits)."""
    code = code or f"P{time.monotonic_ns()}"
    body = {"code": code, "leg_side": "right", "body_mass_kg": 75.0, "height_m": 1.75, **kw}
    r = client.post("/api/v1/patients", json=body)
    assert r.status_code == 201, r.text
    return r.json()


def hip_rom(patient_id: int, **kw: Any) -> dict:
    """A hip ROM prescription body: 0-40 deg, 4 s period, 2 repetitions, ideal rigid body + patient."""
    return {
        "patient_id": patient_id,
        "exercise_type": "hip_rom",
        "hip_flexion_min_deg": 0.0,
        "hip_flexion_max_deg": 40.0,
        "period_s": 4.0,
        "repetitions": 2,
        **kw,
    }


def new_session(client: httpx.Client, patient_id: int | None = None, **kw: Any) -> dict:
    """Patient (if none) + prescription + scheduled session."""
    if patient_id is None:
        patient_id = new_patient(client)["id"]
    r = client.post("/api/v1/prescriptions", json=hip_rom(patient_id, **kw))
    assert r.status_code == 201, r.text
    r = client.post("/api/v1/sessions", json={"prescription_id": r.json()["id"]})
    assert r.status_code == 201, r.text
    return r.json()


def wait_state(client: httpx.Client, sid: int, states: tuple[str, ...], timeout: float = 30.0) -> dict:
    """Poll a session until its state is one of ``states``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = client.get(f"/api/v1/sessions/{sid}").json()
        if s["state"] in states and s.get("live") is None:
            return s
        time.sleep(0.05)
    raise AssertionError(f"session {sid} did not reach {states}: {s}")


def wait_ended(srv: Server, sid: int, timeout: float = 30.0) -> None:
    """Wait until the runner of ``sid`` has finished: its session is final and it released the lease (it
    does that after writing its last samples, summary and transition)."""
    from app.live import states
    from app.store.models import Session

    deadline = time.monotonic() + timeout
    while True:
        with srv.store() as db:
            s = db.get(Session, sid)
            done = s is not None and s.state in states.FINAL and s.lease_expires_at is None
        if done:
            return
        if time.monotonic() > deadline:
            raise AssertionError(f"session {sid} did not end within {timeout} s: {s.state if s else None}")
        time.sleep(0.02)
