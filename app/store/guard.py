"""The store's health as one API process sees it, and the emergency stops it could not store.

* :class:`StoreGuard` remembers the SQLite file's identity (device and inode) when the service opened it.
  A file deleted or replaced under a running service keeps answering through the open descriptors, into a
  file nobody will ever read again, and a new connection would create an empty file in its place (SQLite
  creates what it cannot find). The guard checks the identity before every commit of a process's sessions
  and before every new connection of its engine, and refuses them (:class:`StoreLost`, HTTP 503) from the
  first time it differs, for good: the process must be restarted on the right file; a connection it allows
  opens the file read-write without ever creating it. Every process on the file installs one: the API
  processes, a station's, and each runner (with the identity its station's service opened, so a runner
  started after a replacement does not adopt the new file), whose lease holder ends the session with a
  controlled stop as soon as the guard trips. :meth:`StoreGuard.probe` is ``/health``'s check: the
  identity (at every call), then a write and a read of this process's heartbeat row, whose result is
  reused for :data:`PROBE_REUSE_S`: any number of pollers cause at most one write per interval, and an ok
  is never reported for a store that failed more than that interval before the request.
* :class:`EstopJournal`: an emergency stop that cannot be stored (full disk, lost file, database down) is
  appended to a file next to the store (``emergency-stops.journal``, one JSON line, fsynced; stderr and the
  log when even that fails), and :meth:`EstopJournal.replay` stores it at the next start: the latch holds
  and the event is recorded.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable
from urllib.parse import quote

from sqlalchemy import Engine, event, update
from sqlalchemy.exc import SQLAlchemyError

from app.store.db import sqlite_path

log = logging.getLogger("rehab.store")

#: The journal's file name, in the directory of the SQLite file (or the data directory).
JOURNAL_NAME = "emergency-stops.journal"
#: How long a store probe's result (written and read back, or the failure) answers ``/health`` [s], counted
#: from when the probe began.
PROBE_REUSE_S = 1.0


class StoreLost(SQLAlchemyError):
    """The SQLite file this process opened was deleted or replaced (HTTP 503; nothing is written)."""


def _identity(path: Path) -> tuple[int, int] | None:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return st.st_dev, st.st_ino


class StoreGuard:
    """See the module docstring. ``engine``: the process's engine (its URL names the file); ``identity``: the
    file's (device, inode) as the service opened it (default: as it is now)."""

    def __init__(self, engine: Engine, identity: tuple[int, int] | None = None) -> None:
        self.path = sqlite_path(str(engine.url))
        if identity is None and self.path is not None:
            identity = _identity(self.path)
        self.identity = (int(identity[0]), int(identity[1])) if identity is not None else None
        #: why the store was given up (sticky), or ``None``
        self.lost: str | None = None
        self._probe_lock = threading.Lock()
        self._probed: tuple[float, str | None] | None = None  # (when the last probe began, its result)

    def check(self) -> str | None:
        """``None`` while the file is the one opened at start; else (and from then on) the reason."""
        if self.lost is None and self.path is not None:
            now = _identity(self.path)
            if now != self.identity:
                self.lost = (
                    f"the database file {self.path} was {'deleted' if now is None else 'replaced'} "
                    "while the service ran; it accepts no more writes: restart it (rehab serve) on the "
                    "right file, or restore the file from a backup"
                )
                log.critical("%s", self.lost)
        return self.lost

    def install(self, sessionmaker: Any, engine: Engine | None = None) -> None:
        """Refuse every commit of ``sessionmaker``'s sessions, and every new connection of ``engine`` (default:
        the sessionmaker's), once :meth:`check` fails; open the file without ever creating it."""

        def _before_commit(_session: Any) -> None:
            reason = self.check()
            if reason is not None:
                raise StoreLost(reason)

        event.listen(sessionmaker, "before_commit", _before_commit)
        engine = engine if engine is not None else sessionmaker.kw.get("bind")
        if self.path is not None and engine is not None:
            event.listen(engine, "do_connect", self._connect)

    def _connect(self, _dialect: Any, _record: Any, cargs: list[Any], cparams: dict[str, Any]) -> None:
        reason = self.check()
        if reason is not None:
            raise StoreLost(reason)
        # mode=rw: a file deleted in between fails to open instead of coming back empty
        cargs[0] = f"file:{quote(str(cargs[0]))}?mode=rw"
        cparams["uri"] = True

    def probe(self, sessionmaker: Callable[[], Any], name: str, pid: int) -> str | None:
        """``/health``'s check: ``None`` when the store is the right one and takes a write that reads back.
        The file's identity is checked at every call; the write and read are done at most once per
        :data:`PROBE_REUSE_S` (concurrent callers wait for the one under way and share its result)."""
        reason = self.check()
        if reason is not None:
            return reason
        with self._probe_lock:
            now = time.monotonic()
            if self._probed is not None and now - self._probed[0] < PROBE_REUSE_S:
                return self._probed[1]
            result = self._write_and_read(sessionmaker, name, pid)
            self._probed = (now, result)
            return result

    def _write_and_read(self, sessionmaker: Callable[[], Any], name: str, pid: int) -> str | None:
        from app.store.models import ServiceProcess, utcnow

        try:
            with sessionmaker() as db:
                beat = utcnow()
                db.execute(
                    update(ServiceProcess)
                    .where(ServiceProcess.name == name, ServiceProcess.pid == pid)
                    .values(heartbeat_at=beat)
                )
                db.commit()
                row = db.get(ServiceProcess, name, populate_existing=True)
                # (a later beat is the housekeeper's, written in between: the store kept ours and then that)
                if row is None or row.pid != pid or row.heartbeat_at < beat:
                    return f"the store did not keep this process's heartbeat row ({name}): another store?"
        except SQLAlchemyError as exc:
            return f"the store cannot be written: {store_error_text(exc)}"
        return None


def store_error_text(exc: BaseException) -> str:
    """A database error in one line a person can act on (the driver's own message, then the likely cause)."""
    if isinstance(exc, StoreLost):
        return str(exc)
    orig = getattr(exc, "orig", None) or exc
    text = " ".join(str(orig).split())[:300]
    low = text.lower()
    if "full" in low or "no space" in low:
        hint = "the disk holding the store is full: free space, then retry"
    elif "readonly" in low or "read-only" in low or "permission" in low:
        hint = "the store is read-only: check the data directory's permissions and mount"
    elif "disk i/o" in low or "malformed" in low:
        hint = "the store's disk failed or its file is damaged: check the disk, restore from a backup"
    elif "locked" in low or "busy" in low:
        hint = "the store is busy: retry"
    else:
        hint = "the database does not answer: check it and retry"
    return f"{hint} ({text})"


class EstopJournal:
    """Emergency stops the store did not take, kept next to it until the next start stores them.

    The file's space is reserved at start (:attr:`RESERVE` bytes of NULs, ``posix_fallocate``): on the full
    disk that made the store fail, a stop is still written, into the reserved bytes. Lines end at the first
    NUL.
    """

    #: Bytes reserved for the journal (about 200 stops).
    RESERVE = 64 * 1024

    def __init__(self, engine: Engine, data_dir: Path) -> None:
        path = sqlite_path(str(engine.url))
        self.path = (path.parent if path is not None else Path(data_dir)) / JOURNAL_NAME

    def reserve(self) -> None:
        """Make sure the journal's space is allocated (at start, while the disk has room)."""
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
            try:
                if os.fstat(fd).st_size < self.RESERVE:
                    os.posix_fallocate(fd, 0, self.RESERVE)
            finally:
                os.close(fd)
        except OSError as exc:
            log.error("could not reserve space for the emergency-stop journal %s: %s", self.path, exc)

    def _text(self) -> str:
        return self.path.read_bytes().split(b"\0", 1)[0].decode("utf-8", "replace") if self.path.exists() else ""

    def append(self, entry: dict[str, Any]) -> str:
        """Journal one stop (fsynced); where it went, in words (the file, or stderr and the log)."""
        line = json.dumps({"wall": time.time(), **entry}, sort_keys=True)
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)  # API workers share the file
                end = len(self._text().encode())
                os.pwrite(fd, (line + "\n").encode(), end)
                os.fsync(fd)
            finally:
                os.close(fd)
            return f"journaled in {self.path}; it is stored at the service's next start"
        except OSError as exc:
            log.critical("EMERGENCY STOP NOT STORED AND NOT JOURNALED (%s): %s", exc, line)
            print(f"rehab: EMERGENCY STOP NOT STORED AND NOT JOURNALED ({exc}): {line}", file=sys.stderr, flush=True)
            return f"could not be journaled either ({exc}): written to the service's log and stderr"

    def replay(self, sessionmaker: Callable[[], Any]) -> int:
        """Store the journaled stops (latched, their event recorded), then set the journal aside; how many."""
        lines = self._text().splitlines()
        if not lines:
            return 0
        from app.store import crud
        from app.store.models import Session

        done = 0
        with sessionmaker() as db:
            for raw in lines:
                try:
                    e = json.loads(raw)
                    sid = int(e["session_id"])
                except (ValueError, KeyError, TypeError):
                    log.error("unreadable line in %s, kept: %r", self.path, raw[:200])
                    continue
                s = db.get(Session, sid)
                if s is None:
                    continue
                reason = str(e.get("reason") or "emergency stop")
                crud.latch_emergency_stop(db, sid, reason)
                # whatever happened since (the session was interrupted when its lease lapsed): the latch holds
                db.execute(update(Session).where(Session.id == sid).values(estop_latched=True))
                when = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(float(e.get("wall", 0))))
                crud.add_event(
                    db,
                    sid,
                    "state",
                    f"EMERGENCY STOP by {e.get('username', '?')}: "
                    f"{e.get('user_reason') or reason} (at {when} UTC; the store could not take it "
                    "then: stored from the journal at the next start)",
                    cause="emergency_stop",
                    user_id=e.get("user_id"),
                    data={"journal": True, "wall": e.get("wall")},
                    commit=False,
                )
                done += 1
            db.commit()
        self.path.rename(self.path.with_name(f"{JOURNAL_NAME}.replayed-{int(time.time())}"))
        log.warning("stored %d emergency stop(s) from %s", done, self.path)
        return done
