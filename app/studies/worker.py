"""The study worker: a separate process, at the lowest CPU priority, that runs queued studies in turn.

The API never runs a study in its own process: a study is minutes of numba
batches on every core, and the session runners' control loops must keep
theirs. :func:`ensure_worker` starts one worker (``multiprocessing`` *spawn*, a
daemon, so it ends with the service); the worker lowers its priority to
``os.nice(19)`` — the scheduler then gives a nice-0 control loop ~98 % of a
shared core — claims the oldest queued study with a compare-and-set, runs it,
stores the summary, and takes the next until none is left. It beats
(``heartbeat_at``) at least every :data:`BEAT_S` while working; a study left
*running* by a worker that died (service killed, machine restarted) stops
beating and is reported as *interrupted* (:func:`mark_stale`). If the service
that started it goes away, the worker stops at its next beat.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from datetime import timedelta


from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.store.models import utcnow
from app.studies.models import Study

#: The worker writes progress and a heartbeat at least this often while it works [s].
BEAT_S = 1.0
#: A running study whose heartbeat is older than this is interrupted [s].
STALE_S = 60.0

_lock = threading.Lock()
_process: multiprocessing.process.BaseProcess | None = None


def ensure_worker(db_url: str) -> None:
    """Start the worker process unless one is alive (it exits by itself when the queue is empty)."""
    global _process
    with _lock:
        if _process is not None and _process.is_alive():
            return
        ctx = multiprocessing.get_context("spawn")
        # The database URL travels through the process pipe, not the command line (no password in `ps`).
        _process = ctx.Process(target=work, args=(db_url, os.getpid()), name="rehab-study-worker", daemon=True)
        _process.start()


def mark_stale(db: Session) -> None:
    """Running studies whose worker stopped beating become *interrupted*."""
    cutoff = utcnow() - timedelta(seconds=STALE_S)
    db.execute(
        update(Study)
        .where(Study.state == "running", Study.heartbeat_at < cutoff)
        .values(
            state="interrupted", message="the worker stopped (the service was stopped or killed)", finished_at=utcnow()
        )
    )
    db.commit()


class _ParentGone(Exception):
    pass


def _claim(db: Session) -> Study | None:
    """The oldest queued study, now running (compare-and-set: no two workers take the same one)."""
    for sid in db.scalars(select(Study.id).where(Study.state == "queued").order_by(Study.id)).all():
        now = utcnow()
        done = db.execute(
            update(Study)
            .where(Study.id == sid, Study.state == "queued")
            .values(state="running", started_at=now, heartbeat_at=now, progress=0.0)
        )
        db.commit()
        if done.rowcount == 1:
            return db.get(Study, sid)
    return None


def run_one(db: Session, study: Study, parent_pid: int | None = None) -> None:
    """Run ``study`` (already *running*) and store its summary, or its failure."""
    from core.population import run_population, summarise

    req = study.request
    last = [0.0]

    def progress(done: int, total: int, label: str) -> None:
        now = time.monotonic()
        if now - last[0] < BEAT_S and done < total:
            return
        last[0] = now
        if parent_pid is not None and os.getppid() != parent_pid:
            raise _ParentGone()
        db.execute(
            update(Study)
            .where(Study.id == study.id)
            .values(progress=done / total, message=label, heartbeat_at=utcnow())
        )
        db.commit()

    try:
        res = run_population(
            req["controllers"], int(req["n"]), req["exercise"], seed=int(req["seed"]), progress=progress
        )
        summary = summarise(res)
        db.execute(
            update(Study)
            .where(Study.id == study.id)
            .values(
                state="done", progress=1.0, message="done", summary=summary, finished_at=utcnow(), heartbeat_at=utcnow()
            )
        )
    except _ParentGone:
        db.rollback()
        db.execute(
            update(Study)
            .where(Study.id == study.id)
            .values(state="interrupted", message="the service that started it stopped", finished_at=utcnow())
        )
    except Exception as exc:  # a bug or bad stored request: say so on the study, keep the worker alive
        db.rollback()
        db.execute(
            update(Study)
            .where(Study.id == study.id)
            .values(state="failed", message=f"{type(exc).__name__}: {exc}"[:2000], finished_at=utcnow())
        )
    db.commit()


def work(db_url: str, parent_pid: int | None = None) -> None:
    """The worker process: lowest priority, then every queued study in turn."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, 19)  # the lowest priority, whatever the service's own
    except OSError:  # pragma: no cover - not permitted: still a separate process
        pass
    from app.store.db import make_engine, make_sessionmaker

    engine = make_engine(db_url)
    sm = make_sessionmaker(engine)
    try:
        while True:
            with sm() as db:
                study = _claim(db)
                if study is None:
                    return
                run_one(db, study, parent_pid)
                if parent_pid is not None and os.getppid() != parent_pid:
                    return
    finally:
        engine.dispose()
