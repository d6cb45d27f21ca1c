"""A station: the service process that owns live sessions and runs one runner process for each.

``rehab serve`` is a station unless it runs with ``--role api``. The
:class:`Station`

* **launches** a runner process (:func:`app.live.runner.run_session`) for
  every ``start`` command addressed to it in the store (any API process may
  have written it). Runners are forked from a ``multiprocessing`` forkserver
  that imported the project and compiled its kernels once
  (``app.live.preload``): a runner starts in about 10 ms and shares most of
  its memory with the others (measured: 8 ms and 48 MB PSS per runner, against
  0.9 s and 184 MB for a freshly spawned interpreter);
* **relays** each runner's live messages, which arrive over a pipe, to this
  process's :class:`app.live.bus.StateBus` (the telemetry WebSocket and the
  viewer of this process read that bus), and hands the runner the commands
  of the API in its own process over a second pipe (:meth:`Station.send`),
  at once and even when the store cannot be written;
* **supervises** them: a runner process that ends while its session is live
  (killed, crashed) is seen at once, through its process sentinel, and its
  session is marked *interrupted* with its samples kept; a runner whose loop
  stops beating for twice the watchdog time plus 1 s, or less, before its
  lease could lapse (:func:`hard_watchdog_s`: 2 s with the defaults; a hang
  the runner's own watchdog could not handle) is killed, and its session
  *aborted*: the station's watchdog cut the drive;
* on shutdown asks every runner to stop (SIGTERM: a controlled stop, then
  *interrupted*) and waits for them.

**Its runners must be prepared first.** The forkserver imports ``app.live.preload`` before it forks
anything: seconds when numba's cache holds the kernels, minutes when it compiles them (a fresh install, an
upgrade, measured 3.6 min on the 2-core machine). The station knows when that is over because it forks one
probe process (:func:`preloaded`) through the forkserver: :attr:`Station.runners` is ``preparing`` until the
probe has run, then ``ready``, or ``failed`` with the reason. It says so on stdout at start and when ready,
in ``/health`` and ``/stations`` (through its heartbeat row); a start asked of it before it is ready is
refused with the reason (:func:`runners_refusal`): the leg moves when the therapist asks, never minutes
later.

One process per session rather than one per station: the sessions of one
station do not share a GIL or a garbage collector, and a crash (numba code
can segfault) ends one session, not all of them.
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from sqlalchemy import Engine

from app.errors import Conflict, Unavailable
from app.live import states
from app.live.bus import StateBus
from app.store import commands, crud, leases
from app.store.models import utcnow
from app.store.notify import Listener

log = logging.getLogger("rehab.station")

#: The station kills a runner whose loop did not beat for twice the watchdog time plus this margin [s]
#: (the runner's own watchdog trips at once, records the trip and cuts the drive; this catches a process
#: that cannot even do that), or sooner: see :func:`hard_watchdog_s`.
HARD_WATCHDOG_MARGIN_S = 1.0
#: ... and at least this long before the hung runner's lease can lapse [s] (the station's supervision pass,
#: 0.1 s, and its kill and its write of the end fit in it; the reapers look every 0.5 s).
HARD_WATCHDOG_LEASE_MARGIN_S = 0.5


def hard_watchdog_s(settings: Any) -> float:
    """After how long without a beat of its loop the station kills a runner process [s].

    ``2 x REHAB_WATCHDOG_S + HARD_WATCHDOG_MARGIN_S``, but never later than
    ``REHAB_LEASE_S - REHAB_LEASE_RENEW_S - HARD_WATCHDOG_LEASE_MARGIN_S``: a hung runner renews nothing, and
    its last renewal may be one renewal interval older than its last beat, so its lease lapses as early as
    ``lease - renew`` after it. The station, which is alive and knows why, must end the session (aborted,
    with the watchdog's reason) and kill the process before any reaper may call the lease lapsed, mark the
    session interrupted for a dead station and let the store say that no drive can be on while the hung
    process still lives (measured with the defaults, 3 s against a lease lapsing 2.5-3 s after the last
    beat: one hung runner in three was interrupted by a reaper first). Never sooner than the watchdog
    time itself (the runner's own watchdog goes first); with a lease that short the lease may still lapse
    first. With the defaults (watchdog 1 s, lease 3 s, renewal 0.5 s): 2.0 s.
    """
    wd = float(settings.watchdog_s)
    before_lease = float(settings.lease_s) - float(settings.lease_renew_s) - HARD_WATCHDOG_LEASE_MARGIN_S
    return max(wd, min(2.0 * wd + HARD_WATCHDOG_MARGIN_S, before_lease))


#: Modules the forkserver imports (and kernels it compiles) before it forks any runner.
PRELOAD = ["app.live.preload"]
#: The relay drains the runners' pipes at most this often [s] (a batch per wake-up, not one per message).
RELAY_PERIOD_S = 0.01
#: The states of a station's runners (:attr:`Station.runners`, ``service_processes.runners``).
PREPARING, READY, FAILED = "preparing", "ready", "failed"
#: How long a client is told to wait before it asks a preparing station again [s] (``Retry-After``).
RETRY_PREPARING_S = 10


def announce(text: str) -> None:
    """A line for the person who started the service (stdout, at once)."""
    print(text, flush=True)


def preloaded() -> None:
    """The probe the station forks through its forkserver once: exit 0 when the forkserver imported every
    :data:`PRELOAD` module (its kernels are loaded), 1 when it did not (multiprocessing hides an
    ``ImportError`` of the preload)."""
    sys.exit(0 if all(m in sys.modules for m in PRELOAD) else 1)


def runners_refusal(
    station: str, state: str | None, for_s: float | None, detail: str | None = None
) -> Unavailable | None:
    """Why ``station``'s runners cannot start a session now, in a therapist's words (HTTP 503, with
    ``Retry-After`` while they are being prepared); ``None`` when they can (``ready``, or a state unknown: a
    station of an older version). One text for the API's refusal of a start, the station's own and
    ``/health``."""
    if state == PREPARING:
        so_far = f"{for_s:.0f} s so far; " if for_s is not None else ""
        return Unavailable(
            f"the robot is not ready yet: station {station!r} is still preparing its runner processes "
            f"({so_far}it loads the simulation kernels, which are compiled first after a fresh install "
            "or an upgrade: a few minutes). Nothing was started and the session is still scheduled: "
            "start it again in a minute",
            retry_after=RETRY_PREPARING_S,
        )
    if state == FAILED:
        return Unavailable(
            f"station {station!r} cannot run sessions: its runner processes could not be prepared "
            f"({detail or 'no reason given'}). Nothing was started; restart the station once the "
            "cause is fixed"
        )
    return None


def describe_exit(code: int | None) -> str:
    """A process exit code in words."""
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


@dataclass
class Child:
    """A runner process of this station."""

    sid: int
    process: Any
    conn: Any | None  #: our end of its telemetry pipe
    control: Any | None  #: our end of its command pipe
    heartbeat: Any  #: its loop's last beat (time.monotonic, shared memory)
    started: float = field(default_factory=time.monotonic)
    kill_reason: str | None = None  #: set when the station's own watchdog killed it


class Station:
    """Launches and supervises the runner processes of the sessions this process owns (module docstring)."""

    def __init__(
        self,
        settings: Any,
        engine: Engine,
        sessionmaker: Callable[[], Any],
        bus: StateBus,
        name: str,
        store_identity: tuple[int, int] | None = None,
    ) -> None:
        self.settings = settings
        #: the SQLite file's identity as this service opened it: each runner refuses any other file
        self.store_identity = store_identity
        self.engine = engine
        self.sm = sessionmaker
        self.bus = bus
        self.name = name
        self.children: dict[int, Child] = {}
        self._ended: set[int] = set()  # sessions whose runner process ended here
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._rfd, self._wfd = os.pipe()
        self._ctx = multiprocessing.get_context("forkserver")
        self._threads: list[threading.Thread] = []
        self.launched = 0
        #: set once the forkserver process exists (runners take its scheduling priority)
        self.spawned = threading.Event()
        #: set once the forkserver has loaded the kernels and forked (:attr:`runners` is ``ready``)
        self.ready = threading.Event()
        #: ``preparing``, ``ready`` or ``failed`` (see the module docstring); why it failed
        self.runners = PREPARING
        self.runners_detail: str | None = None
        self._prepare_t0 = time.monotonic()
        self.prepare_s: float | None = None
        #: live runners of this station, shared with them (each stretches its tick with it, see RELAY_PERIOD_S)
        self.count = self._ctx.Value("i", 0, lock=False)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "Station":
        """Start the forkserver (in the background: it compiles the kernels once) and the station's threads."""
        self._ctx.set_forkserver_preload(PRELOAD)
        for target, name in (
            (self._warm, "rehab-forkserver-warm"),
            (self._dispatch, "rehab-station-dispatch"),
            (self._supervise, "rehab-station-supervise"),
        ):
            th = threading.Thread(target=target, name=name, daemon=True)
            th.start()
            self._threads.append(th)
        return self

    def _warm(self) -> None:
        """Start the forkserver and wait, as long as it takes, until it can fork a runner (module docstring)."""
        from multiprocessing import forkserver

        self._prepare_t0 = time.monotonic()
        announce(
            f"station {self.name!r}: preparing the runner processes (loading the simulation kernels; after a "
            "fresh install or an upgrade they are compiled first, which takes a few minutes); sessions can "
            "start when they are ready"
        )
        try:
            try:
                forkserver.ensure_running()
            finally:
                self.spawned.set()
            probe = self._ctx.Process(target=preloaded, name="rehab-forkserver-probe")
            probe.start()  # returns once the forkserver has imported the preload and forked
            probe.join(60)
            if probe.exitcode != 0:
                raise RuntimeError(
                    f"its forkserver could not import {', '.join(PRELOAD)} (probe: "
                    f"{describe_exit(probe.exitcode)}); run `python -c 'import app.live.preload'` "
                    "to see why"
                )
        except Exception as exc:  # noqa: BLE001 - reported: the station refuses starts and says why
            self.runners_detail = (str(exc) or type(exc).__name__)[:240]
            if isinstance(exc, (EOFError, ConnectionError)):
                self.runners_detail = (
                    "its forkserver ended while it loaded the kernels (its traceback is in this "
                    f"service's output): {self.runners_detail}"
                )[:240]
            self.runners = FAILED
            log.error("station %s: the runner processes could not be prepared: %s", self.name, self.runners_detail)
            announce(
                f"station {self.name!r}: the runner processes could not be prepared ({self.runners_detail}); "
                "no session can start: fix the cause and restart"
            )
            return
        self.prepare_s = time.monotonic() - self._prepare_t0
        self.runners = READY
        self.ready.set()
        announce(f"station {self.name!r}: runner processes ready after {self.prepare_s:.1f} s; sessions can start")

    def readiness(self) -> dict[str, Any]:
        """Its runners' state for ``/health``: ``state``, ``for_s`` (how long they have been, or were, prepared)
        and ``message`` (why a start is refused now, else ``None``)."""
        for_s = self.prepare_s if self.prepare_s is not None else time.monotonic() - self._prepare_t0
        refusal = self.not_ready()
        return {"state": self.runners, "for_s": round(for_s, 1), "message": str(refusal) if refusal else None}

    def not_ready(self) -> Unavailable | None:
        """Why this station cannot start a session now (:func:`runners_refusal`); ``None`` when it can."""
        return runners_refusal(self.name, self.runners, time.monotonic() - self._prepare_t0, self.runners_detail)

    def stop(self, timeout: float = 15.0) -> None:
        """Stop every runner (controlled stop, then interrupted) and the station's threads."""
        self._stop.set()
        self._poke()
        with self._lock:
            kids = list(self.children.values())
        for c in kids:
            if c.process.is_alive():
                try:
                    os.kill(c.process.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout
        for c in kids:
            c.process.join(max(0.0, deadline - time.monotonic()))
            if c.process.is_alive():
                log.error("session %s: runner did not stop within %g s; killing it", c.sid, timeout)
                c.process.kill()
                c.process.join(5)
        for th in self._threads:
            # (the preparing thread waits on the forkserver, which may compile for minutes: not for it)
            th.join(timeout=0 if th.name == "rehab-forkserver-warm" and not self.ready.is_set() else 5)
        for c in kids:
            self._reap(c)

    def owns(self, sid: int) -> bool:
        """Whether a runner of this station drives session ``sid`` now."""
        return int(sid) in self.children

    def ended_here(self, sid: int) -> bool:
        """Whether session ``sid`` had a runner process of this station that has ended (and its drive with it):
        what an emergency stop the store cannot take is told when the runner is gone (remembered for the
        process's life, a few bytes per session)."""
        return int(sid) in self._ended and int(sid) not in self.children

    def send(self, sid: int, command: dict[str, Any]) -> bool:
        """Hand ``command`` (``id``, ``kind``, ``args``, ``user_id``, ``wall``) to the session's runner over its
        control pipe, at once and whatever the store's health; False if no runner of this station has it."""
        c = self.children.get(int(sid))
        if c is None or c.control is None:
            return False
        try:
            with self._lock:
                c.control.send(command)
            return True
        except OSError:
            return False

    def live_count(self) -> int:
        """Number of runner processes."""
        return len(self.children)

    def wake(self) -> None:
        """Look for new start commands now (an API in this process just wrote one)."""
        self._wake.set()

    def _poke(self) -> None:
        try:
            os.write(self._wfd, b"x")
        except OSError:
            pass

    # ------------------------------------------------------------------ launching
    def _dispatch(self) -> None:
        listener = Listener(self.engine, [commands.STATION_CHANNEL])
        pg = listener.pg
        try:
            while not self._stop.is_set():
                try:
                    with self.sm() as db:
                        todo = [(c.id, c.session_id, c.kind) for c in commands.open_station_commands(db, self.name)]
                    for cid, sid, kind in todo:
                        self._launch(cid, sid) if kind == "start" else None
                except Exception:  # noqa: BLE001 - the store is busy: next round
                    log.warning("station %s: could not read its commands", self.name, exc_info=True)
                if pg:
                    listener.wait(0.25)
                else:
                    self._wake.wait(self.settings.command_poll_s)
                self._wake.clear()
        finally:
            listener.close()

    def _launch(self, cid: int, sid: int) -> None:
        from app.live.runner import run_session

        with self.sm() as db:
            if not commands.take(db, cid, {"station": self.name, "wall": time.time()}):
                return  # another thread of ours took it
            if len(self.children) >= self.settings.max_live_sessions:
                leases.interrupt(
                    db,
                    sid,
                    f"station {self.name!r} already runs its maximum of "
                    f"{self.settings.max_live_sessions} live sessions",
                )
                return
            # the API refuses such a start before it writes it; this one came anyway (an older API): end it now,
            # rather than move the leg minutes after the therapist asked
            refusal = self.not_ready()
            if refusal is not None:
                leases.interrupt(db, sid, str(refusal))
                return
        telemetry_in, telemetry_out = self._ctx.Pipe(duplex=False)
        control_in, control_out = self._ctx.Pipe(duplex=False)
        beat = self._ctx.Value("d", 0.0, lock=False)
        data = self.settings.model_dump()
        p = self._ctx.Process(
            target=run_session,
            name=f"rehab-session-{sid}",
            args=(sid, cid, data, self.name, telemetry_out, control_in, beat, self.count, self.store_identity),
        )
        try:
            p.start()
        except Exception as exc:  # noqa: BLE001 - say so in the session instead of leaving it to the lease
            log.exception("session %s: the runner process did not start", sid)
            with self.sm() as db:
                leases.interrupt(db, sid, f"station {self.name!r} could not start a runner process: {exc}"[:250])
            return
        telemetry_out.close()
        control_in.close()
        with self._lock:
            self.children[sid] = Child(sid, p, telemetry_in, control_out, beat)
            self.launched += 1
            self.count.value = len(self.children)
        self._poke()

    # ------------------------------------------------------------------ supervising
    def _supervise(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                kids = list(self.children.values())
            conns = {c.conn: c for c in kids if c.conn is not None}
            sentinels = {c.process.sentinel: c for c in kids}
            try:
                ready = multiprocessing.connection.wait([*conns, *sentinels, self._rfd], timeout=0.1)
            except OSError:
                ready = []
            for obj in ready:
                if obj == self._rfd:
                    os.read(self._rfd, 4096)
                elif obj in conns:
                    self._drain(conns[obj])
            for obj in ready:
                if obj in sentinels:
                    c = sentinels[obj]
                    if c.conn is not None:
                        self._drain(c)
                    self._reap(c)
            self._hard_watchdog(kids)
            if ready and not self._stop.is_set():
                time.sleep(RELAY_PERIOD_S)  # let the next messages gather: one wake-up drains them all

    def _drain(self, c: Child) -> None:
        try:
            while c.conn.poll():
                self.bus.publish(c.conn.recv())
        except (EOFError, OSError):
            c.conn.close()
            c.conn = None

    def _hard_watchdog(self, kids: list[Child]) -> None:
        limit = hard_watchdog_s(self.settings)
        now = time.monotonic()
        for c in kids:
            beat = c.heartbeat.value
            if c.kill_reason is None and beat > 0 and now - beat > limit and c.process.is_alive():
                c.kill_reason = (
                    f"watchdog: the control loop of session {c.sid} did not beat for {now - beat:.1f} s; "
                    "the station cut the drive"
                )
                log.error("%s", c.kill_reason)
                c.process.kill()

    def _reap(self, c: Child) -> None:
        """A runner process ended: if its session is still live, it ended it without saying so."""
        with self._lock:
            if self.children.get(c.sid) is not c:
                return
            del self.children[c.sid]
            self._ended.add(c.sid)
            self.count.value = len(self.children)
        c.process.join(1.0)
        how = describe_exit(c.process.exitcode)
        try:
            with self.sm() as db:
                s = crud.get_session(db, c.sid)
                if s.state in states.LIVE and s.station == self.name:
                    if c.kill_reason:
                        crud.add_event(db, c.sid, "safety", c.kill_reason, cause="watchdog", t=s.sim_t, commit=False)
                        try:
                            crud.transition(db, c.sid, "abort", ended_at=utcnow(), end_reason=c.kill_reason[:256])
                        except Conflict:
                            pass
                    else:
                        leases.interrupt(
                            db, c.sid, f"its runner process ended unexpectedly ({how}); its drive stopped with it"
                        )
                if s.runner_pid == c.process.pid:
                    leases.release_lease(db, c.sid, c.process.pid)
        except Exception:  # noqa: BLE001 - the lease will expire and any process will interrupt it
            log.exception("session %s: could not record the end of its runner (%s)", c.sid, how)
        for pipe in (c.conn, c.control):
            if pipe is not None:
                pipe.close()
        self.bus.publish({"type": "status", "session_id": c.sid, "state": "ended", "t": None, "trip": None})
        self.bus.publish({"type": "session", "action": "ended", "session_id": c.sid})
