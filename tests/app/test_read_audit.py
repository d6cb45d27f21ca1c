"""The read-audit queue (app.store.audit.ReadAudit): a flush answers only once what was queued before it is
committed, also when the background thread is in the middle of writing it (CI on PostgreSQL saw the audit list,
which flushes first, miss a read that the thread had taken from the queue and not yet committed)."""

from __future__ import annotations

import threading
import time
from typing import Any

from sqlalchemy import func, select

from app.store.audit import ReadAudit
from app.store.models import AuditEntry


class _SlowCommits:
    """The store's sessionmaker, whose commits take ``delay`` s while ``slow`` is set (a busy database)."""

    def __init__(self, sessionmaker: Any, delay: float) -> None:
        self.sm, self.delay, self.slow = sessionmaker, delay, threading.Event()

    def __call__(self) -> Any:
        db = self.sm()
        commit = db.commit

        def slow_commit() -> None:
            if self.slow.is_set():
                time.sleep(self.delay)
            commit()

        db.commit = slow_commit
        return db


def test_a_flush_waits_for_the_batch_being_written(store: Any) -> None:
    slow = _SlowCommits(store, delay=0.5)
    audit = ReadAudit(slow)
    slow.slow.set()
    audit.read(None, "read_progress", "patient", 7)
    writer = threading.Thread(target=audit._write)  # the background thread's turn, as in run()
    writer.start()
    time.sleep(0.1)  # it has taken the entry and is committing it
    assert audit.pending() == 0
    assert audit.flush()
    with store() as db:
        n = db.scalar(select(func.count()).select_from(AuditEntry).where(AuditEntry.action == "read_progress"))
    writer.join()
    assert n == 1
