"""Requests for a session's runner, through the store: any API process writes them, the owning runner acts.

A command row is written in the same transaction as the state change it
carries out (the compare-and-set of :func:`app.store.crud.transition`), so
nothing accepted is lost: a runner that starts late, or polls, still finds it.
On PostgreSQL the commit also sends ``NOTIFY`` so that the runner (or, for a
``start``, the station) wakes at once; on SQLite they poll every
``REHAB_COMMAND_POLL_S`` (20 ms). The runner marks what it did in
``taken_at`` and ``result``, which is how an API process learns that, say,
the drive was cut.
"""

from __future__ import annotations

import time
from typing import Any, Sequence

from sqlalchemy import select, text, update
from sqlalchemy.orm import Session as DB

from app.store.models import SessionCommand, utcnow

#: PostgreSQL channels: the payload is the session id (runners) or the station name (stations).
SESSION_CHANNEL = "rehab_session_commands"
STATION_CHANNEL = "rehab_station_commands"


def notify(db: DB, channel: str, payload: str) -> None:
    """``NOTIFY channel, payload`` on PostgreSQL (delivered when the transaction commits); nothing elsewhere."""
    if db.get_bind().dialect.name == "postgresql":
        db.execute(text("SELECT pg_notify(:c, :p)"), {"c": channel, "p": payload})


def add_command(
    db: DB,
    sid: int,
    kind: str,
    args: dict[str, Any] | None = None,
    *,
    user_id: int | None = None,
    station: str | None = None,
    wall: float | None = None,
    commit: bool = True,
) -> SessionCommand:
    """Queue ``kind`` for the runner of ``sid`` (or, with ``station``, for that station: ``start``)."""
    cmd = SessionCommand(
        session_id=sid,
        kind=kind,
        args=args or {},
        user_id=user_id,
        station=station,
        wall=time.time() if wall is None else wall,
        token=(args or {}).get("token"),
    )
    db.add(cmd)
    db.flush()
    if station is not None:
        notify(db, STATION_CHANNEL, station)
    else:
        notify(db, SESSION_CHANNEL, str(sid))
    if commit:
        db.commit()
    return cmd


def commands_after(db: DB, sid: int, after_id: int) -> Sequence[SessionCommand]:
    """The session's commands newer than ``after_id``, oldest first (a runner's poll)."""
    return db.scalars(
        select(SessionCommand)
        .where(SessionCommand.session_id == sid, SessionCommand.id > after_id, SessionCommand.station.is_(None))
        .order_by(SessionCommand.id)
    ).all()


def open_station_commands(db: DB, station: str) -> Sequence[SessionCommand]:
    """Commands addressed to ``station`` that it has not taken yet (a station's poll)."""
    return db.scalars(
        select(SessionCommand)
        .where(SessionCommand.station == station, SessionCommand.taken_at.is_(None))
        .order_by(SessionCommand.id)
    ).all()


def take(db: DB, cmd_id: int, result: dict[str, Any] | None = None, commit: bool = True) -> bool:
    """Mark a command as acted on (once: False if it already was)."""
    res = db.execute(
        update(SessionCommand)
        .where(SessionCommand.id == cmd_id, SessionCommand.taken_at.is_(None))
        .values(taken_at=utcnow(), result=result)
    )
    if commit:
        db.commit()
    return res.rowcount == 1


def take_by_token(db: DB, sid: int, token: str, result: dict[str, Any] | None = None, commit: bool = True) -> bool:
    """Mark the command of session ``sid`` with ``token`` as acted on (the runner acted on its pipe copy)."""
    res = db.execute(
        update(SessionCommand)
        .where(SessionCommand.session_id == sid, SessionCommand.token == token, SessionCommand.taken_at.is_(None))
        .values(taken_at=utcnow(), result=result)
    )
    if commit:
        db.commit()
    return res.rowcount == 1


def take_open(db: DB, sid: int, result: dict[str, Any], commit: bool = True) -> int:
    """The runner ends: every command of session ``sid`` it has not taken is answered with ``result`` (no
    runner will ever act on them; an emergency stop among them finds the drive already cut). Returns how
    many."""
    res = db.execute(
        update(SessionCommand)
        .where(SessionCommand.session_id == sid, SessionCommand.station.is_(None), SessionCommand.taken_at.is_(None))
        .values(taken_at=utcnow(), result=result)
    )
    if commit:
        db.commit()
    return res.rowcount


def token_taken(db: DB, sid: int, token: str) -> bool:
    """Whether the command of session ``sid`` with ``token`` was acted on already."""
    return (
        db.scalar(
            select(SessionCommand.taken_at).where(SessionCommand.session_id == sid, SessionCommand.token == token)
        )
        is not None
    )


def get(db: DB, cmd_id: int) -> SessionCommand | None:
    """A command by id (fresh from the store)."""
    db.expire_all()
    return db.get(SessionCommand, cmd_id)


def last_id(db: DB, sid: int) -> int:
    """Id of the session's newest command (0 if none)."""
    return int(
        db.scalar(
            select(SessionCommand.id)
            .where(SessionCommand.session_id == sid)
            .order_by(SessionCommand.id.desc())
            .limit(1)
        )
        or 0
    )
