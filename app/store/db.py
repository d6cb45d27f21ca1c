"""Engine, sessions and migrations of the clinic store.

SQLite (the default) runs in WAL mode with ``synchronous=NORMAL`` (a process
crash loses nothing that was committed; see docs/service.md, "Storage"), foreign keys on and a
busy timeout so the API processes and the runner processes can work side by
side. Any other SQLAlchemy URL (``DATABASE_URL``, e.g. PostgreSQL) is used as
given. Several processes may start on one store at once: :func:`migrate`
serialises them (a file lock beside the SQLite file, an advisory lock on
PostgreSQL), so each applies or skips the migrations whole.
"""

from __future__ import annotations

import contextlib
import fcntl
import threading
from pathlib import Path
from typing import Any, Iterator

from alembic import command
from alembic.config import Config
from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.orm import Session, sessionmaker

_HERE = Path(__file__).resolve().parent


#: Key of the PostgreSQL advisory lock held while migrating (any constant unique to this application).
MIGRATION_LOCK_KEY = 0x5EAB_0001


def sqlite_path(url: str) -> Path | None:
    """The database file of a ``sqlite:///`` URL (``None`` for other URLs and in-memory databases)."""
    if url.startswith("sqlite:///") and ":memory:" not in url:
        return Path(url[len("sqlite:///") :])
    return None


def make_engine(url: str, pool_size: int = 10, immediate: bool = False) -> Engine:
    """Create the engine for ``url`` (SQLite files get WAL mode and pragmas).

    ``immediate`` (SQLite): every transaction begins with ``BEGIN IMMEDIATE``, taking the write lock first,
    for a process that writes in most of its transactions (a runner). A transaction that reads and then
    writes would otherwise fail at once (``SQLITE_BUSY``, no waiting) whenever another process wrote in
    between, which on a store shared by thirty runners is most of the time.
    """
    if url.startswith("sqlite"):
        path = sqlite_path(url)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(
            url, connect_args={"check_same_thread": False, "timeout": 30}, pool_size=pool_size, max_overflow=30
        )

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn: Any, _record: Any) -> None:  # pragma: no cover - trivial
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.close()
            if immediate:
                dbapi_conn.isolation_level = None  # SQLAlchemy's "begin" event below issues the BEGIN

        if immediate:

            @event.listens_for(engine, "begin")
            def _begin(conn: Any) -> None:  # pragma: no cover - trivial
                conn.exec_driver_sql("BEGIN IMMEDIATE")

        return engine
    return create_engine(url, pool_pre_ping=True, pool_size=pool_size, max_overflow=30)


@contextlib.contextmanager
def write_turn(engine: Engine) -> Iterator[None]:
    """Take turns writing (SQLite): a blocking kernel lock beside the database file, held by the processes
    that write constantly (the runners) around each of their write transactions.

    SQLite admits one writer at a time and makes the others poll with growing sleeps; with thirty runner
    processes a waiting writer can lose that race for seconds (measured: a runner waited 4 s to begin a
    transaction that then took 10 ms). Waiting on a kernel lock instead, a writer sleeps until the lock is
    released and SQLite sees one runner at a time. The transactions it guards must only run statements
    (prepared beforehand: :class:`app.live.writer.StoreWriter`), or a writer descheduled while holding it
    stalls the others. Other stores (PostgreSQL) need no turn.
    """
    path = sqlite_path(str(engine.url))
    if path is None:
        yield
        return
    with _turn_lock:
        fh = _turn_files.get(path)
        if fh is None:
            fh = _turn_files[path] = open(path.with_name(path.name + ".write-turn"), "a+")
        in_process = _turn_threads.setdefault(path, threading.Lock())
    with in_process:
        fcntl.lockf(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.lockf(fh, fcntl.LOCK_UN)


_turn_lock = threading.Lock()
_turn_files: dict[Path, Any] = {}
_turn_threads: dict[Path, threading.Lock] = {}


def alembic_config() -> Config:
    """Alembic configuration pointing at ``app/store/migrations``."""
    cfg = Config(str(_HERE / "alembic.ini"))
    cfg.set_main_option("script_location", str(_HERE / "migrations"))
    return cfg


@contextlib.contextmanager
def _migration_lock(engine: Engine) -> Iterator[None]:
    path = sqlite_path(str(engine.url))
    if path is not None:
        with open(path.with_name(path.name + ".migrate-lock"), "a+") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)
    elif engine.dialect.name == "postgresql":
        with engine.connect() as conn:
            conn.execute(text("SELECT pg_advisory_lock(:k)"), {"k": MIGRATION_LOCK_KEY})
            try:
                yield
            finally:
                conn.execute(text("SELECT pg_advisory_unlock(:k)"), {"k": MIGRATION_LOCK_KEY})
                conn.commit()
    else:
        yield


def migrate(engine: Engine) -> None:
    """Apply every Alembic migration up to head (idempotent; one process at a time per store)."""
    cfg = alembic_config()
    with _migration_lock(engine), engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "head")


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    """Session factory; objects stay readable after commit."""
    return sessionmaker(bind=engine, expire_on_commit=False)


def integrity_ok(engine: Engine) -> bool:
    """``PRAGMA integrity_check`` on SQLite; True for other backends."""
    if engine.dialect.name != "sqlite":
        return True
    with engine.connect() as conn:
        return conn.execute(text("PRAGMA integrity_check")).scalar() == "ok"
