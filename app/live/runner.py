"""One live session in its own process: the control loop and the threads around it.

A station (``app.live.station``) starts one runner process per live session
(:func:`run_session`, through a ``multiprocessing`` forkserver whose kernels
are already compiled). Nothing else runs in that process, so no amount of
HTTP traffic, preview computation, viewer load or garbage collection in the
API's process can delay the loop, and one session's trouble cannot stop
another's. In the process:

* **the loop** (the main thread): every tick (``REHAB_TICK_S``, 20 ms; 2 ms
  per live session of its station when more than ten run) it
  applies the commands that arrived, advances :class:`app.live.reactions.SessionControl`
  to the wall clock (the simulated time is *computed from* the wall clock, so
  it cannot drift; the lag is measured and reported), buffers the samples,
  publishes the state and hands a sample chunk to the writer every
  ``REHAB_FLUSH_INTERVAL_S`` (30 ms per live session of its station when more
  than eight run, at most 1 s). A command wakes it at once;
* :class:`app.live.writer.StoreWriter`: writes chunks, events, transitions
  and acknowledgements, in order; the loop never waits for the store;
* :class:`app.live.mailbox.Mailbox`: the commands for this session, from the
  station's control pipe (an API in the station's process) and from the store
  (any API process), and the session's state in the store;
* the lease: renewed every ``REHAB_LEASE_RENEW_S`` (with the live status and
  the summary so far) while the loop beats; a lease that cannot be renewed
  (another process took the session, or the store did not answer for a whole
  lease) ends the session with a controlled stop, and so does, at the next
  renewal, a SQLite file deleted or replaced under the service
  (:class:`app.store.guard.StoreGuard`: from then on the runner writes nothing
  and never creates a new file, rather than report success into a file nobody
  will read);
* the monitor: trips the watchdog of a loop that stopped beating (drive cut);
  a controlled stop starts when the station process has gone (its pipes close);
* the live messages: the loop writes them to the station's pipe itself
  (:class:`app.live.channel.StationLink`, never blocking), and
  :class:`~app.live.channel.StorePublisher` sends them to other processes.

SIGTERM (a station shutting down) ends the session with a controlled stop,
*interrupted*.
"""

from __future__ import annotations

import gc
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time
from collections import deque
from typing import Any, Callable

import numpy as np
from sqlalchemy import update

from app.clinic.trip_words import clinical_message
from app.errors import Conflict
from app.live import states
from app.live.bus import StateBus
from app.live.channel import StationLink, StorePublisher
from app.live.mailbox import Mailbox
from app.live.messages import RunnerStatus, SessionInfo, StateMessage, finite_list
from app.live.plan import SessionPlan
from app.live.priority import raise_for_control_loop
from app.live.reactions import Record, SessionControl
from app.live.summary import SummaryAccumulator, interaction_summary
from app.live.writer import StoreWriter
from app.store import commands, crud, leases, pyramid, stats
from app.store.db import write_turn
from app.store.guard import StoreGuard
from app.store.models import Session, utcnow
from core.clinical import joint_to_clinical_deg
from core.interaction import GUIDED_MODES
from core.metrics import InteractionAccumulator
from core.safety import Supervisor, Trip
from core.trajectory import Hold

log = logging.getLogger("rehab.runner")

#: Exit codes of a runner process.
EXIT_OK, EXIT_NOT_STARTED, EXIT_CRASHED = 0, 3, 4
#: The runner tick is max(REHAB_TICK_S, this x the station's live sessions) [s].
TICK_PER_SESSION_S = 0.002
#: A chunk is stored every max(REHAB_FLUSH_INTERVAL_S, this x the station's live sessions) [s], at most 1 s.
FLUSH_PER_SESSION_S = 0.03
#: How long the acknowledgement of a command that came down the pipe waits for the API to store its row [s]
#: (the API sends the pipe's copy first, then commits the store's; on a busy SQLite file that may take a while).
ACK_WAIT_S = 5.0


class SessionRunner:
    """The live loop of one session and its threads (see the module docstring)."""

    def __init__(
        self,
        sid: int,
        plan: SessionPlan,
        settings: Any,
        *,
        engine: Any,
        sessionmaker: Callable[[], Any],
        station: str,
        info: SessionInfo,
        seed: int = 0,
        heartbeat: Any = None,
        link: StationLink | None = None,
        station_live: Any = None,
        guard: StoreGuard | None = None,
    ) -> None:
        self.sid = sid
        self.plan = plan
        self.settings = settings
        self.engine = engine
        self.sm = sessionmaker
        self.station = station
        self.pid = os.getpid()
        self.info = info
        self.shared_heartbeat = heartbeat  # a multiprocessing.Value the station reads (its hard watchdog)
        self.link = link  # the telemetry pipe to the station
        self.station_live = station_live  # how many runners the station has now (shared memory)
        self.guard = guard  # the SQLite file is the service's (app.store.guard)
        self.bus = StateBus()  # for the store publisher
        self.writer = StoreWriter(sessionmaker, name=f"rehab-writer-{sid}", turn=lambda: write_turn(engine))
        self.supervisor = Supervisor(plan.limits, watchdog_s=settings.watchdog_s)
        ce = 1 if plan.control_rate is None else max(1, int(round(1.0 / (plan.control_rate * plan.dt))))
        self.record_every = ce * settings.record_every
        # passive mode: core.simulate.LiveSimulation; a therapy mode: core.interaction.LiveInteraction
        self.sim = plan.make_sim(seed=seed, record_every=self.record_every)
        self.wall0 = time.monotonic()
        self.started_wall = time.time()
        self.control = SessionControl(
            plan, self.sim, self.supervisor, clock=lambda: time.monotonic() - self.wall0, emit=self._emit
        )
        self.acc = SummaryAccumulator()
        self.iacc = InteractionAccumulator() if plan.mode != "passive" else None
        self._last_interaction: dict[str, np.ndarray] | None = None
        self.events: list[dict[str, Any]] = []
        self.inbox: deque[tuple[list[dict[str, Any]], dict[str, Any] | None]] = deque()
        self.wake = threading.Event()
        self.kill = threading.Event()
        self.finished = threading.Event()
        self.heartbeat = time.monotonic()
        self.requests: deque[tuple[str, str]] = deque()  # ("interrupt", reason) from signal handlers and threads
        self._applied: dict[str, dict[str, Any]] = {}  # command token -> what it did (pipe and store copies)
        self.pending_acks: list[threading.Thread] = []  # acknowledgements of pipe copies still being written
        self.cut_wall: float | None = None  # time.time() when the drive was cut
        self.station_gone = False
        self.supervised = False  # as the store says (the mailbox's news)
        self._pause_unwritten = False  # the runner paused the session; the store may lag
        self.resumed_wall = 0.0  # time.time() of the last resume a person sent
        self._buf: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
        self._pyramid = pyramid.PyramidIndexer()  # the session's chunks start here: nothing to resume
        self._stats = stats.StatsFolder()
        self._seq = 0
        self._index = 0
        self._last_flush = 0.0
        self.warm()

    # ------------------------------------------------------------------ setup
    def warm(self) -> None:
        """Run the compiled kernels once on a throw-away copy (usually already compiled in the forkserver)."""
        p = self.plan
        w = p.make_sim(record_every=self.record_every)
        w.advance(p.dt * self.record_every)

    # ------------------------------------------------------------------ inputs (any thread)
    def deliver(self, cmds: list[dict[str, Any]], store_state: dict[str, Any] | None) -> None:
        """The mailbox's news: commands and the session's state in the store; wakes the loop if there is any."""
        self.inbox.append((cmds, store_state))
        if cmds:
            self.wake.set()

    def request(self, kind: str, reason: str) -> None:
        """An internal request (``interrupt``) from a thread or a signal handler."""
        self.requests.append((kind, reason))
        self.wake.set()

    def lost_station(self) -> None:
        """The station process has gone (its pipes closed): bring the leg to rest and end, interrupted."""
        self.station_gone = True
        self.request("interrupt", "the station process ended")

    def status(self) -> RunnerStatus:
        """The runner's live status (``live`` in the API)."""
        c = self.control
        return {
            "mode": c.mode,
            "sim_t": round(self.sim.t, 4),
            "exercise_t": round(c.traj_time, 4),
            "repetitions": c.repetitions,
            "cycles": self.plan.cycles,
            "planned_duration_s": self.plan.duration,
            "lag_s": round(c.lag, 4),
            "max_lag_s": round(c.max_lag, 4),
            "ticks": c.ticks,
            "estop_latched": self.supervisor.latched,
            "trip": self.supervisor.tripped.as_event() if self.supervisor.tripped else None,
            "station": self.station,
            "pid": self.pid,
            "started_wall": self.started_wall,
            "drive_cut_t": c.cut_t,
            "supervised": self.supervised,
            "therapy_mode": self.plan.mode,
            "guidance_pct": (round(self.sim.guidance * 100.0, 2) if self.plan.mode in GUIDED_MODES else None),
        }

    def summary(self, final: bool = False) -> dict[str, Any]:
        """Summary so far (``final``: the one written when the session ended, complete)."""
        c = self.control
        pace = {"max_lag_s": round(c.max_lag, 4), "ticks": c.ticks, "station": self.station}
        return {
            **self.acc.result(c.repetitions, self.events, assessed_deg=self.plan.assessed_deg),
            "pace": pace,
            "final": final,
            "drive_cut_t": c.cut_t,
            "mode": self.plan.mode,
            **(interaction_summary(self.iacc.result()) if self.iacc is not None else {}),
        }

    # ------------------------------------------------------------------ outputs (through the writer and the bus)
    def _emit(self, ev: dict[str, Any]) -> None:
        user_id = ev.pop("user_id", None)
        self.events.append(ev)
        sid = self.sid
        kind, message, t, cause, data = ev["kind"], ev["message"], ev["t"], ev.get("cause"), ev.get("data")
        self.writer.submit(
            lambda db: crud.add_event(
                db, sid, kind, message, t=t, cause=cause, data=data, user_id=user_id, commit=False
            )
        )
        self._publish({"type": "event", "session_id": sid, **ev})

    def _publish(self, msg: dict[str, Any]) -> None:
        self.bus.publish(msg)
        if self.link is not None:
            (self.link.latest if msg.get("type") == "state" else self.link.event)(msg)

    def _keep(self, rec: Record) -> None:
        self._buf.append((rec.t, rec.arrays))
        a = rec.arrays
        self.acc.update(rec.t, a["q"], a["tau"], a["error"])
        i = rec.interaction
        if self.iacc is not None and i is not None and rec.t.size:
            self.iacc.update(
                rec.t,
                a["q"],
                a["qd"],
                i["tau_patient"],
                i["tau_interaction"],
                i["tau_sensor"],
                i["guidance"],
                i["repetition"],
            )
            self._last_interaction = {k: v[-1] for k, v in i.items()}

    def flush_interval(self) -> float:
        """How often a chunk goes to the store [s]: ``REHAB_FLUSH_INTERVAL_S``, stretched by 30 ms per live session
        of the station (up to 1 s): thirty runners on one SQLite file then commit 30 chunks a second, not 120."""
        n = self.station_live.value if self.station_live is not None else 1
        return min(1.0, max(self.settings.flush_interval_s, FLUSH_PER_SESSION_S * n))

    def _flush(self, force: bool = False) -> None:
        now = time.monotonic()
        if not self._buf or (not force and now - self._last_flush < self.flush_interval()):
            return
        self._last_flush = now
        t = np.concatenate([b[0] for b in self._buf])
        arrs = {k: np.concatenate([b[1][k] for b in self._buf]) for k in self._buf[0][1]}
        self._buf = []
        # the session's simulated time is the time under control: the leg's motion after a drive cut is recorded
        # too (times after the cut) but does not extend it
        cut = self.control.cut_t
        sid, seq, first, sim_t = (
            self.sid,
            self._seq,
            self._index,
            float(t[-1]) if cut is None else min(float(t[-1]), cut),
        )
        self._seq += 1
        self._index += t.size

        def write(db: Any, prepared: crud.PreparedChunk) -> None:
            crud.write_chunk(db, prepared)
            db.execute(update(Session).where(Session.id == sid).values(sim_t=sim_t))

        # encoded by the writer thread before its transaction (the pyramid and the statistics continue in memory)
        self.writer.submit_prepared(
            lambda: crud.prepare_chunk(sid, seq, first, t, arrs, self._pyramid, self._stats), write
        )

    def _publish_state(self, rec: Record | None) -> None:
        c = self.control
        if rec is not None and rec.t.size:
            a = rec.arrays
            q, qr = a["q"][-1], a["q_ref"][-1]
            qd, tau, t = a["qd"][-1], a["tau"][-1], float(rec.t[-1])
        else:
            q = qr = self.sim.q
            qd, tau, t = self.sim.qd, np.zeros(3), float(self.sim.t)
        with np.errstate(invalid="ignore"):
            msg: StateMessage = {
                "type": "state",
                "session_id": self.sid,
                "t": t,
                "wall": time.time(),
                "state": c.mode,
                "q": finite_list(q),
                "qd": finite_list(qd),
                "q_ref": finite_list(qr),
                "tau": finite_list(tau),
                "error": finite_list(qr - q),
                "clinical_deg": finite_list(joint_to_clinical_deg(q)),
                "clinical_ref_deg": finite_list(joint_to_clinical_deg(qr)),
                "repetitions": c.repetitions,
                "cycles": self.plan.cycles,
                "exercise_t": c.traj_time,
                "lag_s": c.lag,
                "tripped": self.supervisor.tripped is not None,
                "estop": self.supervisor.latched,
                "status": self.status(),
                "info": self.info,
            }
            li = self._last_interaction
            if li is not None:
                # a therapy mode: what the live page and the viewer show of the interaction
                msg["interaction_nm"] = finite_list(li["tau_sensor"])
                msg["patient_nm"] = finite_list(li["tau_patient"])
                msg["patient_capacity_nm"] = finite_list(self.plan.active_patient.capacity * li["fatigue"])
                msg["guidance_pct"] = float(li["guidance"]) * 100.0
                part = self.iacc.result()["participation_pct"] if self.iacc is not None else float("nan")
                msg["participation_pct"] = float(part) if np.isfinite(part) else None
        self._publish(msg)

    def _ack(self, cmd: dict[str, Any], applied: bool, **extra: Any) -> None:
        now = time.time()
        acted = extra.get("drive_cut_wall", now)  # an emergency stop: when the drive was cut
        result = {
            "applied": applied,
            "mode": self.control.mode,
            "wall": now,
            "latency_ms": round((acted - float(cmd["wall"])) * 1000.0, 3),
            "status": dict(self.status()),
            **extra,
        }
        cid, token, sid = cmd.get("id"), (cmd.get("args") or {}).get("token"), self.sid
        if cid is not None:
            self.writer.submit(lambda db: commands.take(db, cid, result, commit=False))
        elif token is not None:
            # the pipe's copy, which may come before the API has committed the store's: mark the row by its token
            # (in a transaction of its own, retried until the row is there)
            def mark() -> None:
                deadline = time.monotonic() + ACK_WAIT_S
                while time.monotonic() < deadline and not (self.guard is not None and self.guard.lost):
                    try:
                        with write_turn(self.engine), self.sm() as db:
                            if commands.take_by_token(db, sid, token, result) or commands.token_taken(db, sid, token):
                                return
                    except Exception:  # noqa: BLE001 - the store is busy or down: try again until the deadline
                        log.warning("session %s: acknowledgement not written yet", sid, exc_info=True)
                    time.sleep(0.02)

            th = threading.Thread(target=mark, name=f"rehab-ack-{sid}", daemon=True)
            th.start()
            self.pending_acks.append(th)

    # ------------------------------------------------------------------ the loop
    def run(self) -> int:
        """Run the session to its end; returns the process exit code."""
        try:
            self._loop()
            return EXIT_OK
        except Exception as exc:  # noqa: BLE001 - a crash of the loop is a safety event, not a silent death
            log.exception("session %s runner crashed", self.sid)
            if self.control.live:
                self.control._trip(
                    Trip("non_finite", self.sim.t, None, None, None, f"runner error: {exc!r}"[:300]), cut=True
                )
            return EXIT_CRASHED
        finally:
            if self.shared_heartbeat is not None:
                self.shared_heartbeat.value = 0.0  # the loop has ended: nothing for the station to watch
            self._after_cut()
            self._finish()
            self.finished.set()

    def _after_cut(self) -> None:
        """After a drive cut: the leg's motion on its holding brakes, recorded and shown like the rest."""
        try:
            rec = self.control.after_cut()
        except Exception:  # noqa: BLE001 - the drive is already cut: a failure here must not lose the session's end
            log.exception("session %s: the leg's motion after the drive cut could not be simulated", self.sid)
            return
        if rec is not None:
            self._keep(rec)
            self._publish_state(rec)

    def _loop(self) -> None:
        self.wall0 = time.monotonic()
        self.started_wall = time.time()
        self._last_flush = self.wall0
        self.heartbeat = self.wall0
        tick = self.settings.tick_s
        next_tick = self.wall0
        self._publish_state(None)
        self._publish({"type": "session", "action": "created", "session_id": self.sid, **self.info})
        while True:
            if self.kill.is_set():
                return  # the monitor found the loop stuck and cut the drive (and recorded it)
            self._apply_inbox()
            if not self.control.live:
                return
            recs = self.control.tick()
            self._note_cut()
            for rec in recs:
                self._keep(rec)
            self.heartbeat = time.monotonic()
            if self.shared_heartbeat is not None:
                self.shared_heartbeat.value = self.heartbeat
            if recs:
                self._publish_state(recs[-1])
            if self.link is not None:
                self.link.flush()
            self._flush()
            if not self.control.live:
                return
            # the tick stretches with the station's live sessions (2 ms per session beyond ten): each runner's
            # per-tick overhead is fixed, so this keeps a station of thirty sessions within two cores
            n = self.station_live.value if self.station_live is not None else 1
            next_tick += max(tick, TICK_PER_SESSION_S * n)
            delay = next_tick - time.monotonic()
            if delay > 0:
                self.wake.wait(delay)
                self.wake.clear()
            else:
                next_tick = time.monotonic()

    def _apply_inbox(self) -> None:
        c = self.control
        while self.requests:
            kind, reason = self.requests.popleft()
            c.interrupt(reason)
        store_state = None
        moved = False  # a pause or resume applied in this pass
        while self.inbox:
            cmds, st = self.inbox.popleft()
            store_state = st or store_state
            for cmd in cmds:
                self._apply(cmd)
                moved = moved or cmd["kind"] in ("pause", "resume")
        if store_state is None or not c.live:
            return
        self._supervise(store_state)
        # the store is authoritative: a final state written elsewhere ends the drive even without a command
        s, latched = store_state["state"], store_state["estop_latched"]
        if s == states.ABORTED and latched and c.mode != "halted":
            c.emergency_stop(f"emergency stop recorded in the store ({store_state.get('end_reason') or ''})")
            self._note_cut()
        elif s == states.STOPPED and c.mode in ("running", "paused"):
            c.stop()
        elif s == states.INTERRUPTED:
            c.interrupt("the session was marked interrupted in the store")
        # A pause or resume that came over the pipe in this pass is newer than a store state read in the same
        # pass, which may predate its commit: the next poll reconciles (a therapist's resume must not be
        # undone by the read that raced it).
        elif s == states.PAUSED and c.mode == "running" and not moved:
            c.pause()
        elif s == states.RUNNING and c.mode == "paused" and not self._pause_unwritten and not moved:
            c.resume()
        if s == states.PAUSED:
            self._pause_unwritten = False

    def _supervise(self, store_state: dict[str, Any]) -> None:
        """A supervised session whose pages have gone quiet for ``REHAB_SUPERVISION_TIMEOUT_S`` pauses."""
        self.supervised = bool(store_state.get("supervised"))
        heard = store_state.get("supervision_wall")
        if not self.supervised or heard is None or self.control.mode != "running":
            return
        # a person's resume is supervision (the API records it in the store too, but the store state at hand
        # may have been read before that commit, while the resume came over the pipe)
        heard = max(heard, self.resumed_wall)
        silent = min(time.time() - heard, time.time() - self.started_wall)  # the loop's start is the first heard
        if silent > self.settings.supervision_timeout_s and self.control.supervision_lost(silent):
            sid = self.sid

            def op(db: Any) -> None:
                transition_unless_ended(db, sid, "pause")

            self._pause_unwritten = True  # until the store shows it, its "running" is older than the pause
            self.writer.submit(op)

    def _note_cut(self) -> None:
        """Remember when the drive was cut (the first time it was, whatever cut it)."""
        if self.control.mode == "halted" and self.cut_wall is None:
            self.cut_wall = time.time()

    def _apply(self, cmd: dict[str, Any]) -> None:
        c, k, a = self.control, cmd["kind"], cmd.get("args") or {}
        token = a.get("token")
        if token is not None and token in self._applied:
            # the same command came over the pipe and through the store: acknowledge the store's copy with what
            # the first one did
            self._ack(cmd, **self._applied[token])
            return
        if k == "estop":
            applied = c.emergency_stop(a.get("reason") or "operator", cmd.get("user_id"))
            self._note_cut()
            done = {"applied": applied, "drive_cut": not c.live, "drive_cut_wall": self.cut_wall or time.time()}
            if token is not None:
                self._applied[token] = done
            self._ack(cmd, **done)
            return
        if k == "pause":
            applied = c.pause()
        elif k == "resume":
            applied = c.resume()
            if applied:
                self.resumed_wall = max(self.resumed_wall, float(cmd.get("wall") or time.time()))
        elif k == "stop":
            applied = c.stop()
        elif k == "disturb":
            applied = c.disturb(int(a["joint"]), float(a["magnitude"]), float(a.get("duration", 0.2)))
        elif k == "guidance":
            applied = c.set_guidance(float(a["guidance_pct"]), cmd.get("user_id"))
        elif k == "reset":
            applied = self.supervisor.latched
            if applied:
                self.supervisor.reset()
        elif k == "fault":
            applied = self._fault(a)
        else:
            applied = False
        if token is not None:
            self._applied[token] = {"applied": applied}
        self._ack(cmd, applied)

    def _fault(self, a: dict[str, Any]) -> bool:
        """Fault injection for the service's safety tests (only with ``REHAB_FAULT_INJECTION``)."""
        if not self.settings.fault_injection:
            log.warning("session %s: fault injection refused (REHAB_FAULT_INJECTION is off)", self.sid)
            return False
        kind = a.get("kind")
        if kind == "nan":
            self.sim.set_reference(Hold([float("nan")] * 3))
        elif kind == "reference":
            from core.trajectory import MinimumJerk

            self.sim.set_reference(MinimumJerk(self.sim.q, a["pose"], float(a.get("move_s", 2.5)), t0=self.sim.t))
        elif kind == "stall":
            time.sleep(float(a.get("seconds", 1.0)))
        elif kind == "disturb":
            return self.control.disturb(int(a["joint"]), float(a["magnitude"]), float(a.get("duration", 0.2)))
        else:
            return False
        return True

    # ------------------------------------------------------------------ from the monitor thread
    def watchdog_abort(self, trip: Trip) -> None:
        """The loop is stuck: cut the drive, record the trip and abort the session from outside the loop."""
        self.control.watchdog_cut(trip)
        self.kill.set()
        sid, msg = self.sid, clinical_message(trip, drive_cut=True)

        def op(db: Any) -> None:
            transition_unless_ended(db, sid, "abort", ended_at=utcnow(), end_reason=msg[:256])

        self.writer.submit(op)  # now, not when (if ever) the loop wakes up
        self.wake.set()

    # ------------------------------------------------------------------ the end
    def _finish(self) -> None:
        """Flush the last samples, write the final summary and transition, release the lease."""
        self._flush(force=True)
        summary = self.summary(final=True)
        sid, pid = self.sid, self.pid
        sim_t = self.sim.t if self.control.cut_t is None else self.control.cut_t
        action, reason = self.control.final_action, self.control.final_reason
        cut_wall, mode, status = self.cut_wall or time.time(), self.control.mode, dict(self.status())
        applied = dict(self._applied)

        def op(db: Any) -> None:
            if action is not None:
                transition_unless_ended(db, sid, action, ended_at=utcnow(), end_reason=reason[:256])
            # (the emergency-stop latch is written by the API, never here: a reset must not be undone)
            db.execute(update(Session).where(Session.id == sid).values(summary=summary, sim_t=sim_t, live=None))
            # commands that reached the store after the loop ended (an emergency stop that came through the store's
            # state first, say) are answered with the runner's end: nothing drives the leg any more
            for token, done in applied.items():  # what the pipe copies did, if their own answers are late
                commands.take_by_token(
                    db, sid, token, {**done, "mode": mode, "wall": time.time(), "status": status}, commit=False
                )
            commands.take_open(
                db,
                sid,
                {
                    "applied": False,
                    "drive_cut": True,
                    "drive_cut_wall": cut_wall,
                    "mode": mode,
                    "wall": time.time(),
                    "status": status,
                    "runner_ended": True,
                },
                commit=False,
            )
            leases.release_lease(db, sid, pid, commit=False)

        self.writer.submit(op)
        trip = self.supervisor.tripped.as_event() if self.supervisor.tripped else None
        self._publish({"type": "status", "session_id": sid, "state": "ended", "t": sim_t, "trip": trip})
        self._publish({"type": "session", "action": "ended", "session_id": sid})
        if self.link is not None and not self.station_gone:
            deadline = time.monotonic() + 1.0
            while (self.link.events or self.link.state) and not self.link.lost and time.monotonic() < deadline:
                self.link.flush()
                time.sleep(0.005)


def transition_unless_ended(db: Any, sid: int, action: str, **values: Any) -> None:
    """A transition the runner writes in its writer's transaction, unless another process got there first (a
    stop, an emergency stop, an interruption): then that state stands."""
    try:
        crud.transition(db, sid, action, commit=False, **values)
    except Conflict:
        pass


# ---------------------------------------------------------------------- the process
class LeaseHolder(threading.Thread):
    """Renews the runner's lease while its loop beats, through its writer (the renewal rides in the writer's
    next transaction, with the samples); tells the runner when the lease is lost or cannot be renewed."""

    def __init__(self, runner: SessionRunner) -> None:
        super().__init__(name=f"rehab-lease-{runner.sid}", daemon=True)
        self.r = runner
        self._halt = threading.Event()
        self.last_ok = time.monotonic()
        self.lost = False

    def stop(self) -> None:
        self._halt.set()

    def _renew(self, db: Any) -> None:
        r, s = self.r, self.r.settings
        if leases.renew_lease(
            db, r.sid, r.station, r.pid, s.lease_s, commit=False, live=dict(r.status()), summary=r.summary()
        ):
            self.last_ok = time.monotonic()
        else:
            self.lost = True

    def run(self) -> None:
        r, s = self.r, self.r.settings
        while not self._halt.wait(s.lease_renew_s):
            if r.finished.is_set() or not r.control.live:
                return
            lost = r.guard.check() if r.guard is not None else None
            if lost is not None:
                # its writes are refused from now on: a controlled stop, said on the live stream (the station's
                # pipe needs no store) and in the log
                log.critical("session %s: %s; bringing the leg to rest", r.sid, lost)
                r.request("interrupt", f"the store is lost ({lost})")
                return
            if self.lost:
                r.request("interrupt", "this runner no longer holds the session's lease")
                return
            if time.monotonic() - self.last_ok > s.lease_s:
                r.request(
                    "interrupt", f"the store did not take a lease renewal for {s.lease_s:g} s, so the lease has lapsed"
                )
                return
            if time.monotonic() - r.heartbeat > s.watchdog_s:
                continue  # a stuck loop does not renew: the watchdog has it, and the lease will lapse
            r.writer.submit(self._renew)


class Monitor(threading.Thread):
    """The runner's watchdog: trips it when the loop stops beating (see the module docstring)."""

    def __init__(self, runner: SessionRunner) -> None:
        super().__init__(name=f"rehab-monitor-{runner.sid}", daemon=True)
        self.r = runner
        parent = multiprocessing.parent_process()
        self.parent_sentinel = parent.sentinel if parent is not None else None
        self._halt = threading.Event()
        self.parent_gone = False

    def stop(self) -> None:
        self._halt.set()

    def run(self) -> None:
        r = self.r
        while not self._halt.wait(0.05) and not r.finished.is_set():
            if r.kill.is_set() or not r.control.live:
                continue
            trip = r.supervisor.watchdog(r.sim.t, 0.0, time.monotonic() - r.heartbeat)
            if trip is not None:
                r.watchdog_abort(trip)
                continue
            lost = r.link is not None and r.link.lost
            if not self.parent_gone and (
                lost
                or (self.parent_sentinel is not None and multiprocessing.connection.wait([self.parent_sentinel], 0))
            ):
                self.parent_gone = True
                r.lost_station()


def load_plan(db: Any, sid: int, settings: Any) -> tuple[SessionPlan, SessionInfo, Any]:
    """The session's plan (validated when it was started) and what the viewer shows of it."""
    from app.api.schemas import PrescriptionCreate
    from app.live.plan import build_plan

    s = crud.get_session(db, sid)
    rx = crud.get_prescription(db, s.prescription_id)
    patient = crud.get_patient(db, s.patient_id)
    spec = PrescriptionCreate(**rx.spec)
    plan = build_plan(spec, patient, settings, check_stability=False)
    info: SessionInfo = {
        "patient": {
            "code": patient.code,
            "leg_side": patient.leg_side,
            "body_mass_kg": patient.body_mass_kg,
            "height_m": patient.height_m,
        },
        "plant": spec.plant,
        "controller": spec.controller,
        "mode": spec.mode,
        "exercise_type": spec.exercise_type,
        "station": s.station or "",
        "lengths_m": [float(x) for x in plan.plant.body.lengths],
    }
    return plan, info, s


def run_session(
    sid: int,
    start_command_id: int,
    settings_data: dict[str, Any],
    station: str,
    telemetry: Any,
    control: Any,
    heartbeat: Any,
    station_live: Any = None,
    store_identity: tuple[int, int] | None = None,
) -> None:
    """Entry point of a runner process (started by :class:`app.live.station.Station`): ``telemetry`` is the
    pipe to the station, ``control`` the pipe from it (commands), ``heartbeat`` shared memory it watches,
    ``station_live`` the station's number of live runners (shared memory, for the tick), ``store_identity``
    the SQLite file's (device, inode) as the station's service opened it (any other file is refused)."""
    from app.settings import Settings
    from app.store.db import make_engine, make_sessionmaker

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the station decides
    logging.basicConfig(level=logging.WARNING, format=f"%(levelname)s session {sid}: %(message)s")
    raise_for_control_loop()
    settings = Settings(**settings_data)
    engine = make_engine(settings.db_url, pool_size=4, immediate=True)
    sm = make_sessionmaker(engine)
    guard = StoreGuard(engine, identity=store_identity)
    guard.install(sm)
    try:
        with sm() as db:
            plan, info, _ = load_plan(db, sid, settings)
    except Exception as exc:  # noqa: BLE001 - the API validated it; say why it cannot run and end it
        log.exception("session %s: cannot build its plan", sid)
        with sm() as db:
            leases.interrupt(db, sid, f"the runner could not start: {exc}"[:250])
        os._exit(EXIT_NOT_STARTED)
    runner = SessionRunner(
        sid,
        plan,
        settings,
        engine=engine,
        sessionmaker=sm,
        station=station,
        info=info,
        seed=sid,
        heartbeat=heartbeat,
        link=StationLink(telemetry) if telemetry else None,
        station_live=station_live,
        guard=guard,
    )
    gc.collect()
    gc.freeze()  # what exists now lives as long as the process: the GC never scans it again
    with sm() as db:
        if not leases.take_lease(db, sid, station, runner.pid, settings.lease_s, live=dict(runner.status())):
            log.warning("session %s was no longer live when its runner was ready: not started", sid)
            leases.drop_unclaimed_lease(db, sid)
            db.commit()
            os._exit(EXIT_NOT_STARTED)
    after = start_command_id  # every command written after the start reaches this runner
    signal.signal(signal.SIGTERM, lambda *_: runner.request("interrupt", "the station was shut down"))
    runner.writer.start()
    publisher = StorePublisher(
        runner.bus,
        engine,
        sm,
        own_process=station,
        rate_hz=settings.store_telemetry_hz,
        stale_s=settings.lease_s,
        name=f"rehab-publish-{sid}",
    )
    mailbox = Mailbox(
        sid,
        engine,
        after_id=after,
        control=control,
        deliver=runner.deliver,
        station_gone=runner.lost_station,
        poll_s=settings.command_poll_s,
    )
    holder = LeaseHolder(runner)
    monitor = Monitor(runner)
    for th in (publisher, mailbox, holder, monitor):
        th.start()
    code = runner.run()
    for th in (mailbox, holder, monitor):
        th.stop()
    for th in runner.pending_acks:
        th.join(ACK_WAIT_S)  # the API waits for them: the process does not end before they are written
    runner.writer.flush(30)
    publisher.stop()
    runner.writer.stop()
    engine.dispose()
    os._exit(code)
