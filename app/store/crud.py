"""Storage operations (no HTTP here): accounts, audit, patients, protocols, prescriptions,
sessions with compare-and-set state transitions, events, session notes, sample chunks, comparisons."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any, Iterable, Sequence, TypeVar

import numpy as np
from sqlalchemy import Select, case, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session as DB

from app.store import pyramid, samples, stats
from app.live import states
from app.errors import Conflict, NotFound
from app.store.models import (
    AuditEntry,
    AuthToken,
    Prescription,
    Protocol,
    SampleChunk,
    Session,
    SessionEvent,
    SessionNote,
    StoredComparison,
    StoredPatient,
    User,
    utcnow,
)
from app.store.credentials import hash_password, new_token, token_digest

T = TypeVar("T")


def _found(db: DB, model: type[T], key: int, what: str) -> T:
    """The row of ``model`` with primary key ``key``, or :class:`NotFound` naming it as ``what``."""
    row = db.get(model, key)
    if row is None:
        raise NotFound(f"{what} {key} not found")
    return row


def _page(db: DB, stmt: Select[Any], order: Any, offset: int, limit: int) -> tuple[int, Sequence[Any]]:
    """The total count of ``stmt``'s rows and the page ``offset``…``offset + limit`` of them in ``order``."""
    total = db.scalar(select(func.count()).select_from(stmt.subquery())) or 0
    return int(total), db.scalars(stmt.order_by(order).offset(offset).limit(limit)).all()


# ---------------------------------------------------------------- users and tokens
def create_user(db: DB, username: str, password: str, is_admin: bool = False) -> User:
    """Create an account; :class:`Conflict` if the username exists."""
    user = User(username=username, password_hash=hash_password(password), is_admin=is_admin)
    db.add(user)
    try:
        db.commit()
    except IntegrityError:
        db.rollback()
        raise Conflict(f"username {username!r} already exists") from None
    return user


def user_by_name(db: DB, username: str) -> User | None:
    """Account by username."""
    return db.scalar(select(User).where(User.username == username))


def count_users(db: DB) -> int:
    """Number of accounts."""
    return int(db.scalar(select(func.count(User.id))) or 0)


def issue_token(db: DB, user: User, ttl_s: int) -> str:
    """Store a new token's digest and return the token."""
    token = new_token()
    db.add(AuthToken(token_hash=token_digest(token), user_id=user.id, expires_at=utcnow() + timedelta(seconds=ttl_s)))
    db.commit()
    return token


def user_for_token(db: DB, token: str) -> User | None:
    """The active user a live token belongs to, else ``None`` (one query)."""
    return db.scalar(
        select(User)
        .join(AuthToken, AuthToken.user_id == User.id)
        .where(
            AuthToken.token_hash == token_digest(token),
            AuthToken.revoked.is_(False),
            AuthToken.expires_at >= utcnow(),
            User.is_active.is_(True),
        )
    )


def revoke_token(db: DB, token: str) -> None:
    """Revoke a token (logout)."""
    db.execute(update(AuthToken).where(AuthToken.token_hash == token_digest(token)).values(revoked=True))
    db.commit()


# ---------------------------------------------------------------- audit
def audit(
    db: DB,
    user: User | None,
    action: str,
    entity_type: str,
    entity_id: int | None,
    detail: dict[str, Any] | None = None,
    commit: bool = True,
) -> None:
    """Record who did what to which entity."""
    db.add(
        AuditEntry(
            user_id=user.id if user else None,
            username=user.username if user else None,
            action=action,
            entity_type=entity_type,
            entity_id=entity_id,
            detail=detail,
        )
    )
    if commit:
        db.commit()


def list_audit(
    db: DB, entity_type: str | None, entity_id: int | None, offset: int, limit: int
) -> tuple[int, Sequence[AuditEntry]]:
    """Audit entries, newest first."""
    q = select(AuditEntry)
    if entity_type:
        q = q.where(AuditEntry.entity_type == entity_type)
    if entity_id is not None:
        q = q.where(AuditEntry.entity_id == entity_id)
    return _page(db, q, AuditEntry.id.desc(), offset, limit)


# ---------------------------------------------------------------- patients
def create_patient(db: DB, values: dict[str, Any], user: User) -> StoredPatient:
    """Store a patient; :class:`Conflict` on a duplicate code."""
    p = StoredPatient(**values, created_by=user.id)
    db.add(p)
    try:
        db.flush()
    except IntegrityError:
        db.rollback()
        raise Conflict(f"A patient with the code {values.get('code')!r} already exists: choose another code") from None
    audit(db, user, "create", "patient", p.id, {"code": p.code}, commit=False)
    db.commit()
    return p


def get_patient(db: DB, patient_id: int) -> StoredPatient:
    """Patient by id or :class:`NotFound`."""
    return _found(db, StoredPatient, patient_id, "patient")


def list_patients(db: DB, q: str | None, offset: int, limit: int) -> tuple[int, Sequence[StoredPatient]]:
    """Patients whose code contains ``q`` (case-insensitive)."""
    stmt = select(StoredPatient)
    if q:
        esc = q.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_")
        stmt = stmt.where(func.lower(StoredPatient.code).like(f"%{esc.lower()}%", escape="\\"))
    return _page(db, stmt, StoredPatient.code, offset, limit)


# ---------------------------------------------------------------- protocols
def create_protocol(
    db: DB,
    patient: StoredPatient,
    name: str,
    spec: dict[str, Any],
    progression_deg: float,
    progression_end: str,
    user: User,
) -> Protocol:
    """Store a patient's protocol (``spec``: a validated prescription body without ``patient_id``)."""
    p = Protocol(
        patient_id=patient.id,
        name=name,
        spec=spec,
        progression_deg=progression_deg,
        progression_end=progression_end,
        created_by=user.id,
    )
    db.add(p)
    db.flush()
    audit(db, user, "create", "protocol", p.id, {"patient_id": patient.id, "name": name}, commit=False)
    db.commit()
    return p


def get_protocol(db: DB, pid: int) -> Protocol:
    """Protocol by id or :class:`NotFound`."""
    return _found(db, Protocol, pid, "protocol")


def list_protocols(db: DB, patient_id: int, archived: bool = False) -> Sequence[Protocol]:
    """A patient's protocols, newest first (archived ones only if asked)."""
    stmt = select(Protocol).where(Protocol.patient_id == patient_id)
    if not archived:
        stmt = stmt.where(Protocol.archived.is_(False))
    return db.scalars(stmt.order_by(Protocol.id.desc())).all()


def completed_sessions_of_protocol(db: DB, protocol_id: int) -> int:
    """How many sessions of prescriptions made from the protocol completed (what its progression counts)."""
    return int(
        db.scalar(
            select(func.count(Session.id))
            .join(Prescription, Session.prescription_id == Prescription.id)
            .where(Prescription.protocol_id == protocol_id, Session.state == states.COMPLETED)
        )
        or 0
    )


# ---------------------------------------------------------------- prescriptions
def create_prescription(
    db: DB,
    patient: StoredPatient,
    spec: dict[str, Any],
    derived: dict[str, Any],
    user: User,
    protocol_id: int | None = None,
) -> Prescription:
    """Store a validated prescription (made from ``protocol_id``, if given)."""
    p = Prescription(
        patient_id=patient.id,
        exercise_type=spec["exercise_type"],
        controller=spec["controller"],
        spec=spec,
        derived=derived,
        created_by=user.id,
        protocol_id=protocol_id,
    )
    db.add(p)
    db.flush()
    audit(
        db, user, "create", "prescription", p.id, {"patient_id": patient.id, "protocol_id": protocol_id}, commit=False
    )
    db.commit()
    return p


def get_prescription(db: DB, pid: int) -> Prescription:
    """Prescription by id or :class:`NotFound`."""
    return _found(db, Prescription, pid, "prescription")


def list_prescriptions(db: DB, patient_id: int | None, offset: int, limit: int) -> tuple[int, Sequence[Prescription]]:
    """Prescriptions, newest first."""
    stmt = select(Prescription)
    if patient_id is not None:
        stmt = stmt.where(Prescription.patient_id == patient_id)
    return _page(db, stmt, Prescription.id.desc(), offset, limit)


# ---------------------------------------------------------------- sessions
def create_session(db: DB, prescription: Prescription, user: User) -> Session:
    """A scheduled session of ``prescription``."""
    s = Session(
        patient_id=prescription.patient_id, prescription_id=prescription.id, state=states.SCHEDULED, created_by=user.id
    )
    db.add(s)
    db.flush()
    add_event(
        db,
        s.id,
        "state",
        f"session scheduled by {user.username}",
        t=0.0,
        user_id=user.id,
        data={"state": states.SCHEDULED},
        commit=False,
    )
    audit(db, user, "create", "session", s.id, {"prescription_id": prescription.id}, commit=False)
    db.commit()
    return s


def get_session(db: DB, sid: int) -> Session:
    """Session by id or :class:`NotFound`."""
    return _found(db, Session, sid, "session")


#: The columns a session list shows (:class:`app.api.schemas.SessionOut`, and the lease to know if it is live).
SESSION_LIST_COLUMNS = (
    Session.id,
    Session.patient_id,
    Session.prescription_id,
    Session.state,
    Session.created_at,
    Session.started_at,
    Session.ended_at,
    Session.estop_latched,
    Session.end_reason,
    Session.sim_t,
    Session.station,
    Session.live,
    Session.lease_expires_at,
    Session.runner_pid,
    Session.supervised,
)


def hear_supervision(db: DB, ids: Sequence[int], wall: float) -> list[int]:
    """A supervising page's heartbeat: ``supervision_wall`` of the live, supervised sessions among ``ids``
    becomes ``wall``; returns those it reached (committed)."""
    if not ids:
        return []
    heard = (
        db.execute(
            update(Session)
            .where(Session.id.in_(list(ids)), Session.supervised.is_(True), Session.state.in_(states.LIVE))
            .values(supervision_wall=wall)
            .returning(Session.id)
        )
        .scalars()
        .all()
    )
    db.commit()
    return sorted(int(i) for i in heard)


def live_sessions(db: DB) -> list[Any]:
    """Every running or paused session with its patient's code, oldest first (the stop bars)."""
    return list(
        db.execute(
            select(
                Session.id,
                Session.patient_id,
                StoredPatient.code.label("patient_code"),
                Session.state,
                Session.station,
                Session.supervised,
            )
            .join(StoredPatient, StoredPatient.id == Session.patient_id)
            .where(Session.state.in_(states.LIVE))
            .order_by(Session.id)
        ).all()
    )


def list_sessions(
    db: DB,
    patient_id: int | None,
    state: str | None,
    date_from: datetime | None,
    date_to: datetime | None,
    offset: int,
    limit: int,
) -> tuple[int, Sequence[Any]]:
    """Sessions filtered by patient, state and creation date, newest first: rows of
    :data:`SESSION_LIST_COLUMNS` (attribute access like a :class:`Session`; no ORM objects: a page of 50 is
    what every history view asks for, and it must be cheap)."""
    cond = []
    if patient_id is not None:
        cond.append(Session.patient_id == patient_id)
    if state:
        cond.append(Session.state == state)
    if date_from is not None:
        cond.append(Session.created_at >= date_from)
    if date_to is not None:
        cond.append(Session.created_at <= date_to)
    total = db.scalar(select(func.count(Session.id)).where(*cond)) or 0
    rows = db.execute(
        select(*SESSION_LIST_COLUMNS).where(*cond).order_by(Session.id.desc()).offset(offset).limit(limit)
    ).all()
    return int(total), rows


def transition(db: DB, sid: int, action: str, *, commit: bool = True, **values: Any) -> Session:
    """Compare-and-set state change; :class:`Conflict` (409) if the current state does not allow ``action``.

    With ``commit=False`` the change joins the caller's transaction (e.g. with the command that tells the
    runner), which the caller commits.
    """
    sources, target = states.TRANSITIONS[action]
    s = get_session(db, sid)
    res = db.execute(
        update(Session).where(Session.id == sid, Session.state.in_(sources)).values(state=target, **values)
    )
    if res.rowcount != 1:
        db.rollback()
        db.refresh(s)
        raise Conflict(f"cannot {action.replace('_', ' ')} a session that is {s.state}")
    if commit:
        db.commit()
    db.refresh(s)
    return s


def latch_emergency_stop(db: DB, sid: int, end_reason: str) -> tuple[Session, bool]:
    """The emergency stop's compare-and-set, in one statement: scheduled | running | paused -> aborted and
    latched, and a start's grace lease that no runner took is dropped (a start in flight then never runs).

    Returns the session and whether this call latched it. On a session that has ended but whose runner may
    still drive the leg (a controlled stop under way) it latches without changing the state. The caller
    commits. :class:`NotFound` for an unknown id.
    """
    sources = states.TRANSITIONS["emergency_stop"][0]
    stmt = (
        update(Session)
        .where(Session.id == sid, Session.state.in_(sources), Session.estop_latched.is_(False))
        .values(
            state=states.ABORTED,
            estop_latched=True,
            ended_at=utcnow(),
            end_reason=end_reason[:256],
            lease_expires_at=case((Session.runner_pid.is_(None), None), else_=Session.lease_expires_at),
        )
        .returning(Session)
        .execution_options(synchronize_session="fetch")
    )
    s = db.scalars(stmt).first()
    if s is not None:
        return s, True
    s = get_session(db, sid)
    from app.store.leases import drive_may_be_on

    if drive_may_be_on(s) and not s.estop_latched:
        db.execute(update(Session).where(Session.id == sid).values(estop_latched=True))
        s.estop_latched = True
        return s, True
    return s, False


def live_session_of_patient(db: DB, patient_id: int) -> Session | None:
    """The patient's running or paused session, if any (there is at most one)."""
    return db.scalar(select(Session).where(Session.patient_id == patient_id, Session.state.in_(states.LIVE)).limit(1))


def set_session_fields(db: DB, sid: int, **values: Any) -> None:
    """Update columns of a session without a state change."""
    db.execute(update(Session).where(Session.id == sid).values(**values))
    db.commit()


def latched_sessions(db: DB, patient_id: int) -> list[int]:
    """Ids of the patient's sessions with an emergency stop still latched."""
    return list(
        db.scalars(select(Session.id).where(Session.patient_id == patient_id, Session.estop_latched.is_(True))).all()
    )


# ---------------------------------------------------------------- events
def add_event(
    db: DB,
    sid: int,
    kind: str,
    message: str,
    *,
    t: float | None = None,
    cause: str | None = None,
    data: dict[str, Any] | None = None,
    user_id: int | None = None,
    commit: bool = True,
) -> SessionEvent:
    """Append a session event."""
    ev = SessionEvent(session_id=sid, kind=kind, message=message[:4000], t=t, cause=cause, data=data, user_id=user_id)
    db.add(ev)
    if commit:
        db.commit()
    return ev


def list_events(db: DB, sid: int, kind: str | None, offset: int, limit: int) -> tuple[int, Sequence[SessionEvent]]:
    """A session's events in order."""
    stmt = select(SessionEvent).where(SessionEvent.session_id == sid)
    if kind:
        stmt = stmt.where(SessionEvent.kind == kind)
    return _page(db, stmt, SessionEvent.id, offset, limit)


# ---------------------------------------------------------------- the therapist's note of a session
def get_note(db: DB, sid: int) -> SessionNote | None:
    """The therapist's note of a session, if written."""
    return db.get(SessionNote, sid)


def save_note(db: DB, sid: int, therapist: str, comments: str, user: User) -> SessionNote:
    """Write (or replace) the therapist's note of a session; the audit log keeps who changed it."""
    note = db.get(SessionNote, sid)
    if note is None:
        note = SessionNote(session_id=sid)
        db.add(note)
    note.therapist, note.comments, note.updated_by, note.updated_at = therapist, comments, user.id, utcnow()
    audit(db, user, "note", "session", sid, {"therapist": therapist, "chars": len(comments)}, commit=False)
    db.commit()
    return note


def user_name(db: DB, user_id: int | None) -> str | None:
    """The username of an account id (``None`` if unknown)."""
    if user_id is None:
        return None
    u = db.get(User, user_id)
    return u.username if u is not None else None


# ---------------------------------------------------------------- samples
def add_chunk(db: DB, sid: int, seq: int, first_index: int, t: np.ndarray, arrays: dict[str, np.ndarray]) -> None:
    """Queue one sample chunk with its pyramid rows and the session's statistics (the caller commits)."""
    db.add(
        SampleChunk(
            session_id=sid,
            seq=seq,
            t0=float(t[0]),
            t1=float(t[-1]),
            n=int(t.size),
            first_index=first_index,
            data=samples.encode(t, arrays),
        )
    )
    pyramid.index_chunk(db, sid, seq, first_index, t, arrays)
    stats.fold_chunk(db, sid, seq, t, arrays)


@dataclass
class PreparedChunk:
    """A chunk's rows, encoded before its transaction (see :func:`prepare_chunk`)."""

    rows: list[Any]
    stats: dict[str, Any]


def prepare_chunk(
    sid: int,
    seq: int,
    first_index: int,
    t: np.ndarray,
    arrays: dict[str, np.ndarray],
    indexer: pyramid.PyramidIndexer,
    folder: stats.StatsFolder,
) -> PreparedChunk:
    """Everything :func:`add_chunk` writes, computed without the store from the session's ``indexer`` and
    ``folder`` (which keep the state of the chunks before): a writer that holds no lock while it encodes."""
    chunk = SampleChunk(
        session_id=sid,
        seq=seq,
        t0=float(t[0]),
        t1=float(t[-1]),
        n=int(t.size),
        first_index=first_index,
        data=samples.encode(t, arrays),
    )
    return PreparedChunk(
        [chunk, *indexer.rows(sid, seq, first_index, t, arrays)], folder.fold(seq, t, arrays).values(sid)
    )


def write_chunk(db: DB, prepared: PreparedChunk) -> None:
    """Store a :func:`prepare_chunk` (the caller commits)."""
    db.add_all(prepared.rows)
    stats.write(db, prepared.stats)


def ensure_indexed(db: DB, sid: int) -> None:
    """Build the pyramid and statistics of a session whose chunks were stored before they existed (commits).

    Sessions stored by this release are indexed as their chunks arrive; this is a one-time pass for older stores.
    """
    if stats.get(db, sid) is not None or not db.scalar(
        select(SampleChunk.id).where(SampleChunk.session_id == sid).limit(1)
    ):
        return
    for row, t, arrs in iter_chunks(db, sid):
        pyramid.index_chunk(db, sid, row.seq, row.first_index, t, arrs)
        stats.fold_chunk(db, sid, row.seq, t, arrs)
    db.commit()


def sample_count(db: DB, sid: int) -> int:
    """Number of stored samples of a session (from its running statistics: one row, not a pass over the chunks)."""
    st = stats.get(db, sid)
    if st is not None:
        return int(st.samples)
    return int(db.scalar(select(func.coalesce(func.sum(SampleChunk.n), 0)).where(SampleChunk.session_id == sid)) or 0)


def iter_chunks(
    db: DB,
    sid: int,
    first: int = 0,
    last: int | None = None,
    t_from: float | None = None,
    t_to: float | None = None,
    batch: int = 64,
) -> Iterable[tuple[SampleChunk, np.ndarray, dict]]:
    """Decoded chunks overlapping sample indices ``[first, last)`` and times ``[t_from, t_to]``, in order.

    Pages by chunk ``seq`` (an index seek per page), starting at the chunk the pyramid locates for the window.
    """
    stmt = select(SampleChunk).where(SampleChunk.session_id == sid, SampleChunk.first_index + SampleChunk.n > first)
    if t_from is not None:
        stmt = stmt.where(SampleChunk.t1 >= t_from)
    after = pyramid.start_seq(db, sid, first, t_from) - 1
    while True:
        rows = db.scalars(stmt.where(SampleChunk.seq > after).order_by(SampleChunk.seq).limit(batch)).all()
        if not rows:
            return
        for row in rows:
            if (last is not None and row.first_index >= last) or (t_to is not None and row.t0 > t_to):
                return
            t, arrs = samples.decode(row.data)
            yield row, t, arrs
        after = rows[-1].seq


def read_samples(
    db: DB, sid: int, offset: int, limit: int, decimate: int, t_from: float | None, t_to: float | None
) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """Samples with global index in ``offset + decimate * k`` (k < limit), optionally within [t_from, t_to].

    Returns ``(t, arrays, indices)``.
    """
    last = offset + limit * decimate
    ts, parts, idxs = [], {f: [] for f in samples.FIELDS}, []
    have = 0
    for row, t, arrs in iter_chunks(db, sid, offset, last if t_from is None and t_to is None else None, t_from, t_to):
        gi = row.first_index + np.arange(row.n)
        keep = (gi >= offset) & ((gi - offset) % decimate == 0)
        if t_from is not None:
            keep &= t >= t_from
        if t_to is not None:
            keep &= t <= t_to
        sel = np.nonzero(keep)[0][: max(0, limit - have)]
        if sel.size:
            ts.append(t[sel])
            idxs.append(gi[sel])
            for f in samples.FIELDS:
                parts[f].append(arrs[f][sel])
            have += sel.size
        if have >= limit:
            break
    if not ts:
        return np.zeros(0), {f: np.zeros((0, 3)) for f in samples.FIELDS}, np.zeros(0, dtype=int)
    return (np.concatenate(ts), {f: np.concatenate(parts[f]) for f in samples.FIELDS}, np.concatenate(idxs))


# ---------------------------------------------------------------- comparisons
def create_comparison(
    db: DB,
    user: User,
    prescription_id: int | None,
    scenario: str,
    request: dict[str, Any],
    metrics: dict[str, Any],
    curves: dict[str, Any],
) -> StoredComparison:
    """Store a comparison run."""
    c = StoredComparison(
        created_by=user.id,
        prescription_id=prescription_id,
        scenario=scenario,
        request=request,
        metrics=metrics,
        curves=curves,
    )
    db.add(c)
    db.flush()
    audit(db, user, "create", "comparison", c.id, {"scenario": scenario}, commit=False)
    db.commit()
    return c


def get_comparison(db: DB, cid: int) -> StoredComparison:
    """Comparison by id or :class:`NotFound`."""
    return _found(db, StoredComparison, cid, "comparison")


def list_comparisons(db: DB, offset: int, limit: int) -> tuple[int, Sequence[StoredComparison]]:
    """Comparisons, newest first."""
    return _page(db, select(StoredComparison), StoredComparison.id.desc(), offset, limit)
