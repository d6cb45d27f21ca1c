"""The one thread of a runner process that writes to the store, in order, so that the loop never waits for it."""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
from typing import Any, Callable

log = logging.getLogger("rehab.writer")


class StoreWriter(threading.Thread):
    """Writes runner output (chunks, events, transitions, acknowledgements, lease renewals) to the store, in order.

    Operations are callables ``fn(db)``, or a ``prepare()`` whose result a ``write(db, prepared)`` stores
    (:meth:`submit_prepared`). The writer takes everything queued, prepares it (encoding, compression: the
    CPU work), then runs the writes in one transaction, so that a chunk is committed within milliseconds
    of being handed over and the store's write lock is held only for statements, never for computing
    (``turn``: :func:`app.store.db.write_turn`, on SQLite).
    SQLite admits one writer at a time, and thirty runners share a file: few, short transactions are what
    keeps every runner's lease renewal on time.
    :meth:`flush` waits until everything queued so far is stored. An operation that fails is retried alone
    (the others of its batch are committed without it), then logged and counted in ``errors``.
    """

    def __init__(
        self, sessionmaker: Callable[[], Any], name: str = "rehab-store-writer", turn: Callable[[], Any] | None = None
    ) -> None:
        super().__init__(name=name, daemon=True)
        self._sm = sessionmaker
        self._turn = turn or contextlib.nullcontext
        self._q: queue.Queue[Any] = queue.Queue()
        self.errors = 0
        self.last_error: str | None = None

    def submit(self, op: Callable[[Any], None]) -> None:
        """Queue an operation ``op(db)`` (never blocks)."""
        self._q.put(op)

    def submit_prepared(self, prepare: Callable[[], Any], write: Callable[[Any, Any], None]) -> None:
        """Queue ``write(db, prepare())``, ``prepare`` called outside the transaction (never blocks)."""
        self._q.put(_Prepared(prepare, write))

    def flush(self, timeout: float = 10.0) -> bool:
        """Wait until every operation queued before this call has been committed."""
        done = threading.Event()
        self._q.put(lambda db: done.set())
        return done.wait(timeout)

    def stop(self, timeout: float = 30.0) -> None:
        """Finish the queue and end the thread."""
        self._q.put(None)
        self.join(timeout=timeout)

    def run(self) -> None:
        stop = False
        while not stop:
            items = [self._q.get()]
            while len(items) < 256:
                try:
                    items.append(self._q.get_nowait())
                except queue.Empty:
                    break
            stop = any(it is None for it in items)
            ops = []
            for it in items:
                if isinstance(it, _Prepared):
                    try:
                        ops.append(it.bind())
                    except Exception as exc:  # noqa: BLE001 - an operation that cannot even be prepared
                        self._failed(exc)
                elif it is not None:
                    ops.append(it)
            if ops and not self._commit(ops):
                for op in ops:  # one of them failed: the others still go, the failing one is reported
                    self._commit([op], report=True)

    def _failed(self, exc: Exception) -> None:
        self.errors += 1
        self.last_error = repr(exc)[:300]
        log.error("store writer operation failed", exc_info=exc)

    def _commit(self, ops: list[Callable[[Any], None]], report: bool = False) -> bool:
        try:
            with self._turn(), self._sm() as db:
                for op in ops:
                    op(db)
                db.commit()
            return True
        except Exception as exc:  # noqa: BLE001 - keep writing what follows
            if report:
                self._failed(exc)
            return False


class _Prepared:
    """A write whose data is computed first (outside the transaction)."""

    def __init__(self, prepare: Callable[[], Any], write: Callable[[Any, Any], None]) -> None:
        self.prepare, self.write = prepare, write

    def bind(self) -> Callable[[Any], None]:
        prepared = self.prepare()
        return lambda db: self.write(db, prepared)
