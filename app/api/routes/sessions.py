"""Sessions: create, list, read, and the lifecycle (start, pause, resume, stop, emergency stop, reset, disturbance,
a therapy mode's guidance).

The runner of a live session may live in another process, on another machine
(``app.live.station``). A request changes the session's state in the store
with a compare-and-set and writes, in the same transaction, the command for
its runner (``app.store.commands``); the runner acts on it within one poll
(20 ms on SQLite) or at once (``NOTIFY`` on PostgreSQL), and the request
waits up to ``REHAB_COMMAND_ACK_S`` for its acknowledgement, which it
reports in ``command``. Any API process can reach any session's runner.
"""

from __future__ import annotations

import logging
import time
import uuid
from datetime import timedelta
from typing import Annotated, Any

from fastapi import APIRouter, Path, Query
from pydantic import ValidationError
from sqlalchemy.exc import IntegrityError, SQLAlchemyError

from app.api.deps import AuditDep, DashboardDep, DBDep, JournalDep, LiveDep, SettingsDep, UserDep
from app.api.schemas import (
    CommandOut,
    DisturbanceRequest,
    GuidanceRequest,
    Page,
    PrescriptionCreate,
    SessionCreate,
    SessionOut,
    StartRequest,
    StopRequest,
    UtcDateTime,
)
from app.errors import Conflict, FieldError, Unavailable
from app.live import states
from app.live.hub import LiveHub
from app.live.plan import build_plan
from app.store import commands, crud, leases
from app.store.guard import EstopJournal, store_error_text
from app.store.models import Session as SessionRow
from app.store.models import utcnow
from core.interaction import GUIDED_MODES

router = APIRouter(tags=["sessions"])
log = logging.getLogger("rehab.api")
Id = Annotated[int, Path(ge=1, le=2**31 - 1)]
JOINT_INDEX = {"hip": 0, "knee": 1, "ankle": 2}
#: How often a request looks for its runner's acknowledgement [s].
ACK_POLL_S = 0.005


def session_out(
    hub: LiveHub, s: SessionRow, command: CommandOut | None = None, status: dict[str, Any] | None = None
) -> SessionOut:
    """A session for the API: with its runner's live status while a runner may drive it (``status``: the one
    its runner reported when it acknowledged ``command``)."""
    out = SessionOut.model_validate(s)
    if s.state in states.LIVE or leases.drive_may_be_on(s):
        out.live = status or hub.status(s.id, s.live)
        if out.live is None and s.runner_pid is not None:
            last = hub.bus.last_state(s.id)
            log.warning(
                "session %s is %s on %s (runner %s) but no status is known: bus state %s s old, none stored",
                s.id,
                s.state,
                s.station,
                s.runner_pid,
                None if last is None else round(time.time() - float(last.get("wall", 0.0)), 2),
            )
    out.command = command
    return out


def sim_time(hub: LiveHub, s: SessionRow) -> float:
    """The session's simulated time now, as far as this process knows."""
    st = hub.status(s.id, s.live)
    return float(st["sim_t"]) if st and st.get("sim_t") is not None else float(s.sim_t)


def _publish(hub: LiveHub, sid: int, state: str) -> None:
    hub.bus.publish({"type": "status", "session_id": sid, "state": state})


def await_ack(db: Any, cmd_id: int, kind: str, timeout: float) -> tuple[CommandOut, dict[str, Any] | None]:
    """Wait up to ``timeout`` for the runner to act on a command: what it did, and its status then."""
    deadline = time.monotonic() + timeout
    while True:
        cmd = commands.get(db, cmd_id)
        if cmd is not None and cmd.taken_at is not None:
            r = cmd.result or {}
            return (
                CommandOut(
                    id=cmd_id,
                    kind=kind,
                    acknowledged=True,
                    applied=r.get("applied"),
                    latency_ms=r.get("latency_ms"),
                    drive_cut=r.get("drive_cut"),
                ),
                r.get("status"),
            )
        if time.monotonic() >= deadline:
            return CommandOut(id=cmd_id, kind=kind, acknowledged=False), None
        time.sleep(ACK_POLL_S)


@router.post("/sessions", response_model=SessionOut, status_code=201)
def create_session(body: SessionCreate, user: UserDep, db: DBDep, hub: LiveDep) -> SessionOut:
    """Schedule a session of a stored prescription."""
    rx = crud.get_prescription(db, body.prescription_id)
    return session_out(hub, crud.create_session(db, rx, user))


@router.get("/sessions", response_model=Page)
def list_sessions(
    user: UserDep,
    db: DBDep,
    audit: AuditDep,
    hub: LiveDep,
    patient_id: Annotated[int | None, Query(ge=1, le=2**31 - 1)] = None,
    state: Annotated[str | None, Query(pattern="^(" + "|".join(states.ALL) + ")$")] = None,
    date_from: UtcDateTime | None = None,
    date_to: UtcDateTime | None = None,
    offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
) -> Page:
    """Sessions, newest first, filtered by patient, state and creation time (ISO 8601; without an offset:
    UTC; 422 outside 1900-01-01 .. 9999-12-30 UTC)."""
    total, rows = crud.list_sessions(db, patient_id, state, date_from, date_to, offset, limit)
    audit.read(user, "list", "session", None, {"patient_id": patient_id, "returned": len(rows)})
    return Page(
        total=total, offset=offset, limit=limit, items=[session_out(hub, s).model_dump(mode="json") for s in rows]
    )


@router.get("/sessions/{session_id}", response_model=SessionOut)
def get_session(session_id: Id, user: UserDep, db: DBDep, audit: AuditDep, hub: LiveDep) -> SessionOut:
    """A session, with its runner's live status while it runs."""
    s = crud.get_session(db, session_id)
    audit.read(user, "read", "session", s.id)
    return session_out(hub, s)


def choose_station(db: Any, hub: LiveHub, settings: Any, asked: str | None) -> str:
    """The station that will run a session: the one asked for, this process's own, or the only one running."""
    live = [p.name for p in leases.live_processes(db, settings.lease_s, "station")]
    if asked is not None:
        if asked not in live:
            raise FieldError("station", f"station {asked!r} is not running; running: {', '.join(live) or 'none'}")
        return asked
    if hub.local_station is not None:
        return hub.local_station
    if len(live) == 1:
        return live[0]
    if not live:
        raise Unavailable("no station is running: start one (rehab serve --role station) to run sessions")
    raise FieldError("station", f"{len(live)} stations are running ({', '.join(live)}): say which one runs the session")


@router.post("/sessions/{session_id}/start", response_model=SessionOut)
def start_session(
    session_id: Id,
    user: UserDep,
    db: DBDep,
    hub: LiveDep,
    settings: SettingsDep,
    dashboard: DashboardDep,
    body: StartRequest | None = None,
) -> SessionOut:
    """scheduled -> running, on a station (``station``, default this service's own).

    **Supervision**: a session started from the dashboard is supervised: its pages send heartbeats
    (``POST /supervision``) and it pauses, holding the leg, when none has been heard for
    ``REHAB_SUPERVISION_TIMEOUT_S``. An API client's session is supervised too, unless the service allows
    unsupervised sessions (``REHAB_ALLOW_UNSUPERVISED``): then it is unsupervised unless it asks for
    ``supervised: true``, and that is recorded in the session log. Asking for ``supervised: false`` where
    it is not allowed is a 422 naming ``supervised``.

    Returns once the session's runner has taken its lease and drives the leg. 409 if the session is not
    scheduled, if an emergency stop of this patient is still latched, if the patient already has a live
    session, if the station runs its maximum of live sessions, or if the session was stopped while it
    started; 422 if the prescription no longer fits the patient; 503 if the station did not start it, and
    503 with ``Retry-After`` while the station's runner processes are still being prepared (the kernels
    load, or compile after a fresh install: minutes; nothing is written, the session stays scheduled).
    """
    s = crud.get_session(db, session_id)
    if s.state != states.SCHEDULED:
        raise Conflict(f"cannot start a session that is {s.state}")
    latched = crud.latched_sessions(db, s.patient_id)
    if latched:
        raise Conflict(
            f"an emergency stop is latched on session {latched[0]} of this patient; reset it first "
            f"(POST /api/v1/sessions/{latched[0]}/reset)"
        )
    other = crud.live_session_of_patient(db, s.patient_id)
    if other is not None:
        raise Conflict(
            f"this patient already has a live session ({other.id}, {other.state} on station "
            f"{other.station!r}); one leg runs one session at a time: stop it first"
        )
    rx = crud.get_prescription(db, s.prescription_id)
    patient = crud.get_patient(db, s.patient_id)
    try:
        spec = PrescriptionCreate(**rx.spec)
    except ValidationError as exc:
        raise FieldError("prescription_id", f"stored prescription is no longer valid: {exc.errors()[0]['msg']}")
    plan = build_plan(spec, patient, settings)
    supervised = supervision_of_start(dashboard, body.supervised if body else None, settings)
    station = choose_station(db, hub, settings, body.station if body else None)
    if leases.live_count(db, station) >= settings.max_live_sessions:
        raise Conflict(f"station {station!r} already runs its maximum of {settings.max_live_sessions} live sessions")
    refusal = hub.runners_refusal(db, station)
    if refusal is not None:  # nothing written: the leg moves when the therapist asks, not minutes later
        raise refusal
    now = utcnow()
    try:
        crud.transition(
            db,
            session_id,
            "start",
            commit=False,
            started_at=now,
            station=station,
            runner_pid=None,
            lease_expires_at=now + timedelta(seconds=settings.start_timeout_s),
            limits=plan.derived["safety"],
            supervised=supervised,
            supervision_wall=time.time(),
        )
    except IntegrityError:
        db.rollback()
        other = crud.live_session_of_patient(db, s.patient_id)
        raise Conflict(
            f"this patient already has a live session ({other.id if other else '?'}); one leg runs one "
            "session at a time"
        ) from None
    crud.add_event(
        db,
        session_id,
        "state",
        f"session started by {user.username} on station {station}",
        t=0.0,
        user_id=user.id,
        data={"state": states.RUNNING, "station": station, "limits": plan.limits.as_dict(), "supervised": supervised},
        commit=False,
    )
    if not supervised:
        crud.add_event(
            db,
            session_id,
            "info",
            f"started unsupervised by {user.username} through the API "
            "(REHAB_ALLOW_UNSUPERVISED): it does not pause when no dashboard watches it",
            t=0.0,
            cause="unsupervised",
            user_id=user.id,
            data={"supervised": False},
            commit=False,
        )
    commands.add_command(db, session_id, "start", station=station, user_id=user.id, commit=False)
    crud.audit(db, user, "start", "session", session_id, {"station": station}, commit=False)
    db.commit()
    hub.wake_station()
    deadline = time.monotonic() + settings.start_timeout_s
    while True:
        db.expire_all()
        s = crud.get_session(db, session_id)
        if s.runner_pid is not None and s.state in states.LIVE:
            _publish(hub, session_id, states.RUNNING)
            return session_out(hub, s)
        if s.state in states.FINAL:
            raise Conflict(f"the session did not start: it is {s.state} ({s.end_reason or 'no reason given'})")
        if time.monotonic() >= deadline:
            if leases.interrupt(
                db, session_id, f"station {station!r} did not start its runner within {settings.start_timeout_s:g} s"
            ):
                raise Unavailable(
                    f"station {station!r} did not start the session within "
                    f"{settings.start_timeout_s:g} s; it is marked interrupted"
                )
            continue
        time.sleep(0.01)


def supervision_of_start(dashboard: bool, asked: bool | None, settings: Any) -> bool:
    """Whether a session starts supervised (see :func:`start_session`); :class:`FieldError` if it may not
    start the way it was asked."""
    if dashboard:
        if asked is False:
            raise FieldError("supervised", "a session started from the dashboard is always supervised")
        return True
    if asked is False and not settings.allow_unsupervised:
        raise FieldError(
            "supervised",
            "this service does not allow unsupervised sessions "
            "(REHAB_ALLOW_UNSUPERVISED is off): send heartbeats (POST /supervision)",
        )
    return asked if asked is not None else not settings.allow_unsupervised


def _command(
    hub: LiveHub,
    settings: Any,
    db: Any,
    sid: int,
    kind: str,
    user: Any,
    args: dict[str, Any] | None = None,
    wall: float | None = None,
    session: SessionRow | None = None,
    piped: bool = False,
) -> SessionOut:
    """Write ``kind`` for the session's runner, committing the caller's transaction with it; hand it to the
    runner over its station's pipe too when that station is this process's (at once; unless the caller did,
    ``piped``); wait for the runner's acknowledgement (if a runner may be driving the leg) and return the
    session. The pipe's copy and the store's carry one ``token``: the runner acts once."""
    args = {**(args or {}), "token": (args or {}).get("token") or uuid.uuid4().hex}
    cmd = commands.add_command(db, sid, kind, args, user_id=user.id, wall=wall, commit=False)
    db.commit()
    if hub.station is not None and not piped:
        hub.station.send(sid, {"id": cmd.id, "kind": kind, "args": args, "user_id": user.id, "wall": cmd.wall})
    s = session if session is not None else crud.get_session(db, sid)
    status = None
    if not leases.drive_may_be_on(s):
        out = CommandOut(id=cmd.id, kind=kind, acknowledged=False)  # no runner holds it: nobody to answer
    else:
        out, status = await_ack(db, cmd.id, kind, settings.command_ack_s)
    db.expire_all()
    return session_out(hub, crud.get_session(db, sid), out, status)


def _transition_handler(action: str, kind: str, verb: str):
    def handler(
        session_id: Id, user: UserDep, db: DBDep, hub: LiveDep, settings: SettingsDep, body: StopRequest | None = None
    ) -> SessionOut:
        reason = f": {body.reason}" if body and body.reason else ""
        extra: dict[str, Any] = {}
        if action == "stop":
            extra = {"ended_at": utcnow(), "end_reason": f"stopped by {user.username}{reason}"[:256]}
        if action == "resume":
            extra = {"supervision_wall": time.time()}  # a person resumed it: it is supervised now
        s = crud.transition(db, session_id, action, commit=False, **extra)
        if s.state in states.FINAL:
            leases.drop_unclaimed_lease(db, session_id)
        crud.add_event(
            db,
            session_id,
            "state",
            f"session {verb} by {user.username}{reason}",
            t=sim_time(hub, s),
            user_id=user.id,
            data={"state": s.state},
            commit=False,
        )
        crud.audit(db, user, action, "session", session_id, commit=False)
        _publish(hub, session_id, s.state)
        return _command(hub, settings, db, session_id, kind, user)

    handler.__name__ = f"{action}_session"
    handler.__doc__ = (
        f"{' | '.join(states.TRANSITIONS[action][0])} -> {states.TRANSITIONS[action][1]}; "
        "409 otherwise. ``command`` reports the runner's acknowledgement."
    )
    return handler


router.post("/sessions/{session_id}/pause", response_model=SessionOut, name="pause_session")(
    _transition_handler("pause", "pause", "paused")
)
router.post("/sessions/{session_id}/resume", response_model=SessionOut, name="resume_session")(
    _transition_handler("resume", "resume", "resumed")
)
router.post("/sessions/{session_id}/stop", response_model=SessionOut, name="stop_session")(
    _transition_handler("stop", "stop", "stopped (controlled stop)")
)


@router.post("/sessions/{session_id}/emergency-stop", response_model=SessionOut)
def emergency_stop(
    session_id: Id,
    user: UserDep,
    db: DBDep,
    hub: LiveDep,
    settings: SettingsDep,
    journal: JournalDep,
    body: StopRequest | None = None,
) -> SessionOut:
    """Cut the drive at once and latch, from any service process, whatever the session's state.

    scheduled | running | paused -> aborted, latched until ``reset`` (a start in flight never runs); a
    session that has ended but whose runner may still be braking (a controlled stop under way) is cut
    and latched too; on any other ended session it is harmless. Always 200 with the session's state;
    ``command.drive_cut`` says whether its runner confirmed the cut within ``REHAB_COMMAND_ACK_S``.

    The drive first: when this process's own station runs the session, its runner gets the stop down its
    control pipe before anything is written; then the store (the latch, the event, the command any other
    process's runner reads). A store that cannot take the stop: 503 saying whether the drive was cut and what
    was not stored; the stop is journaled next to the store and stored at the next start (the latch holds).
    """
    wall = time.time()
    reason = (body.reason if body and body.reason else "") or "operator"
    args = {"reason": f"{user.username}: {reason}", "token": uuid.uuid4().hex}
    piped = False
    if hub.station is not None:
        piped = hub.station.send(
            session_id, {"id": None, "kind": "estop", "args": args, "user_id": user.id, "wall": wall}
        )
    end_reason = f"emergency stop by {user.username}: {reason}"
    try:
        s, latched = crud.latch_emergency_stop(db, session_id, end_reason)
        if latched:
            crud.add_event(
                db,
                session_id,
                "state",
                f"EMERGENCY STOP by {user.username}: {reason}",
                cause="emergency_stop",
                t=sim_time(hub, s),
                user_id=user.id,
                data={"state": s.state},
                commit=False,
            )
            _publish(hub, session_id, s.state)
        crud.audit(db, user, "emergency_stop", "session", session_id, {"state": s.state}, commit=False)
        return _command(hub, settings, db, session_id, "estop", user, args, wall=wall, session=s, piped=True)
    except SQLAlchemyError as exc:
        db.rollback()
        ended = hub.station is not None and hub.station.ended_here(session_id)
        raise estop_not_stored(journal, session_id, user, reason, end_reason, piped, exc, ended=ended) from exc


def estop_not_stored(
    journal: EstopJournal,
    sid: int,
    user: Any,
    reason: str,
    end_reason: str,
    piped: bool,
    exc: Exception,
    ended: bool = False,
) -> Unavailable:
    """An emergency stop the store did not take: journal it (``app.store.guard.EstopJournal``, replayed at the
    next start) and say what was done and what was not (HTTP 503). ``ended``: the session's runner was this
    station's and has ended (its process, and the drive with it)."""
    where = journal.append(
        {"session_id": sid, "reason": end_reason, "user_reason": reason, "user_id": user.id, "username": user.username}
    )
    log.critical("emergency stop of session %s not stored (%s); drive cut through the pipe: %s", sid, exc, piped)
    if piped:
        drive = "the drive was cut: the stop went down this station's control pipe to the session's runner"
    elif ended:
        drive = "its runner on this station had already ended, and its drive with it"
    else:
        drive = (
            "the session's runner is not this process's: the stop reaches it only through the store, which "
            "failed - use the robot's hardware stop"
        )
    return Unavailable(
        f"EMERGENCY STOP of session {sid}: {drive}. NOT stored: the latch, the session's end, "
        f"its event and the command ({store_error_text(exc)}). The stop was {where}."
    )


@router.post("/sessions/{session_id}/reset", response_model=SessionOut)
def reset_session(
    session_id: Id, user: UserDep, db: DBDep, hub: LiveDep, settings: SettingsDep, body: StopRequest | None = None
) -> SessionOut:
    """Clear a latched emergency stop (the session stays aborted; nothing restarts). 409 if none is latched."""
    from sqlalchemy import update

    s = crud.get_session(db, session_id)
    res = db.execute(
        update(SessionRow)
        .where(SessionRow.id == session_id, SessionRow.estop_latched.is_(True))
        .values(estop_latched=False)
    )
    if res.rowcount != 1:
        db.rollback()
        raise Conflict("no emergency stop is latched on this session")
    reason = f": {body.reason}" if body and body.reason else ""
    crud.add_event(
        db,
        session_id,
        "safety",
        f"emergency stop reset by {user.username}{reason}",
        cause="reset",
        t=s.sim_t,
        user_id=user.id,
        commit=False,
    )
    crud.audit(db, user, "reset", "session", session_id, commit=False)
    return _command(hub, settings, db, session_id, "reset", user)


@router.post("/sessions/{session_id}/disturbance", response_model=SessionOut)
def disturb(
    session_id: Id, body: DisturbanceRequest, user: UserDep, db: DBDep, hub: LiveDep, settings: SettingsDep
) -> SessionOut:
    """Apply an external torque pulse to a live session's simulated leg (409 if it is not live)."""
    s = crud.get_session(db, session_id)
    if s.state not in states.LIVE or not leases.drive_may_be_on(s):
        raise Conflict(f"cannot disturb a session that is {s.state}")
    crud.audit(db, user, "disturb", "session", session_id, body.model_dump(), commit=False)
    return _command(
        hub,
        settings,
        db,
        session_id,
        "disturb",
        user,
        {"joint": JOINT_INDEX[body.joint], "magnitude": body.magnitude_nm, "duration": body.duration_s},
    )


@router.post("/sessions/{session_id}/guidance", response_model=SessionOut)
def set_guidance(
    session_id: Id, body: GuidanceRequest, user: UserDep, db: DBDep, hub: LiveDep, settings: SettingsDep
) -> SessionOut:
    """Set the guidance of a live assist-as-needed or active-assist session [0-100 %] from now on (audited;
    assist-as-needed adapts on from it at the next repetition end). 409 if the session is not live or its
    mode has no guidance; ``command.applied`` says whether its runner took it."""
    s = crud.get_session(db, session_id)
    if s.state not in states.LIVE or not leases.drive_may_be_on(s):
        raise Conflict(f"cannot change the guidance of a session that is {s.state}")
    mode = (crud.get_prescription(db, s.prescription_id).spec or {}).get("mode", "passive")
    if mode not in GUIDED_MODES:
        raise Conflict(f"this session's mode ({mode}) gives no guidance to change")
    crud.audit(db, user, "guidance", "session", session_id, {"guidance_pct": body.guidance_pct}, commit=False)
    return _command(hub, settings, db, session_id, "guidance", user, {"guidance_pct": body.guidance_pct})
