"""Support for the browser tests: a real ``rehab serve`` subprocess on free ports with a
temporary data directory, a therapist account made with ``rehab user add``, and Debian's
headless Chromium driven by Playwright.

Screenshots go to ``test-artifacts/`` at the repository root (git-ignored).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import httpx
import pytest

from tests.support.server import free_port

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "test-artifacts"
CHROMIUM = os.environ.get("REHAB_E2E_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking"]
USERNAME = "therapist1"
PASSWORD = "e2e-password-123"


def rehab_cmd() -> list[str]:
    exe = Path(sys.executable).with_name("rehab")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "app.cli"]


@dataclass
class Service:
    base: str
    port: int
    viewer_port: int
    data_dir: Path
    proc: subprocess.Popen
    log: Path

    def api(self) -> httpx.Client:
        c = httpx.Client(base_url=self.base + "/api/v1", timeout=60)
        r = c.post("/auth/token", data={"username": USERNAME, "password": PASSWORD})
        r.raise_for_status()
        c.headers["Authorization"] = f"Bearer {r.json()['access_token']}"
        return c


@pytest.fixture(scope="session")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    data = tmp_path_factory.mktemp("rehab-e2e")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    for k in list(env):
        if k.startswith("REHAB_") or k == "DATABASE_URL":
            env.pop(k)
    env["REHAB_ALLOW_UNSUPERVISED"] = "true"  # the tests' API client; the pages' own sessions are supervised
    add = subprocess.run(
        rehab_cmd() + ["user", "add", USERNAME, "--password-stdin", "--data-dir", str(data)],
        input=PASSWORD + "\n",
        text=True,
        capture_output=True,
        env=env,
        cwd=ROOT,
        timeout=120,
    )
    assert add.returncode == 0, add.stderr
    port, vport = free_port(), free_port()
    log = data / "serve.log"
    fh = open(log, "w")
    proc = subprocess.Popen(
        rehab_cmd()
        + [
            "serve",
            "--port",
            str(port),
            "--viewer-port",
            str(vport),
            "--data-dir",
            str(data),
            "--log-level",
            "warning",
        ],
        stdout=fh,
        stderr=subprocess.STDOUT,
        env=env,
        cwd=ROOT,
    )
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 90
    ok = False
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            h = httpx.get(base + "/api/v1/health", timeout=2).json()
            if h.get("status") == "ok" and h.get("runners", {}).get("state") == "ready":
                ok = True
                break
        except (httpx.HTTPError, ValueError):
            pass
        time.sleep(0.2)
    if not ok:
        proc.kill()
        pytest.fail("rehab serve did not become healthy:\n" + log.read_text()[-4000:])
    try:
        yield Service(base, port, vport, data, proc, log)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
        fh.close()


@pytest.fixture(scope="session")
def browser() -> Iterator[object]:
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is missing (apt-get install -y chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS


def new_context(browser: object, width: int = 1280, height: int = 800, viewer: bool | None = None) -> object:
    """A fresh browser context. ``viewer=None`` leaves the 3D view to the dashboard's rule: this headless
    Chromium draws WebGL in software (SwiftShader), so the pages offer the view in its own tab instead of
    embedding it. ``True`` is a person's *Embed here anyway* (the tests that need the iframe), ``False`` the
    *Hide 3D view* switch."""
    ctx = browser.new_context(viewport={"width": width, "height": height}, accept_downloads=True)  # type: ignore[attr-defined]
    if viewer is not None:
        choice = "embed" if viewer else "off"
        ctx.add_init_script(f"try {{ localStorage.setItem('rehab.viewer', '{choice}'); }} catch (e) {{}}")
    ctx.set_default_timeout(30000)
    return ctx


def login(page: object, service: Service) -> None:
    page.goto(service.base + "/")  # type: ignore[attr-defined]
    page.wait_for_url("**/static/login.html*")  # type: ignore[attr-defined]
    page.fill("#username", USERNAME)  # type: ignore[attr-defined]
    page.fill("#password", PASSWORD)  # type: ignore[attr-defined]
    page.click("#login-submit")  # type: ignore[attr-defined]
    page.wait_for_url("**/static/patients.html*")  # type: ignore[attr-defined]


#: A dashboard page sets ``data-ready`` on its ``<main>`` once it has filled itself in.
READY = "document.querySelector('main[data-ready=\"true\"]') !== null"


def wait_ready(page: object, timeout: float = 30000.0) -> None:
    """Wait until the dashboard page has filled itself in (``<main data-ready="true">``)."""
    wait_js(page, READY, timeout)


def wait_js(page: object, expression: str, timeout: float = 30000.0) -> None:
    """``page.wait_for_function(expression)`` for pages under the dashboard's Content-Security-Policy:
    Playwright's own polls the predicate with ``eval`` inside the page, which ``script-src 'self'`` forbids;
    ``page.evaluate`` goes through the DevTools protocol, which the policy does not govern."""
    deadline = time.monotonic() + timeout / 1000.0
    last: Exception | None = None
    while time.monotonic() < deadline:
        try:
            if page.evaluate(expression):  # type: ignore[attr-defined]
                return
        except Exception as exc:  # noqa: BLE001 - the element may not exist yet: poll again
            last = exc
        time.sleep(0.05)
    raise AssertionError(f"{expression!r} did not become true within {timeout / 1000:g} s (last error: {last})")
