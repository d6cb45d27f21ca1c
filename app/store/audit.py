"""The audit trail of reads, written behind the request: a read never waits for, or fails on, its audit row.

Who changed what is written in the same transaction as the change
(:func:`app.store.crud.audit` with ``commit=False``): no change without its
audit row. Who *read* what (lists, records, samples, exports, the live
stream) goes to :class:`ReadAudit`, one per process: the request queues the
entry and answers; a thread writes the queue every ``FLUSH_S`` in one
transaction. When the store cannot take them (a full disk, a lost file, a
database that does not answer) the entries wait in memory (up to
``MAX_PENDING``, the oldest dropped beyond, counted in ``dropped``) and are
written when it can again; the failure is logged and reported by
``/health``. A process killed with ``kill -9`` loses at most the last
``FLUSH_S`` of read entries.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Any, Callable

from sqlalchemy import insert

from app.store.models import AuditEntry, utcnow

log = logging.getLogger("rehab.audit")

#: The queue is written this often [s].
FLUSH_S = 0.1
#: Entries kept while the store cannot take them.
MAX_PENDING = 100_000


class ReadAudit(threading.Thread):
    """Queues read-audit entries and writes them in batches (see the module docstring)."""

    def __init__(self, sessionmaker: Callable[[], Any]) -> None:
        super().__init__(name="rehab-read-audit", daemon=True)
        self.sm = sessionmaker
        self._q: deque[dict[str, Any]] = deque(maxlen=MAX_PENDING)
        self._halt = threading.Event()
        self._flushed = threading.Event()
        #: one writer at a time: a flush waits for the batch the thread is writing (it had left the queue
        #: empty, and a flush that saw that answered before the batch was committed)
        self._writing = threading.Lock()
        self.written = 0
        self.failing_since: float | None = None
        self.last_error: str | None = None
        #: entries lost because the store refused them for so long that the queue overflowed
        self.dropped = 0

    def read(
        self, user: Any, action: str, entity_type: str, entity_id: int | None, detail: dict[str, Any] | None = None
    ) -> None:
        """Queue who read what (never blocks, never fails)."""
        if len(self._q) == self._q.maxlen:
            self.dropped += 1
        self._q.append(
            {
                "ts": utcnow(),
                "user_id": getattr(user, "id", None),
                "username": getattr(user, "username", None),
                "action": action,
                "entity_type": entity_type,
                "entity_id": entity_id,
                "detail": detail,
            }
        )

    def pending(self) -> int:
        """Entries not yet written."""
        return len(self._q)

    def flush(self, timeout: float = 5.0) -> bool:
        """Write what is queued now (for shutdown and tests); True once the queue was empty."""
        self._flushed.clear()
        return self._write() or self._flushed.wait(timeout)

    def _write(self) -> bool:
        with self._writing:
            return self._write_batch()

    def _write_batch(self) -> bool:
        batch = []
        while self._q and len(batch) < 5000:
            batch.append(self._q.popleft())
        if not batch:
            self._flushed.set()
            return True
        try:
            with self.sm() as db:
                db.execute(insert(AuditEntry), batch)
                db.commit()
        except Exception as exc:  # noqa: BLE001 - keep them for the next try; the read was answered
            self._q.extendleft(reversed(batch))
            if self.failing_since is None:
                self.failing_since = time.monotonic()
                log.error(
                    "the store does not take the read audit trail (%s); %d entries wait in memory", exc, len(self._q)
                )
            self.last_error = repr(exc)[:300]
            return False
        self.written += len(batch)
        if self.failing_since is not None:
            log.warning("the read audit trail is written again")
        self.failing_since = None
        if not self._q:
            self._flushed.set()
        return not self._q

    def stop(self) -> None:
        """Write what is left and end the thread."""
        self._halt.set()
        self.join(timeout=10)
        self._write()

    def run(self) -> None:
        while not self._halt.wait(FLUSH_S):
            self._write()
