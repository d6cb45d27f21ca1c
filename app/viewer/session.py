"""Live sessions as the viewer sees them: a feed per session, filled from the state bus.

:class:`SessionFeed` is the viewer's copy of one live session: the latest
state, a rolling 10 s history (one row per state message the runner
published, i.e. at the runner's 50 Hz tick), the safety trip if any, and the
patient's leg for drawing (from the ``info`` every state message carries,
:mod:`app.live.messages`). :class:`Feeds` keeps them all; the render thread
calls :meth:`Feeds.poll` once per frame, which only *reads* a bus
subscription (the runner's ``publish`` never waits for the viewer; a viewer
that falls behind loses intermediate states, never the latest one). A
session whose runner has not published for ``STALE_S`` is over (its runner
may live in another process: the viewer knows it only by its messages).
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from app.viewer.geometry import LegGeometry
from app.viewer.plots import RollingHistory
from app.vocabulary import CONTROLLER_LABELS, FINAL_STATES, MODE_LABELS, STATE_LABELS
from core.params import LegParams

#: history columns: q (3) | q_ref (3) | tau (3) | error (3)
WIDTH = 12
KEEP_ENDED = 20
#: A session whose runner published nothing for this long is over [s] (a live runner publishes every tick).
STALE_S = 2.0
#: What the runner's mode means to the person watching (the session's own state words where they exist).
MODE_WORDS = {
    "running": "running",
    "paused": "paused",
    "stopping": "stopping (controlled stop)",
    "halted": "drive cut",
    "done": "finishing",
}


def _arr(v: Any) -> np.ndarray:
    return np.array([np.nan if x is None else float(x) for x in (v or [np.nan] * 3)], dtype=float)


class SessionFeed:
    """What the viewer knows of one session."""

    def __init__(
        self, sid: int, info: dict[str, Any] | None = None, params: LegParams | None = None, window_s: float = 10.0
    ) -> None:
        self.sid = sid
        self.info: dict[str, Any] = dict(info or {})
        self.params = params
        self.geometry = LegGeometry.from_info(self.info, params)
        self.history = RollingHistory(WIDTH, capacity=int(window_s * 60 * 1.5) + 64)
        self.window_s = window_s
        self.latest: dict[str, Any] | None = None
        self.state = "running"
        #: the session's own state (app.live.states) as the messages tell it: status messages of the API
        #: (paused, stopped, aborted...), the runner's state events (completed, interrupted) and its trips
        self.session_state: str | None = None
        self.trip: dict[str, Any] | None = None
        self.events: list[dict[str, Any]] = []
        self.ended = False
        self.version = 0
        self.info_version = 0
        self.created = time.monotonic()
        self.updated = self.created

    def set_info(self, info: dict[str, Any], params: LegParams | None = None) -> None:
        changed = False
        for k in ("patient", "controller", "plant", "exercise_type", "lengths_m", "station"):
            if k in info and info[k] != self.info.get(k):
                self.info[k] = info[k]
                changed = True
        if params is not None and self.params is None:
            self.params = params
            changed = True
        if changed:
            self.geometry = LegGeometry.from_info(self.info, self.params)
            self.info_version += 1
            self.version += 1

    def ingest_state(self, msg: dict[str, Any]) -> bool:
        t = msg.get("t")
        if t is None:
            return False
        t = float(t)
        same = self.latest is not None and self.latest.get("t") == t and self.latest.get("state") == msg.get("state")
        self.latest = msg
        if not self.ended:
            self.state = str(msg.get("state", self.state))
        if "patient" in msg:
            self.set_info(msg)
        elif isinstance(msg.get("info"), dict):
            self.set_info(msg["info"])
        if same:
            return False
        if t < self.history.last_t:  # time went backwards: a new run under this id
            self.history.clear()
        q, qr, tau, err = (_arr(msg.get(k)) for k in ("q", "q_ref", "tau", "error"))
        self.history.append(t, np.concatenate([q, qr, tau, err]))
        self.version += 1
        self.updated = time.monotonic()
        return True

    def mark_ended(self) -> None:
        self.ended = True
        self.state = "ended"
        self.version += 1

    def display_state(self) -> str:
        """The state in words: the session's (completed, ended by the therapist, stopped for safety...) once it
        is known or the runner has finished, else what the runner is doing."""
        if self.session_state in FINAL_STATES:
            return STATE_LABELS[self.session_state]
        if self.ended:
            return STATE_LABELS["aborted"] if self.trip is not None else "ended"
        return MODE_WORDS.get(self.state, self.state)

    def _learn_state(self, state: Any) -> None:
        if isinstance(state, str) and state in STATE_LABELS and self.session_state not in FINAL_STATES:
            self.session_state = state

    def ingest_event(self, msg: dict[str, Any]) -> None:
        kind = msg.get("kind")
        typ = msg.get("type")
        if typ == "event":
            self.events.append(msg)
            del self.events[:-8]
            if kind == "state":
                self._learn_state((msg.get("data") or {}).get("state"))
            if kind == "safety" and self.trip is None:
                self.trip = {
                    "cause": msg.get("cause"),
                    "message": msg.get("message"),
                    "t": msg.get("t"),
                    "clinical_message": (msg.get("data") or {}).get("clinical_message"),
                }
            if kind == "safety" and msg.get("cause") != "reset":
                self._learn_state("aborted")
        elif typ == "status":
            st = msg.get("state")
            self._learn_state(st)
            if st == "ended":
                self.ended = True
                self.state = "ended"
                if msg.get("trip") and self.trip is None:
                    tr = msg["trip"]
                    self.trip = {"cause": tr.get("cause"), "message": tr.get("message"), "t": tr.get("t")}
            elif st:
                self.state = str(st)
        elif typ == "session" and msg.get("action") == "ended":
            self.ended = True
            self.state = "ended"
        self.version += 1

    def window(self) -> tuple[np.ndarray, np.ndarray]:
        return self.history.window(self.window_s)

    def label(self) -> str:
        p = self.info.get("patient") or {}
        bits = [f"Session {self.sid}"]
        if p.get("code"):
            bits.append(str(p["code"]))
        if self.info.get("mode") not in (None, "passive"):
            bits.append(MODE_LABELS.get(self.info["mode"], str(self.info["mode"])))
        elif self.info.get("controller"):
            bits.append(CONTROLLER_LABELS.get(self.info["controller"], str(self.info["controller"])))
        if self.ended:
            bits.append("ended")
        return " · ".join(bits)


class Feeds:
    """Every session feed, updated from one bus subscription (``bus.subscribe(None)``)."""

    def __init__(self, bus: Any | None, window_s: float = 10.0) -> None:
        self.bus = bus
        self.window_s = window_s
        self.sub = bus.subscribe(None) if bus is not None else None
        self.feeds: dict[int, SessionFeed] = {}
        self.lock = threading.Lock()
        self.list_version = 0
        self._gone: set[int] = set()  # ended feeds dropped from the list (their last state stays on the bus)
        self._next_check = 0.0

    def close(self) -> None:
        if self.sub is not None:
            self.sub.close()

    def _feed(self, sid: int, info: dict[str, Any] | None = None) -> SessionFeed:
        f = self.feeds.get(sid)
        if f is None:
            f = SessionFeed(sid, info, None, self.window_s)
            self.feeds[sid] = f
            self._trim()
            self.list_version += 1
        return f

    def _trim(self) -> None:
        ended = sorted((f for f in self.feeds.values() if f.ended), key=lambda f: f.created)
        for f in ended[:-KEEP_ENDED] if len(ended) > KEEP_ENDED else []:
            del self.feeds[f.sid]
            self._gone.add(f.sid)

    def poll(self) -> bool:
        """Read the bus; returns whether any feed changed."""
        if self.sub is None:
            return False
        changed = False
        with self.lock:
            for ev in self.sub.events():
                sid = ev.get("session_id")
                if sid is None:
                    continue
                sid = int(sid)
                if ev.get("type") == "session" and ev.get("action") == "created":
                    self._gone.discard(sid)
                    f = self.feeds.get(sid)
                    if f is not None and f.ended:  # a new run reuses nothing of an old one
                        del self.feeds[sid]
                    f = self._feed(sid, ev)
                    f.set_info(ev)
                    self.list_version += 1
                elif sid in self._gone or sid not in self.feeds:
                    continue  # a feed begins with its runner's own messages (they carry the leg to draw)
                else:
                    f = self.feeds[sid]
                    was = f.ended
                    f.ingest_event(ev)
                    if f.ended != was:
                        self.list_version += 1
                        self._trim()
                changed = True
            wall = time.time()
            for sid, msg in self.sub.latest_all().items():
                sid = int(sid)
                if sid in self._gone:
                    continue
                f = self.feeds.get(sid)
                if f is None:
                    f = self._feed(sid, msg.get("info") if isinstance(msg.get("info"), dict) else msg)
                    if wall - float(msg.get("wall") or 0.0) > STALE_S:
                        f.mark_ended()  # a state left on the bus by a session that is over
                if f.ingest_state(msg):
                    changed = True
            now = time.monotonic()
            if now >= self._next_check:
                # a runner that went away without an "ended" message reaching us: its session is over
                self._next_check = now + 0.5
                for f in self.feeds.values():
                    if not f.ended and now - f.updated > STALE_S:
                        f.mark_ended()
                        self.list_version += 1
                        changed = True
        return changed

    def options(self) -> list[tuple[int, str]]:
        with self.lock:
            live = sorted((f for f in self.feeds.values()), key=lambda f: (f.ended, -f.sid))
            return [(f.sid, f.label()) for f in live]

    def newest_live(self) -> int | None:
        with self.lock:
            live = [f.sid for f in self.feeds.values() if not f.ended]
            return max(live) if live else None

    def get(self, sid: int) -> SessionFeed | None:
        with self.lock:
            return self.feeds.get(int(sid))
