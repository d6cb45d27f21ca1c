"""A runner's inbox: the commands for its session, from its station's pipe and from the store, and the
session's state in the store.

Commands reach a runner two ways:

* from an API in its station's own process, over the **control pipe** the
  station started it with: at once, and even when the store cannot be
  written (a full disk must not keep an emergency stop from the drive);
* from any API process, as rows of ``session_commands``
  (:mod:`app.store.commands`): the :class:`Mailbox` reads them every
  ``REHAB_COMMAND_POLL_S`` (20 ms) on SQLite, or when ``NOTIFY`` wakes it on
  PostgreSQL.

A command written to the store and also sent over the pipe carries the same
id, so the runner acts on it once. The session's state in the store is
authoritative: if it is final while the runner still drives the leg (an
emergency stop or a stop written by another process, an interruption after
the lease expired), the runner learns it here even without a command. The
control pipe closing means the station process has gone.
"""

from __future__ import annotations

import json
import logging
import multiprocessing.connection
import threading
import time
from typing import Any, Callable

from sqlalchemy import Engine

from app.store import commands

log = logging.getLogger("rehab.mailbox")

_COMMANDS_SQL = (
    "SELECT id, kind, args, user_id, wall FROM session_commands "
    "WHERE session_id = {p} AND id > {p} AND station IS NULL ORDER BY id"
)
_STATE_SQL = "SELECT state, estop_latched, end_reason, supervised, supervision_wall FROM sessions WHERE id = {p}"


class Mailbox(threading.Thread):
    """Delivers a session's commands and store state to its runner (see the module docstring)."""

    def __init__(
        self,
        sid: int,
        engine: Engine,
        *,
        after_id: int,
        control: Any | None,
        deliver: Callable[[list[dict[str, Any]], dict[str, Any] | None], None],
        station_gone: Callable[[], None],
        poll_s: float,
    ) -> None:
        super().__init__(name=f"rehab-mailbox-{sid}", daemon=True)
        self.sid = sid
        self.engine = engine
        self.after_id = after_id
        self.control = control
        self.deliver = deliver
        self.station_gone = station_gone
        self.pg = engine.dialect.name == "postgresql"
        self.poll_s = max(poll_s, 0.1) if self.pg else poll_s
        mark = "%s" if self.pg else "?"
        self._cmd_sql = _COMMANDS_SQL.format(p=mark)
        self._state_sql = _STATE_SQL.format(p=mark)
        self._raw: Any = None
        self._halt = threading.Event()
        self.failures = 0

    def stop(self) -> None:
        self._halt.set()

    # ------------------------------------------------------------------ the store
    def _cursor(self) -> Any:
        if self._raw is None:
            self._raw = self.engine.raw_connection()
            if self.pg:
                self._raw.driver_connection.autocommit = True
        return self._raw.cursor()

    def check(self) -> None:
        """Read new commands and the session's state from the store once, and deliver them."""
        try:
            cur = self._cursor()
            try:
                cur.execute(self._cmd_sql, (self.sid, self.after_id))
                rows = cur.fetchall()
                cur.execute(self._state_sql, (self.sid,))
                row = cur.fetchone()
            finally:
                cur.close()
            if not self.pg:
                self._raw.rollback()  # end the read (SQLite keeps no snapshot open between polls)
        except Exception:
            if self._raw is not None:
                try:
                    self._raw.invalidate()
                except Exception:  # noqa: BLE001
                    pass
                self._raw = None
            raise
        cmds = []
        for cid, kind, args, user_id, wall in rows:
            if isinstance(args, str):
                args = json.loads(args) if args else {}
            cmds.append(
                {"id": int(cid), "kind": kind, "args": dict(args or {}), "user_id": user_id, "wall": float(wall)}
            )
        if cmds:
            self.after_id = cmds[-1]["id"]
        state = (
            None
            if row is None
            else {
                "state": row[0],
                "estop_latched": bool(row[1]),
                "end_reason": row[2],
                "supervised": bool(row[3]),
                "supervision_wall": None if row[4] is None else float(row[4]),
            }
        )
        self.deliver(cmds, state)

    # ------------------------------------------------------------------ the pipe
    def _read_pipe(self) -> None:
        cmds = []
        try:
            while self.control.poll():
                cmds.append(self.control.recv())
        except (EOFError, OSError):
            self.control = None
            self.station_gone()
        if cmds:
            self.deliver(cmds, None)

    def run(self) -> None:
        from app.store.notify import Listener

        listener = Listener(self.engine, [commands.SESSION_CHANNEL]) if self.pg else None
        next_poll = 0.0
        try:
            while not self._halt.is_set():
                now = time.monotonic()
                if now >= next_poll:
                    next_poll = now + self.poll_s
                    try:
                        self.check()
                        self.failures = 0
                    except Exception:  # noqa: BLE001 - the store is busy or down: the lease decides what that means
                        self.failures += 1
                        log.warning("session %s: could not read commands", self.sid, exc_info=self.failures == 1)
                timeout = max(0.0, next_poll - time.monotonic())
                # wait for the pipe, a NOTIFY (PostgreSQL) or the next poll, whichever comes first
                waitables: list[Any] = [self.control] if self.control is not None else []
                fd = listener.fileno() if listener is not None else None
                if fd is not None:
                    waitables.append(fd)
                if not waitables:
                    self._halt.wait(timeout)
                    continue
                ready = multiprocessing.connection.wait(waitables, timeout)
                if self.control is not None and self.control in ready:
                    self._read_pipe()
                if fd is not None and fd in ready:
                    listener.wait(0.0)  # take the notification(s) off the connection ...
                    next_poll = 0.0  # ... and look in the store now (a command for some session)
        finally:
            if listener is not None:
                listener.close()
            if self._raw is not None:
                self._raw.close()
