"""Run the service locally for tests and benchmarks: in this process (uvicorn in a thread)
or as a real ``rehab serve`` subprocess. One place for what every harness needs."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_uvicorn(
    app: Any, port: int | None = None, timeout: float = 30.0, **config: Any
) -> tuple[Any, threading.Thread, str]:
    """Serve ``app`` on 127.0.0.1 in a daemon thread; returns (server, thread, base URL) once it is up."""
    import uvicorn

    port = port or free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", **config))
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    deadline = time.monotonic() + timeout
    while not server.started:
        if time.monotonic() > deadline or not th.is_alive():
            raise RuntimeError("the in-process server did not start")
        time.sleep(0.02)
    return server, th, f"http://127.0.0.1:{port}"


@dataclass
class LocalServer:
    """An in-process service with a client logged in as the generated administrator."""

    app: Any
    server: Any
    thread: threading.Thread
    base: str
    client: httpx.Client

    def stop(self) -> None:
        self.client.close()
        self.server.should_exit = True
        self.thread.join(timeout=30)


def start_in_process(settings: Any) -> LocalServer:
    """``create_app(settings)`` served in a thread, with an admin-authenticated ``httpx.Client``."""
    from app.api.main import create_app

    app = create_app(settings)
    server, th, base = run_uvicorn(app)
    client = admin_client(base, app.state.initial_admin_password, timeout=60)
    return LocalServer(app, server, th, base, client)


class ServeOutput(threading.Thread):
    """Reads a :func:`serve_subprocess`'s output as it comes (a pipe nobody reads fills up, and then every
    process writing to it blocks: the service and its runners), keeping its lines."""

    def __init__(self, proc: subprocess.Popen) -> None:
        super().__init__(daemon=True, name="serve-output")
        self.proc = proc
        self.lines: list[str] = []
        self.new = threading.Condition()

    def run(self) -> None:
        for line in self.proc.stdout:
            with self.new:
                self.lines.append(line)
                self.new.notify_all()

    def first(self, timeout: float = 60.0) -> str:
        """The first line (waits for it)."""
        with self.new:
            self.new.wait_for(lambda: self.lines or self.proc.poll() is not None, timeout)
            return self.lines[0] if self.lines else ""

    def text(self) -> str:
        return "".join(self.lines)


def first_admin_password(proc: subprocess.Popen) -> str:
    """The administrator password a ``rehab serve`` on an empty store prints once, on its first line."""
    line = proc.output.first()
    m = re.search(r"password '([^']+)'", line)
    if m is None:
        raise RuntimeError(f"no administrator password in the server's first line: {line!r}")
    return m.group(1)


def admin_client(base: str, password: str, timeout: float = 30.0) -> httpx.Client:
    """An ``httpx.Client`` on ``base`` logged in as ``admin`` (bearer token in its headers)."""
    client = httpx.Client(base_url=base, timeout=timeout)
    r = client.post("/api/v1/auth/token", data={"username": "admin", "password": password})
    r.raise_for_status()
    client.headers["Authorization"] = f"Bearer {r.json()['access_token']}"
    return client


def hip_rom_session(
    client: httpx.Client, code: str, *, repetitions: int = 20, start: bool = True, **prescription: Any
) -> int:
    """A patient ``code`` (75 kg, 1.75 m), a hip ROM prescription (0-40 deg, 4 s cycles, the service's
    defaults otherwise) and a session on it, started unless ``start`` is false; returns the session id."""
    r = client.post(
        "/api/v1/patients", json={"code": code, "leg_side": "right", "body_mass_kg": 75.0, "height_m": 1.75}
    )
    r.raise_for_status()
    r = client.post(
        "/api/v1/prescriptions",
        json={
            "patient_id": r.json()["id"],
            "exercise_type": "hip_rom",
            "hip_flexion_min_deg": 0.0,
            "hip_flexion_max_deg": 40.0,
            "period_s": 4.0,
            "repetitions": repetitions,
            **prescription,
        },
    )
    r.raise_for_status()
    r = client.post("/api/v1/sessions", json={"prescription_id": r.json()["id"]})
    r.raise_for_status()
    sid = r.json()["id"]
    if start:
        client.post(f"/api/v1/sessions/{sid}/start").raise_for_status()
    return sid


def serve_subprocess(
    data_dir: Path | None, port: int, *args: str, database_url: str | None = None, env: dict[str, str] | None = None
) -> subprocess.Popen:
    """A real ``rehab serve`` process (no viewer; output captured), in a process group of its own with its
    runner processes, so that :func:`kill_group` can take them all down at once (a machine losing power).

    SQLite in ``data_dir``, or ``database_url``; ``args`` are more ``rehab serve`` flags (``--role``...).
    Sessions started through the API run unsupervised (``REHAB_ALLOW_UNSUPERVISED``) unless ``env`` says
    otherwise.
    """
    # API clients' sessions run unsupervised here (no page sends heartbeats); the supervision tests say otherwise
    full = {**os.environ, "PYTHONUNBUFFERED": "1", "REHAB_ALLOW_UNSUPERVISED": "true", **(env or {})}
    full.pop("DATABASE_URL", None)
    if database_url:
        full["DATABASE_URL"] = database_url
    cmd = [
        sys.executable,
        "-m",
        "app.cli",
        "serve",
        "--port",
        str(port),
        "--no-viewer",
        "--log-level",
        "warning",
        *args,
    ]
    if data_dir is not None:
        cmd += ["--data-dir", str(data_dir)]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=full, text=True, start_new_session=True
    )
    proc.output = ServeOutput(proc)  # type: ignore[attr-defined]
    proc.output.start()  # type: ignore[attr-defined]
    return proc


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL a :func:`serve_subprocess` and every process it started (forkserver, runners)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(10)


def stop_gracefully(proc: subprocess.Popen, timeout: float = 30.0) -> None:
    """SIGTERM a :func:`serve_subprocess` (its runners stop with a controlled stop); SIGKILL if it hangs."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        kill_group(proc)


def wait_healthy(base: str, proc: subprocess.Popen, timeout: float = 60.0, runners_timeout: float = 300.0) -> None:
    """Wait up to ``timeout`` until ``GET /api/v1/health`` answers 200, then, in a process with a station, up to
    ``runners_timeout`` until its runner processes are ready (a start is refused before: their kernels load,
    seconds; on an empty numba cache they compile, minutes); RuntimeError (with its output) if the process
    dies."""
    deadline = time.monotonic() + timeout
    up, last = False, None
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            out = proc.output.text() if hasattr(proc, "output") else (proc.stdout.read() if proc.stdout else "")
            raise RuntimeError(f"server exited: {out}")
        try:
            r = httpx.get(base + "/api/v1/health", timeout=1)
            if r.status_code == 200:
                last = r.json().get("runners")
                if last is None or last["state"] == "ready":
                    return
                if not up:
                    up, deadline = True, time.monotonic() + runners_timeout
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise RuntimeError(
        f"runners not ready after {runners_timeout} s: {last}" if up else f"server not healthy after {timeout} s"
    )


class ServiceProcess:
    """A real ``rehab serve`` subprocess (all-in-one, SQLite in ``data`` or ``db_url``), logged in as the
    administrator (``password``: the one an earlier process on this store printed)."""

    def __init__(self, data: Path, db_url: str | None, password: str | None = None) -> None:
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.proc = serve_subprocess(data, self.port, database_url=db_url)
        self.password = password or first_admin_password(self.proc)
        wait_healthy(self.base, self.proc)
        self.c = admin_client(self.base, self.password)
        self.station = self.c.get("/api/v1/health").json()["station"]

    def session(self, code: str, repetitions: int = 50) -> int:
        """A patient, a hip ROM prescription and a session started on this process's station."""
        from tests.support.service import hip_rom

        p = self.c.post(
            "/api/v1/patients", json={"code": code, "leg_side": "left", "body_mass_kg": 70, "height_m": 1.7}
        ).json()["id"]
        rx = self.c.post("/api/v1/prescriptions", json=hip_rom(p, repetitions=repetitions)).json()["id"]
        sid = self.c.post("/api/v1/sessions", json={"prescription_id": rx}).json()["id"]
        r = self.c.post(f"/api/v1/sessions/{sid}/start")
        assert r.status_code == 200 and r.json()["station"] == self.station, r.text
        return sid

    def get(self, sid: int) -> dict:
        return self.c.get(f"/api/v1/sessions/{sid}").json()

    def close(self, kill: bool = False) -> None:
        self.c.close()
        (kill_group if kill else stop_gracefully)(self.proc)
