"""A tiny in-process publish/subscribe "state bus" between the runners and their watchers.

The session runner publishes the latest state of its session (and events) with
:meth:`StateBus.publish`; that call never blocks on a subscriber: every
subscription keeps only the *latest* state plus a bounded queue of events, so
a slow or stalled watcher (a browser, the viser viewer) loses old messages
instead of slowing the control loop.

Subscribers call :meth:`StateBus.subscribe` with a session id (or ``None`` for
every session) and read with :meth:`Subscription.latest` / :meth:`Subscription.events`
(polling) or wait with :meth:`Subscription.wait`. Messages are plain dicts:

* ``{"type": "state", "session_id", "t", "state", "q", "q_ref", "qd", "tau",
  "error", "clinical_deg", "clinical_ref_deg", "repetitions", ...}`` (SI units)
* ``{"type": "event", "session_id", "kind", "cause", "message", "t", "data"}``
* ``{"type": "status", "session_id", "state"}`` on every state change
* ``{"type": "session", "session_id", "action": "created"|"ended", ...}`` for
  a new or finished live session (carries the patient's leg parameters)
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Callable

from app.live.messages import Message


class Subscription:
    """One watcher's mailbox: the latest state per session and recent other messages."""

    def __init__(self, bus: "StateBus", session_id: int | None, max_events: int = 1000) -> None:
        self.bus = bus
        self.session_id = session_id
        self._latest: dict[int, Message] = {}
        self._events: deque[Message] = deque(maxlen=max_events)
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._seq = 0
        self.dropped = 0
        self.closed = False

    def _push(self, msg: Message) -> None:
        with self._lock:
            if msg.get("type") == "state":
                self._latest[int(msg.get("session_id", 0))] = msg
            else:
                if len(self._events) == self._events.maxlen:
                    self.dropped += 1
                self._events.append(msg)
            self._seq += 1
            self._cond.notify_all()

    def latest(self, session_id: int | None = None) -> Message | None:
        """Latest state message (of ``session_id``, or of this subscription's session)."""
        sid = session_id if session_id is not None else self.session_id
        with self._lock:
            if sid is None:
                return max(self._latest.values(), key=lambda m: m.get("wall", 0), default=None)
            return self._latest.get(int(sid))

    def latest_all(self) -> dict[int, Message]:
        """Latest state of every session seen."""
        with self._lock:
            return dict(self._latest)

    def events(self) -> list[Message]:
        """Take every queued non-state message."""
        with self._lock:
            out = list(self._events)
            self._events.clear()
            return out

    def wait(self, timeout: float, seen: int = -1) -> int:
        """Block up to ``timeout`` s until something newer than ``seen`` arrives; returns the sequence number."""
        with self._cond:
            if self._seq == seen:
                self._cond.wait(timeout)
            return self._seq

    def close(self) -> None:
        """Stop receiving."""
        self.closed = True
        self.bus._remove(self)


class StateBus:
    """Fan-out of runner messages to subscriptions; ``publish`` never blocks on a subscriber."""

    def __init__(self) -> None:
        self._subs: list[Subscription] = []
        self._lock = threading.Lock()
        self._last: dict[int, Message] = {}
        self._callbacks: list[Callable[[Message], None]] = []

    def subscribe(self, session_id: int | None = None) -> Subscription:
        """A new subscription; it starts with the latest known state (a late joiner sees the present)."""
        sub = Subscription(self, session_id)
        with self._lock:
            self._subs.append(sub)
            last = [m for sid, m in self._last.items() if session_id is None or sid == session_id]
        for m in last:
            sub._push(m)
        return sub

    def add_callback(self, fn: Callable[[Message], None]) -> None:
        """Call ``fn(message)`` synchronously on publish; it must be fast and never block."""
        with self._lock:
            self._callbacks.append(fn)

    def _remove(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    def publish(self, msg: Message) -> None:
        """Deliver ``msg`` (must carry ``session_id``) to every interested subscription."""
        sid = msg.get("session_id")
        with self._lock:
            if msg.get("type") == "state" and sid is not None:
                self._last[int(sid)] = msg
            subs = [s for s in self._subs if s.session_id is None or s.session_id == sid]
            cbs = list(self._callbacks)
        for s in subs:
            s._push(msg)
        for fn in cbs:
            try:
                fn(msg)
            except Exception:  # noqa: BLE001 - a watcher's bug must not reach the control loop
                pass

    def forget(self, session_id: int) -> None:
        """Drop the cached latest state of a finished session."""
        with self._lock:
            self._last.pop(int(session_id), None)

    def last_state(self, session_id: int) -> Message | None:
        """Most recent state published for ``session_id``."""
        with self._lock:
            return self._last.get(int(session_id))

    @property
    def subscriber_count(self) -> int:
        """Number of live subscriptions."""
        with self._lock:
            return len(self._subs)
