"""Who runs what: the service-process registry, the lease of every live session, and the reaping of expired ones.

Every ``rehab serve`` process registers a :class:`ServiceProcess` row under
its name (a station's name: ``--station``, default ``host:port``) and renews
its heartbeat. A live session belongs to one station (``Session.station``);
its runner renews ``Session.lease_expires_at`` at least every second. A lease
that expires means the runner is gone (its process was killed, its machine
lost power or its store connection): any process may then mark the session
*interrupted* (:func:`reap_expired`), and only then. Its samples stay.

Times are each process's UTC clock: the processes sharing a store must keep
their clocks synchronised (NTP) well within the lease (3 s by default).
"""

from __future__ import annotations

import time
from datetime import datetime, timedelta
from typing import Any, Sequence

from sqlalchemy import delete, func, select, update
from sqlalchemy.orm import Session as DB

from app.errors import Conflict
from app.live import states
from app.store.crud import add_event
from app.store.models import SampleChunk, ServiceProcess, Session, utcnow


def register_process(
    db: DB, name: str, roles: str, host: str, pid: int, stale_s: float, version: str = "", runners: str | None = None
) -> None:
    """Register this process as ``name``; :class:`Conflict` if a live process (fresh heartbeat) holds that name.
    ``runners``: a station's runner processes' state (``app.live.station``), ``None`` without a station."""
    now = utcnow()
    row = db.get(ServiceProcess, name)
    if row is not None:
        if row.heartbeat_at > now - timedelta(seconds=stale_s) and (row.host, row.pid) != (host, pid):
            raise Conflict(
                f"station {name!r} is already running (pid {row.pid} on {row.host}, heartbeat "
                f"{(now - row.heartbeat_at).total_seconds():.1f} s ago); give this one another name "
                "with --station or REHAB_STATION"
            )
        row.roles, row.host, row.pid, row.started_at, row.heartbeat_at, row.version = (
            roles,
            host,
            pid,
            now,
            now,
            version,
        )
        row.runners, row.runners_detail = runners, None
    else:
        db.add(
            ServiceProcess(
                name=name,
                roles=roles,
                host=host,
                pid=pid,
                started_at=now,
                heartbeat_at=now,
                version=version,
                runners=runners,
            )
        )
    db.commit()


def heartbeat_process(db: DB, name: str, pid: int, **values: Any) -> bool:
    """Renew this process's heartbeat (and store ``values``: its runners' state); False if its row was taken
    over or removed."""
    res = db.execute(
        update(ServiceProcess)
        .where(ServiceProcess.name == name, ServiceProcess.pid == pid)
        .values(heartbeat_at=utcnow(), **values)
    )
    db.commit()
    return res.rowcount == 1


def unregister_process(db: DB, name: str, pid: int) -> None:
    """Remove this process's row (a clean shutdown)."""
    db.execute(delete(ServiceProcess).where(ServiceProcess.name == name, ServiceProcess.pid == pid))
    db.commit()


def live_processes(db: DB, stale_s: float, role: str | None = None) -> Sequence[ServiceProcess]:
    """Registered processes with a heartbeat younger than ``stale_s`` (optionally only those with ``role``)."""
    stmt = select(ServiceProcess).where(ServiceProcess.heartbeat_at > utcnow() - timedelta(seconds=stale_s))
    rows = db.scalars(stmt.order_by(ServiceProcess.name)).all()
    return [r for r in rows if role is None or role in r.roles.split(",")]


def live_count(db: DB, station: str) -> int:
    """Number of running or paused sessions owned by ``station``."""
    return int(
        db.scalar(select(func.count(Session.id)).where(Session.station == station, Session.state.in_(states.LIVE))) or 0
    )


def take_lease(db: DB, sid: int, station: str, pid: int, lease_s: float, live: dict[str, Any] | None = None) -> bool:
    """The runner's claim before its first tick: the session is still live and owned by ``station``.
    ``live`` is the runner's first status, stored with the claim so that a session with a runner always
    shows one (before its first renewal, and in processes its telemetry has not reached yet)."""
    res = db.execute(
        update(Session)
        .where(
            Session.id == sid, Session.station == station, Session.state.in_(states.LIVE), Session.runner_pid.is_(None)
        )
        .values(
            runner_pid=pid,
            lease_expires_at=utcnow() + timedelta(seconds=lease_s),
            live=live,
            # the supervision's clock starts when the leg starts to move (a start may take seconds)
            supervision_wall=time.time(),
        )
    )
    db.commit()
    return res.rowcount == 1


def renew_lease(db: DB, sid: int, station: str, pid: int, lease_s: float, commit: bool = True, **values: Any) -> bool:
    """Extend the lease of a session this runner holds (and store ``values``, e.g. its live status).

    False when the lease is no longer this runner's: the session ended, or was interrupted by another
    process after the lease expired. The runner must then stop its drive.
    """
    res = db.execute(
        update(Session)
        .where(Session.id == sid, Session.station == station, Session.runner_pid == pid)
        .values(lease_expires_at=utcnow() + timedelta(seconds=lease_s), **values)
    )
    if commit:
        db.commit()
    return res.rowcount == 1


def release_lease(db: DB, sid: int, pid: int, commit: bool = True) -> None:
    """The runner has stopped its drive and ended: nothing of this session may still move."""
    db.execute(update(Session).where(Session.id == sid, Session.runner_pid == pid).values(lease_expires_at=None))
    if commit:
        db.commit()


def drop_unclaimed_lease(db: DB, sid: int) -> None:
    """An ended session whose runner never took its lease (stopped while starting): no drive can come on
    (a runner only takes the lease of a live session), so the start's grace lease goes. The caller commits."""
    db.execute(
        update(Session)
        .where(Session.id == sid, Session.runner_pid.is_(None), Session.state.in_(states.FINAL))
        .values(lease_expires_at=None)
    )


def drive_may_be_on(s: Session, now: datetime | None = None) -> bool:
    """Whether a runner may still be driving this session's leg (a lease that has not expired)."""
    return s.lease_expires_at is not None and s.lease_expires_at > (now or utcnow())


def interrupt(db: DB, sid: int, reason: str, *, only_expired: bool = False) -> bool:
    """Mark a live session interrupted (samples kept, up to the last stored chunk); False if it was not live."""
    now = utcnow()
    cond = [Session.id == sid, Session.state.in_(states.LIVE)]
    if only_expired:
        cond.append((Session.lease_expires_at.is_(None)) | (Session.lease_expires_at < now))
    last_t = float(db.scalar(select(func.max(SampleChunk.t1)).where(SampleChunk.session_id == sid)) or 0.0)
    res = db.execute(
        update(Session)
        .where(*cond)
        .values(state=states.INTERRUPTED, ended_at=now, sim_t=last_t, end_reason=reason[:256])
    )
    if res.rowcount != 1:
        db.rollback()
        return False
    add_event(
        db,
        sid,
        "state",
        f"session interrupted: {reason}; samples are kept up to t={last_t:.3f} s",
        t=last_t,
        data={"state": states.INTERRUPTED},
        commit=False,
    )
    db.commit()
    return True


def reap_expired(db: DB) -> list[int]:
    """Interrupt every live session whose lease has expired (or that has none: left by an older version)."""
    now = utcnow()
    rows = db.execute(
        select(Session.id, Session.station).where(
            Session.state.in_(states.LIVE), (Session.lease_expires_at.is_(None)) | (Session.lease_expires_at < now)
        )
    ).all()
    done = []
    for sid, station in rows:
        who = f"station {station!r}" if station else "its station"
        if interrupt(db, sid, f"{who} stopped renewing the lease of its runner", only_expired=True):
            done.append(sid)
    return done
