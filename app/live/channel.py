"""How a runner's live messages (``app.live.messages``) reach every service process.

A runner publishes its messages two ways, neither of which blocks its loop:

* the loop itself writes every tick's state and every event to its
  station's pipe (:class:`StationLink`, never blocking). The station
  republishes them on its bus, so the telemetry WebSocket and the viewer of
  the same process see them at once.
* :class:`StorePublisher`, a thread subscribed to the runner's own
  :class:`app.live.bus.StateBus`, forwards them to the other service processes through
  the store: ``NOTIFY`` on PostgreSQL, rows of the ``live_outbox`` table on
  SQLite. States are thinned to ``REHAB_STORE_TELEMETRY_HZ``; events all go.
  It only does so while another process with the API role is registered
  (``service_processes``), so a lone ``rehab serve`` writes nothing extra.

On the API side, :class:`StoreSubscriber` receives them (``LISTEN``, or a
poll of the outbox every ``REHAB_OUTBOX_POLL_S``) and republishes them on
that process's bus, except for sessions its own station runs (those arrive
by pipe already).
"""

from __future__ import annotations

import logging
import select as io_select
import threading
import time
from collections import deque
from multiprocessing.reduction import ForkingPickler
from typing import Any, Callable

from sqlalchemy import Engine, delete, func, insert, select

from app.live.bus import StateBus
from app.live.messages import clip_text, decode, encode
from app.store import leases
from app.store.models import LiveMessage
from app.store.notify import Listener

log = logging.getLogger("rehab.channel")

#: PostgreSQL channel of live messages (the payload is the message's JSON).
LIVE_CHANNEL = "rehab_live"
#: Outbox rows older than this are deleted [s] (a subscriber that falls further behind skips them).
OUTBOX_KEEP_S = 10.0
#: Largest message written to a station pipe in one piece (PIPE_BUF on Linux, less the 4-byte length header).
PIPE_MESSAGE_MAX = 4096 - 4


class StationLink:
    """The runner's end of its station's telemetry pipe, written from the control loop without ever blocking.

    A pipe whose buffer has a free page accepts a write of up to ``PIPE_BUF`` bytes whole and at once
    (POSIX), so the loop sends a message only when ``select`` says the pipe is writable; otherwise the
    station is behind: the newest state replaces the one waiting, events wait (up to ``max_events``).
    """

    def __init__(self, conn: Any, max_events: int = 2000) -> None:
        self.conn = conn
        self.fd = conn.fileno()
        self.events: deque[dict[str, Any]] = deque(maxlen=max_events)
        self.state: dict[str, Any] | None = None
        self.lost = False
        self.sent = 0

    def event(self, msg: dict[str, Any]) -> None:
        self.events.append(msg)

    def latest(self, msg: dict[str, Any]) -> None:
        self.state = msg

    def flush(self) -> None:
        """Send what the pipe takes now, events first."""
        while not self.lost and (self.events or self.state is not None):
            if not io_select.select([], [self.fd], [], 0)[1]:
                return
            msg = self.events[0] if self.events else self.state
            buf = ForkingPickler.dumps(clip_text(msg))
            if len(buf) > PIPE_MESSAGE_MAX:
                buf = ForkingPickler.dumps(clip_text({**msg, "data": None, "message": str(msg.get("message"))[:500]}))
            try:
                self.conn.send_bytes(buf)
            except OSError:
                self.lost = True
                return
            self.sent += 1
            if self.events:
                self.events.popleft()
            else:
                self.state = None


class StorePublisher(threading.Thread):
    """Forwards a bus's messages to other service processes through the store (see the module docstring)."""

    def __init__(
        self,
        bus: StateBus,
        engine: Engine,
        sessionmaker: Callable[[], Any],
        *,
        own_process: str,
        rate_hz: float,
        stale_s: float,
        name: str = "rehab-store-publisher",
    ) -> None:
        super().__init__(name=name, daemon=True)
        self.sub = bus.subscribe(None)
        self.engine = engine
        self.sm = sessionmaker
        self.own = own_process
        self.period = 1.0 / rate_hz
        self.stale_s = stale_s
        self.pg = engine.dialect.name == "postgresql"
        self._halt = threading.Event()
        self._audience_at = 0.0
        self._audience = False
        self._purged_at = 0.0
        self._raw: Any = None
        self.sent = 0
        self.errors = 0

    def stop(self) -> None:
        self._halt.set()
        self.join(timeout=5)

    def _has_audience(self) -> bool:
        now = time.monotonic()
        if now - self._audience_at > 1.0:
            self._audience_at = now
            try:
                with self.sm() as db:
                    self._audience = any(p.name != self.own for p in leases.live_processes(db, self.stale_s, "api"))
            except Exception:  # noqa: BLE001 - the store is busy or down: keep the last answer
                log.debug("audience check failed", exc_info=True)
        return self._audience

    def _send(self, msgs: list[dict]) -> None:
        if not msgs:
            return
        if self.pg:
            if self._raw is None:
                self._raw = self.engine.raw_connection()
                self._raw.driver_connection.autocommit = True
            conn = self._raw.driver_connection
            for m in msgs:
                conn.execute("SELECT pg_notify(%s, %s)", (LIVE_CHANNEL, encode(m)))
        else:
            wall = time.time()
            with self.engine.begin() as conn:
                conn.execute(
                    insert(LiveMessage),
                    [{"session_id": int(m["session_id"]), "wall": wall, "payload": encode(m)} for m in msgs],
                )
                if time.monotonic() - self._purged_at > 2.0:
                    self._purged_at = time.monotonic()
                    conn.execute(delete(LiveMessage).where(LiveMessage.wall < wall - OUTBOX_KEEP_S))
        self.sent += len(msgs)

    def run(self) -> None:
        seq, last, next_state = -1, None, 0.0
        try:
            while not self._halt.is_set():
                if not self._has_audience():
                    self._halt.wait(1.0)  # nobody else listens: look again in a second
                    self.sub.events()  # (the store has every event; the newest state will go)
                    continue
                seq = self.sub.wait(self.period, seq)
                events = self.sub.events()
                out = list(events)
                st = self.sub.latest()
                now = time.monotonic()
                if st is not None and st is not last and now >= next_state:
                    out.append(st)
                    last, next_state = st, now + self.period
                try:
                    self._send(out)
                except Exception:  # noqa: BLE001 - telemetry for other processes is best effort; the store has the record
                    self.errors += 1
                    log.warning("could not publish live messages through the store", exc_info=True)
                    if self._raw is not None:
                        self._raw.invalidate()
                        self._raw = None
                    time.sleep(0.5)
                if self._halt.is_set():
                    return
        finally:
            self.sub.close()
            if self._raw is not None:
                self._raw.close()


class StoreSubscriber(threading.Thread):
    """Republishes live messages from other processes on this process's bus (see the module docstring)."""

    def __init__(
        self,
        bus: StateBus,
        engine: Engine,
        *,
        skip: Callable[[int], bool] = lambda sid: False,
        poll_s: float = 0.05,
        name: str = "rehab-store-subscriber",
    ) -> None:
        super().__init__(name=name, daemon=True)
        self.bus = bus
        self.engine = engine
        self.skip = skip
        self.poll_s = poll_s
        self.pg = engine.dialect.name == "postgresql"
        self._halt = threading.Event()
        self.received = 0

    def stop(self) -> None:
        self._halt.set()
        self.join(timeout=5)

    def _deliver(self, payload: str) -> None:
        try:
            msg = decode(payload)
        except ValueError:
            return
        if not self.skip(int(msg["session_id"])):
            self.received += 1
            self.bus.publish(msg)

    def run(self) -> None:
        if self.pg:
            listener = Listener(self.engine, [LIVE_CHANNEL])
            try:
                while not self._halt.is_set():
                    for _, payload in listener.wait(0.5):
                        self._deliver(payload)
            finally:
                listener.close()
            return
        last = None
        while not self._halt.wait(self.poll_s):
            try:
                with self.engine.connect() as conn:
                    if last is None:
                        last = int(conn.execute(select(func.coalesce(func.max(LiveMessage.id), 0))).scalar() or 0)
                        continue
                    rows = conn.execute(
                        select(LiveMessage.id, LiveMessage.payload)
                        .where(LiveMessage.id > last)
                        .order_by(LiveMessage.id)
                        .limit(2000)
                    ).all()
            except Exception:  # noqa: BLE001 - the store is busy: try again next poll
                log.debug("outbox poll failed", exc_info=True)
                continue
            for rid, payload in rows:
                last = rid
                self._deliver(payload)
