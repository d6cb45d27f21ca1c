"""The store: migrations on start (idempotent), SQLite in WAL mode with integrity, the same API on PostgreSQL;
the CLI's account creation and first-start administrator."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from alembic.script import ScriptDirectory
from sqlalchemy import inspect, text

from app.store.db import alembic_config, integrity_ok, make_engine, make_sessionmaker, migrate
from app.api.main import bootstrap_admin
from app.settings import Settings
from tests.support.service import fresh_database_url, drop_database, login, start_server


def _head() -> str:

    from app.store.db import alembic_config

    return ScriptDirectory.from_config(alembic_config()).get_current_head()


def _url(tmp_path: Path) -> tuple[str, bool]:
    pg = fresh_database_url()
    return (pg, True) if pg else (f"sqlite:///{tmp_path / 'rehab.db'}", False)


def test_migrations_create_every_table_and_are_idempotent(tmp_path: Path) -> None:
    url, pg = _url(tmp_path)
    engine = make_engine(url)
    try:
        migrate(engine)
        migrate(engine)  # a second start changes nothing
        tables = set(inspect(engine).get_table_names())
        assert {
            "users",
            "auth_tokens",
            "audit_log",
            "patients",
            "prescriptions",
            "sessions",
            "session_events",
            "sample_chunks",
            "sample_envelopes",
            "session_stats",
            "comparisons",
            "service_processes",
            "session_commands",
            "live_outbox",
            "studies",
            "alembic_version",
        } <= tables
        with engine.connect() as conn:
            assert conn.execute(text("SELECT version_num FROM alembic_version")).scalar() == _head()
            if not pg:
                assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
                assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert integrity_ok(engine)
        sm = make_sessionmaker(engine)
        assert bootstrap_admin(sm, out=open(os.devnull, "w")) is not None
        assert bootstrap_admin(sm) is None  # only on an empty store
    finally:
        engine.dispose()
        if pg:
            drop_database(url)


def test_default_location_and_database_url_override(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("DATABASE_URL", raising=False)
    monkeypatch.setenv("REHAB_DATA_DIR", str(tmp_path / "d"))
    monkeypatch.setenv("REHAB_PORT", "8123")
    monkeypatch.setenv("REHAB_VIEWER_PORT", "8124")
    s = Settings()
    assert s.port == 8123 and s.viewer_port == 8124 and s.host == "127.0.0.1"
    assert s.db_url == f"sqlite:///{(tmp_path / 'd' / 'rehab.db').resolve()}"
    monkeypatch.setenv("DATABASE_URL", "postgresql+psycopg://u@h/db")
    assert Settings().db_url == "postgresql+psycopg://u@h/db"
    assert Settings(data_dir=tmp_path).db_url == "postgresql+psycopg://u@h/db"


@pytest.mark.skipif(bool(os.environ.get("TEST_DATABASE_URL")), reason="the CLI test uses the SQLite file")
def test_cli_user_add_then_login(tmp_path: Path) -> None:
    data = tmp_path / "data"
    cmd = [sys.executable, "-m", "app.cli", "user", "add", "therapist7", "--password-stdin", "--data-dir", str(data)]
    env = {k: v for k, v in os.environ.items() if k != "DATABASE_URL"}
    r = subprocess.run(cmd, input="a-good-password\n", capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    r = subprocess.run(cmd, input="a-good-password\n", capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 1 and "already exists" in r.stderr
    r = subprocess.run(
        cmd[:5] + ["x2", "--password-stdin", "--data-dir", str(data)],
        input="short\n",
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert r.returncode == 2
    r = subprocess.run(
        cmd[:5] + ["admin2", "--admin", "--password-stdin", "--data-dir", str(data)],
        input="another-good-one\n",
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert r.returncode == 0
    s = start_server(data, login_as=("therapist7", "a-good-password"))
    try:
        assert s.app.state.initial_admin_password is None  # the store was not empty: no generated administrator
        me = s.client.get("/api/v1/auth/me").json()
        assert me["username"] == "therapist7" and not me["is_admin"]
        assert s.client.get("/api/v1/users").status_code == 403
        a = httpx.Client(base_url=s.base, timeout=30)
        a.headers["Authorization"] = "Bearer " + login(a, "admin2", "another-good-one")
        assert a.get("/api/v1/users").json()["total"] == 2
        a.close()
    finally:
        s.stop()


def test_cli_help_lists_serve_flags() -> None:
    r = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    for flag in ("--host", "--port", "--viewer-port", "--data-dir"):
        assert flag in r.stdout


def test_concurrent_starts_migrate_once(tmp_path: Path) -> None:
    """Several processes starting on one empty store at once: each applies or skips the migrations whole."""
    url, pg = _url(tmp_path)
    code = (
        "import sys; from app.store.db import make_engine, migrate; e = make_engine(sys.argv[1]); migrate(e); "
        "e.dispose()"
    )
    try:
        procs = [
            subprocess.Popen([sys.executable, "-c", code, url], stderr=subprocess.PIPE, text=True) for _ in range(4)
        ]
        errs = [p.communicate(timeout=120)[1] for p in procs]
        assert all(p.returncode == 0 for p in procs), errs
        engine = make_engine(url)
        with engine.connect() as conn:
            assert conn.execute(text("SELECT version_num FROM alembic_version")).scalar() == _head()
        engine.dispose()
    finally:
        if pg:
            drop_database(url)


def test_upgrading_a_store_interrupts_sessions_left_live_by_the_old_version(tmp_path: Path) -> None:
    """A 0001 store with two live sessions of one patient (left by a dead old-version service): the upgrade
    interrupts them (no runner can renew a lease for them) before it enforces one live session per patient."""
    from alembic import command

    url, pg = _url(tmp_path)
    engine = make_engine(url)
    try:
        cfg = alembic_config()
        with engine.begin() as conn:
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, "0001")
            conn.execute(
                text(
                    "INSERT INTO users (id, username, password_hash, is_admin, is_active, created_at) "
                    "VALUES (1, 'u', 'x', false, true, CURRENT_TIMESTAMP)"
                )
            )
            conn.execute(
                text(
                    "INSERT INTO patients (id, code, leg_side, body_mass_kg, height_m, hip_flexion_min_deg, "
                    "hip_flexion_max_deg, knee_flexion_min_deg, knee_flexion_max_deg, "
                    "ankle_dorsiflexion_min_deg, ankle_dorsiflexion_max_deg, notes, created_at, updated_at) "
                    "VALUES (1, 'P', 'left', 70, 1.7, 0, 120, 0, 135, -20, 20, '', CURRENT_TIMESTAMP, "
                    "CURRENT_TIMESTAMP)"
                )
            )
            conn.execute(
                text(
                    "INSERT INTO prescriptions (id, patient_id, exercise_type, controller, spec, derived, "
                    "created_at) VALUES (1, 1, 'hip_rom', 'cgpd', '{}', '{}', CURRENT_TIMESTAMP)"
                )
            )
            for sid, state in ((1, "running"), (2, "paused"), (3, "completed")):
                conn.execute(
                    text(
                        "INSERT INTO sessions (id, patient_id, prescription_id, state, created_at, "
                        "estop_latched, sim_t) VALUES (:i, 1, 1, :s, CURRENT_TIMESTAMP, false, 0)"
                    ),
                    {"i": sid, "s": state},
                )
        migrate(engine)
        with engine.connect() as conn:
            rows = dict(conn.execute(text("SELECT id, state FROM sessions ORDER BY id")).all())
        assert rows == {1: "interrupted", 2: "interrupted", 3: "completed"}
    finally:
        engine.dispose()
        if pg:
            drop_database(url)
