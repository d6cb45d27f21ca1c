"""SQLAlchemy 2 ORM models of the clinic store.

Times are naive UTC ``datetime`` values (the API renders them with a ``Z``).
Full-rate samples live in :class:`SampleChunk` rows, each holding at most one
flush interval (<= 1 s) of samples as a compressed float32 block (see
:mod:`app.store.samples`), committed as it is produced; in the same
transaction go the chunk's rows of the session's min / max / mean pyramid
(:class:`SampleEnvelope`) and its running statistics (:class:`SessionStats`).

Live sessions run in runner processes that may belong to another service
process than the one answering a request; the store is how they meet (see
``app/live/station.py``): every live session has an owner (``Session.station``)
and a lease (``Session.lease_expires_at``) its runner renews; requests reach
the runner as :class:`SessionCommand` rows; its live state reaches other
processes through :class:`LiveMessage` rows (SQLite) or ``NOTIFY`` (PostgreSQL);
every service process registers itself as a :class:`ServiceProcess`.
"""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
    false,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


def utcnow() -> datetime:
    """Current time as naive UTC."""
    return datetime.now(timezone.utc).replace(tzinfo=None)


class Base(DeclarativeBase):
    """Declarative base of every table."""


class User(Base):
    """A therapist account."""

    __tablename__ = "users"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True, nullable=False)
    password_hash: Mapped[str] = mapped_column(String(256), nullable=False)
    is_admin: Mapped[bool] = mapped_column(Boolean, default=False, nullable=False)
    is_active: Mapped[bool] = mapped_column(Boolean, default=True, nullable=False)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, nullable=False)


class AuthToken(Base):
    """An issued bearer token / session cookie; only its SHA-256 is stored."""

    __tablename__ = "auth_tokens"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True, nullable=False)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), nullable=False)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, nullable=False)
    expires_at: Mapped[datetime] = mapped_column(DateTime, nullable=False)
    revoked: Mapped[bool] = mapped_column(Boolean, default=False, nullable=False)


class AuditEntry(Base):
    """Who read or changed which patient or session, and when."""

    __tablename__ = "audit_log"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    ts: Mapped[datetime] = mapped_column(DateTime, default=utcnow, nullable=False, index=True)
    user_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    username: Mapped[str | None] = mapped_column(String(64), nullable=True)
    action: Mapped[str] = mapped_column(String(32), nullable=False)
    entity_type: Mapped[str] = mapped_column(String(32), nullable=False)
    entity_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    detail: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)

    __table_args__ = (Index("ix_audit_entity", "entity_type", "entity_id"),)


class StoredPatient(Base):
    """A pseudonymous patient with assessed passive ROM limits (clinical degrees)."""

    __tablename__ = "patients"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    code: Mapped[str] = mapped_column(String(64), unique=True, nullable=False)
    leg_side: Mapped[str] = mapped_column(String(8), nullable=False)
    body_mass_kg: Mapped[float] = mapped_column(Float, nullable=False)
    height_m: Mapped[float] = mapped_column(Float, nullable=False)
    hip_flexion_min_deg: Mapped[float] = mapped_column(Float, nullable=False)
    hip_flexion_max_deg: Mapped[float] = mapped_column(Float, nullable=False)
    knee_flexion_min_deg: Mapped[float] = mapped_column(Float, nullable=False)
    knee_flexion_max_deg: Mapped[float] = mapped_column(Float, nullable=False)
    ankle_dorsiflexion_min_deg: Mapped[float] = mapped_column(Float, nullable=False)
    ankle_dorsiflexion_max_deg: Mapped[float] = mapped_column(Float, nullable=False)
    notes: Mapped[str] = mapped_column(Text, default="", nullable=False)
    #: the joint being treated (hip, knee, ankle), if one is: the exercise page opens on it
    treated_joint: Mapped[str | None] = mapped_column(String(8), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, nullable=False)
    updated_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, onupdate=utcnow, nullable=False)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)


class Protocol(Base):
    """A patient's saved prescription (a template), with an optional progression of its range.

    ``spec`` is a prescription body without ``patient_id``. The progression adds ``progression_deg`` per
    completed session of this protocol to the end(s) of each range named by ``progression_end``, never beyond
    the patient's assessed limits (``app.clinic.protocols``). Protocols are archived, never deleted.
    """

    __tablename__ = "protocols"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id", ondelete="CASCADE"), nullable=False, index=True)
    name: Mapped[str] = mapped_column(String(120), nullable=False)
    spec: Mapped[dict[str, Any]] = mapped_column(JSON, nullable=False)
    progression_deg: Mapped[float] = mapped_column(Float, default=0.0, nullable=False)
    progression_end: Mapped[str] = mapped_column(String(16), default="flexion", nullable=False)
    archived: Mapped[bool] = mapped_column(Boolean, default=False, nullable=False)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, nullable=False)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)


class Prescription(Base):
    """A validated exercise prescription; ``spec`` is the accepted request body."""

    __tablename__ = "prescriptions"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id", ondelete="CASCADE"), nullable=False, index=True)
    exercise_type: Mapped[str] = mapped_column(String(32), nullable=False)
    controller: Mapped[str] = mapped_column(String(16), nullable=False)
    spec: Mapped[dict[str, Any]] = mapped_column(JSON, nullable=False)
    derived: Mapped[dict[str, Any]] = mapped_column(JSON, nullable=False)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, nullable=False)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)
    #: the protocol this prescription was made from, if any (protocols are never deleted)
    protocol_id: Mapped[int | None] = mapped_column(Integer, nullable=True, index=True)


class Session(Base):
    """One exercise session; ``state`` follows the machine in :mod:`app.live.states`."""

    __tablename__ = "sessions"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id", ondelete="CASCADE"), nullable=False, index=True)
    prescription_id: Mapped[int] = mapped_column(ForeignKey("prescriptions.id", ondelete="CASCADE"), nullable=False)
    state: Mapped[str] = mapped_column(String(16), nullable=False, index=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, nullable=False, index=True)
    started_at: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    ended_at: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)
    estop_latched: Mapped[bool] = mapped_column(Boolean, default=False, nullable=False)
    end_reason: Mapped[str | None] = mapped_column(String(256), nullable=True)
    sim_t: Mapped[float] = mapped_column(Float, default=0.0, nullable=False)
    summary: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    limits: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    #: the service process (station) that owns the live session and runs its control loop
    station: Mapped[str | None] = mapped_column(String(128), nullable=True, index=True)
    #: until when the owner's claim holds; its runner renews it (expired: the session is interrupted)
    lease_expires_at: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    #: the runner process, once it has taken the lease and runs the loop
    runner_pid: Mapped[int | None] = mapped_column(Integer, nullable=True)
    #: the runner's latest status (refreshed with the lease)
    live: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    #: supervised by a dashboard page: paused when none has been heard for REHAB_SUPERVISION_TIMEOUT_S
    supervised: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false(), nullable=False)
    #: wall time (Unix s) of the last heartbeat of a page supervising it
    supervision_wall: Mapped[float | None] = mapped_column(Float, nullable=True)

    __table_args__ = (
        # one leg, one robot: a patient has at most one running or paused session (enforced by the store, so
        # two concurrent starts cannot both win)
        Index(
            "uq_live_session_per_patient",
            "patient_id",
            unique=True,
            sqlite_where=text("state IN ('running', 'paused')"),
            postgresql_where=text("state IN ('running', 'paused')"),
        ),
    )


class SessionEvent(Base):
    """Something that happened in a session: a state change, a safety trip, a note."""

    __tablename__ = "session_events"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), nullable=False, index=True)
    ts: Mapped[datetime] = mapped_column(DateTime, default=utcnow, nullable=False)
    t: Mapped[float | None] = mapped_column(Float, nullable=True)
    kind: Mapped[str] = mapped_column(String(16), nullable=False)
    cause: Mapped[str | None] = mapped_column(String(32), nullable=True)
    message: Mapped[str] = mapped_column(Text, nullable=False)
    data: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    user_id: Mapped[int | None] = mapped_column(Integer, nullable=True)


class SessionNote(Base):
    """The therapist's part of a session's clinical record: who treated, and their comments."""

    __tablename__ = "session_notes"
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True)
    therapist: Mapped[str] = mapped_column(String(120), default="", nullable=False)
    comments: Mapped[str] = mapped_column(Text, default="", nullable=False)
    updated_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, onupdate=utcnow, nullable=False)
    updated_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)


class SampleChunk(Base):
    """A block of consecutive full-rate samples of one session (<= 1 s)."""

    __tablename__ = "sample_chunks"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), nullable=False)
    seq: Mapped[int] = mapped_column(Integer, nullable=False)
    t0: Mapped[float] = mapped_column(Float, nullable=False)
    t1: Mapped[float] = mapped_column(Float, nullable=False)
    n: Mapped[int] = mapped_column(Integer, nullable=False)
    first_index: Mapped[int] = mapped_column(Integer, nullable=False)
    data: Mapped[bytes] = mapped_column(LargeBinary, nullable=False)

    __table_args__ = (
        UniqueConstraint("session_id", "seq", name="uq_chunk_seq"),
        Index("ix_chunk_session_t", "session_id", "t0"),
    )


class StoredComparison(Base):
    """CGPD vs IDPD vs fuzzy on one exercise and scenario: metrics and curves."""

    __tablename__ = "comparisons"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, nullable=False)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)
    prescription_id: Mapped[int | None] = mapped_column(
        ForeignKey("prescriptions.id", ondelete="SET NULL"), nullable=True
    )
    scenario: Mapped[str] = mapped_column(String(16), nullable=False)
    request: Mapped[dict[str, Any]] = mapped_column(JSON, nullable=False)
    metrics: Mapped[dict[str, Any]] = mapped_column(JSON, nullable=False)
    curves: Mapped[dict[str, Any]] = mapped_column(JSON, nullable=False)


class ServiceProcess(Base):
    """A running ``rehab serve`` process: its name (a station's name), roles, heartbeat and, for a station,
    whether its runner processes are ready."""

    __tablename__ = "service_processes"
    name: Mapped[str] = mapped_column(String(128), primary_key=True)
    roles: Mapped[str] = mapped_column(String(32), nullable=False)  #: "api", "station" or "api,station"
    host: Mapped[str] = mapped_column(String(256), nullable=False)
    pid: Mapped[int] = mapped_column(Integer, nullable=False)
    started_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, nullable=False)
    heartbeat_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, nullable=False)
    version: Mapped[str] = mapped_column(String(32), nullable=False, default="")
    #: a station's runner processes: "preparing", "ready" or "failed" (``app.live.station``); None without one
    runners: Mapped[str | None] = mapped_column(String(16), nullable=True)
    #: why they could not be prepared
    runners_detail: Mapped[str | None] = mapped_column(String(256), nullable=True)


class LoginThrottle(Base):
    """The failed logins of one username or client address (``app.api.throttle``), counted by every API
    process on the store. Times are wall-clock Unix seconds."""

    __tablename__ = "login_throttle"
    key: Mapped[str] = mapped_column(String(128), primary_key=True)  #: "user:<name>" or "ip:<address>"
    failures: Mapped[list[float]] = mapped_column(JSON, nullable=False)  #: the failures within the window
    locked_until: Mapped[float] = mapped_column(Float, nullable=False, default=0.0)
    lockouts: Mapped[int] = mapped_column(Integer, nullable=False, default=0)  #: lock-outs so far (back-off)
    last: Mapped[float] = mapped_column(Float, nullable=False, default=0.0)  #: the latest failure

    __table_args__ = (Index("ix_login_throttle_last", "last"),)


class SessionCommand(Base):
    """A request for the runner that owns a session (start, pause, resume, stop, estop, disturb, reset, ...).

    ``wall`` is the requesting process's ``time.time()`` (for the request-to-action latency);
    ``taken_at`` is set by the runner (or station) that acted on it.
    """

    __tablename__ = "session_commands"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), nullable=False)
    station: Mapped[str | None] = mapped_column(String(128), nullable=True)
    kind: Mapped[str] = mapped_column(String(16), nullable=False)
    args: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    user_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, nullable=False)
    wall: Mapped[float] = mapped_column(Float, nullable=False)
    taken_at: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    #: one per request: the copy sent down a station's control pipe carries it too, so the runner acts once
    token: Mapped[str | None] = mapped_column(String(32), nullable=True)

    __table_args__ = (
        Index("ix_command_session", "session_id", "id"),
        Index("ix_command_station_open", "station", "taken_at"),
        Index("ix_command_token", "session_id", "token"),
    )


class LiveMessage(Base):
    """A runner's live message (state or event) for the other processes on a SQLite store (an outbox, polled)."""

    __tablename__ = "live_outbox"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(Integer, nullable=False)
    wall: Mapped[float] = mapped_column(Float, nullable=False)
    payload: Mapped[str] = mapped_column(Text, nullable=False)


class SampleEnvelope(Base):
    """One row of a session's min / max / mean pyramid (see :mod:`app.store.pyramid`), written with the chunks."""

    __tablename__ = "sample_envelopes"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), nullable=False)
    level: Mapped[int] = mapped_column(Integer, nullable=False)
    seq: Mapped[int] = mapped_column(Integer, nullable=False)
    first_index: Mapped[int] = mapped_column(Integer, nullable=False)
    n: Mapped[int] = mapped_column(Integer, nullable=False)
    t0: Mapped[float] = mapped_column(Float, nullable=False)
    t1: Mapped[float] = mapped_column(Float, nullable=False)
    data: Mapped[bytes] = mapped_column(LargeBinary, nullable=False)

    __table_args__ = (
        UniqueConstraint("session_id", "level", "seq", name="uq_envelope_seq"),
        Index("ix_envelope_t", "session_id", "level", "t0"),
        Index("ix_envelope_index", "session_id", "level", "first_index"),
    )


class SessionStats(Base):
    """Running statistics of a session's stored samples, folded chunk by chunk (see :mod:`app.store.stats`)."""

    __tablename__ = "session_stats"
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True)
    chunks: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    samples: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    last_seq: Mapped[int] = mapped_column(Integer, nullable=False, default=-1)
    t_first: Mapped[float | None] = mapped_column(Float, nullable=True)
    t_last: Mapped[float | None] = mapped_column(Float, nullable=True)
    sample_interval_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    #: :meth:`app.live.summary.SummaryAccumulator.state` after the last chunk
    summary_state: Mapped[dict[str, Any]] = mapped_column(JSON, nullable=False)
