"""Throttling of failed logins (HTTP 429 with ``Retry-After``), per username and per client address.

* **Per username**: ``user_max`` failures (``REHAB_LOGIN_MAX_FAILURES``, 5) within ``window_s``
  (``REHAB_LOGIN_WINDOW_S``, 300 s) lock that username for ``window_s``; each further lock-out of the same
  name doubles it (exponential back-off, at most :attr:`LoginRateLimiter.MAX_LOCK_FACTOR` windows). A
  successful login clears the name's failures and its back-off.
* **Per address**: ``address_max`` failures of *any* usernames (``REHAB_LOGIN_MAX_FAILURES_PER_ADDRESS``, 50)
  from one address within ``window_s`` refuse that address until the oldest leaves the window. Users behind
  one clinic NAT share an address, so the limit is high: another user's typos never lock out a user whose
  own limit is not reached.

The address is the socket's peer unless the peer is a proxy named in ``REHAB_FORWARDED_ALLOW_IPS`` (then
uvicorn takes ``X-Forwarded-For``): a client cannot pick its own address.

The rules are :class:`LoginRateLimiter`'s; where the counts live is its ``counts``: the service keeps them in
the store (:class:`StoreCounts`, the ``login_throttle`` table), so that every API process on one store
(``--workers N``, several ``rehab serve``) counts the same failures and the limits hold across them (each
process counted its own before: N processes allowed N times the limits); :class:`MemoryCounts` keeps them in
one process's memory.
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterator, Protocol

from sqlalchemy import delete, select


@dataclass
class KeyCount:
    """The failures of one key (``user:<name>`` or ``ip:<address>``): their times, the lock-out and back-off."""

    failures: list[float] = field(default_factory=list)
    locked_until: float = 0.0
    lockouts: int = 0
    last: float = 0.0

    def empty(self) -> bool:
        """Nothing to remember."""
        return not self.failures and not self.lockouts and not self.locked_until


class Counts(Protocol):
    """Where a :class:`LoginRateLimiter` keeps its :class:`KeyCount` records."""

    def read(self, keys: list[str]) -> dict[str, KeyCount]:
        """Copies of the records of ``keys`` (empty ones for keys never seen)."""

    def edit(self, keys: list[str]) -> contextlib.AbstractContextManager[dict[str, KeyCount]]:
        """The records of ``keys``, held against concurrent edits until the block ends, then stored (an empty
        record is forgotten)."""

    def forget(self, key: str) -> None:
        """Drop ``key``'s record."""

    def trim(self, older_than: float) -> None:
        """Drop the records last touched before ``older_than``, a back-off's length ago (every part of such a
        record has expired: its failures, its lock-out and its back-off)."""


class MemoryCounts:
    """The records in this process's memory, at most :attr:`MAX_KEYS` of them (an attacker trying random
    usernames cannot grow memory without bound)."""

    MAX_KEYS = 100_000

    def __init__(self) -> None:
        self._keys: dict[str, KeyCount] = {}
        self._lock = threading.Lock()

    def read(self, keys: list[str]) -> dict[str, KeyCount]:
        with self._lock:
            return {k: _copy(self._keys.get(k)) for k in keys}

    @contextlib.contextmanager
    def edit(self, keys: list[str]) -> Iterator[dict[str, KeyCount]]:
        with self._lock:
            records = {k: _copy(self._keys.get(k)) for k in keys}
            yield records
            for k, rec in records.items():
                if rec.empty():
                    self._keys.pop(k, None)
                else:
                    self._keys[k] = rec
            while len(self._keys) > self.MAX_KEYS:
                self._keys.pop(next(iter(self._keys)))

    def forget(self, key: str) -> None:
        with self._lock:
            self._keys.pop(key, None)

    def trim(self, older_than: float) -> None:
        with self._lock:
            for k in [k for k, rec in self._keys.items() if rec.last < older_than]:
                del self._keys[k]


class StoreCounts:
    """The records in the store's ``login_throttle`` table (``app.store.models.LoginThrottle``), shared by every
    process on it. An edit takes the rows' write locks first (it inserts any missing row, then reads with
    ``FOR UPDATE`` on PostgreSQL; on SQLite the first write takes the file's write lock), so two processes
    counting failures of one name at once do not both see the count below the limit. Times are wall-clock
    (``time.time``): the processes sharing a store keep their clocks synchronised (NTP), as for the leases."""

    def __init__(self, sessionmaker: Callable[[], Any]) -> None:
        self.sm = sessionmaker

    def read(self, keys: list[str]) -> dict[str, KeyCount]:
        from app.store.models import LoginThrottle

        with self.sm() as db:
            rows = {r.key: r for r in db.scalars(select(LoginThrottle).where(LoginThrottle.key.in_(keys)))}
            return {k: _from_row(rows.get(k)) for k in keys}

    @contextlib.contextmanager
    def edit(self, keys: list[str]) -> Iterator[dict[str, KeyCount]]:
        from app.store.models import LoginThrottle

        keys = sorted(set(keys))  # one lock order for every process: no deadlock
        with self.sm() as db:
            _insert_missing(db, keys)
            rows = {
                r.key: r
                for r in db.scalars(
                    select(LoginThrottle)
                    .where(LoginThrottle.key.in_(keys))
                    .order_by(LoginThrottle.key)
                    .with_for_update()
                )
            }
            records = {k: _from_row(rows.get(k)) for k in keys}
            yield records
            for k, rec in records.items():
                row = rows.get(k)
                if rec.empty():
                    db.execute(delete(LoginThrottle).where(LoginThrottle.key == k))
                elif row is not None:
                    row.failures, row.locked_until, row.lockouts, row.last = (
                        list(rec.failures),
                        rec.locked_until,
                        rec.lockouts,
                        rec.last,
                    )
            db.commit()

    def forget(self, key: str) -> None:
        from app.store.models import LoginThrottle

        with self.sm() as db:
            db.execute(delete(LoginThrottle).where(LoginThrottle.key == key))
            db.commit()

    def trim(self, older_than: float) -> None:
        from app.store.models import LoginThrottle

        with self.sm() as db:
            db.execute(delete(LoginThrottle).where(LoginThrottle.last < older_than))
            db.commit()


def _copy(rec: KeyCount | None) -> KeyCount:
    return replace(rec, failures=list(rec.failures)) if rec is not None else KeyCount()


def _from_row(row: Any) -> KeyCount:
    if row is None:
        return KeyCount()
    return KeyCount([float(x) for x in row.failures or []], float(row.locked_until), int(row.lockouts), float(row.last))


def _insert_missing(db: Any, keys: list[str]) -> None:
    """Insert an empty row for each of ``keys`` that has none (and take its lock), whatever another process
    inserts at the same time."""
    from app.store.models import LoginThrottle

    name = db.get_bind().dialect.name
    values = [{"key": k, "failures": [], "locked_until": 0.0, "lockouts": 0, "last": 0.0} for k in keys]
    if name in ("sqlite", "postgresql"):
        if name == "sqlite":
            from sqlalchemy.dialects.sqlite import insert
        else:
            from sqlalchemy.dialects.postgresql import insert
        db.execute(insert(LoginThrottle).values(values).on_conflict_do_nothing(index_elements=["key"]))
        return
    have = set(db.scalars(select(LoginThrottle.key).where(LoginThrottle.key.in_(keys))))
    db.add_all(LoginThrottle(**v) for v in values if v["key"] not in have)
    db.flush()


class LoginRateLimiter:
    """The two limits of the module docstring, counted in ``counts`` (default: this process's memory);
    ``clock`` (seconds) is injectable for tests, and must be the wall clock when the counts are shared."""

    #: The longest username lock-out, in windows (5 min doubling: 5, 10, 20, 40, 80 min).
    MAX_LOCK_FACTOR = 16
    #: How often the records nobody needs any more are dropped [s].
    TRIM_EVERY_S = 60.0

    def __init__(
        self,
        user_max: int = 5,
        window_s: float = 300.0,
        address_max: int = 50,
        clock: Callable[[], float] = time.monotonic,
        counts: Counts | None = None,
    ) -> None:
        self.user_max, self.address_max, self.window_s = user_max, address_max, window_s
        self.clock = clock
        self.counts: Counts = counts if counts is not None else MemoryCounts()
        self._trimmed = clock()

    @staticmethod
    def _keys(username: str, address: str) -> tuple[str, str]:
        return "user:" + username.lower()[:100], "ip:" + address[:100]

    def _prune(self, k: KeyCount, now: float) -> None:
        k.failures = [t for t in k.failures if now - t < self.window_s][-max(self.user_max, self.address_max) :]
        if k.lockouts and now - k.last > self.window_s * self.MAX_LOCK_FACTOR:
            k.lockouts = 0  # a long quiet spell: the back-off starts over

    def retry_after(self, username: str, address: str) -> float:
        """Seconds until ``username`` may try from ``address`` (0: now)."""
        now = self.clock()
        ukey, akey = self._keys(username, address)
        recs = self.counts.read([ukey, akey])
        u, a = recs[ukey], recs[akey]
        self._prune(u, now)
        self._prune(a, now)
        wait = u.locked_until - now
        if len(a.failures) >= self.address_max:
            wait = max(wait, self.window_s - (now - a.failures[0]))
        return max(wait, 0.0)

    def failure(self, username: str, address: str) -> None:
        """Record a failed attempt of ``username`` from ``address``."""
        now = self.clock()
        ukey, akey = self._keys(username, address)
        with self.counts.edit([ukey, akey]) as recs:
            u, a = recs[ukey], recs[akey]
            self._prune(u, now)
            u.failures.append(now)
            u.last = now
            if len(u.failures) >= self.user_max:
                u.locked_until = now + self.window_s * min(2**u.lockouts, self.MAX_LOCK_FACTOR)
                u.lockouts += 1
                u.failures.clear()
            self._prune(a, now)
            a.failures.append(now)
            a.last = now
        if now - self._trimmed > self.TRIM_EVERY_S:
            self._trimmed = now
            self.counts.trim(now - self.window_s * self.MAX_LOCK_FACTOR)

    def success(self, username: str) -> None:
        """Forget ``username``'s failures and back-off (the address keeps its count: other names' failures)."""
        self.counts.forget(self._keys(username, "")[0])
