"""Login throttling that protects without locking a clinic out (issue 12, item 4).

The limiter's rules with an injected clock, on both places its counts can live (this process's memory, the
store's ``login_throttle`` table), then the real ``rehab serve``: a client cannot choose the address the
throttle counts (``X-Forwarded-For`` is believed only from ``REHAB_FORWARDED_ALLOW_IPS``), a password spray
over many names is throttled by address, a user whose own limit is not reached logs in after other users'
failures from the same address, and two services on one store share the counts (each allowed the full
limits before: 10 failures of one name through two services instead of 5).
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Iterator

import httpx
import pytest

from app.api.throttle import Counts, LoginRateLimiter, MemoryCounts, StoreCounts
from tests.support.server import first_admin_password, free_port, serve_subprocess, stop_gracefully, wait_healthy
from tests.support.service import drop_database, fresh_database_url


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture(params=["memory", "store"])
def counts(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Counts]:
    """Where the limiter counts: this process's memory, or a migrated store (SQLite, or PostgreSQL with
    ``TEST_DATABASE_URL``)."""
    if request.param == "memory":
        yield MemoryCounts()
        return
    from app.store.db import make_engine, make_sessionmaker, migrate

    url = fresh_database_url() or f"sqlite:///{tmp_path / 'rehab.db'}"
    engine = make_engine(url)
    migrate(engine)
    try:
        yield StoreCounts(make_sessionmaker(engine))
    finally:
        engine.dispose()
        if not url.startswith("sqlite"):
            drop_database(url)


def test_username_limit_with_exponential_back_off(counts: Counts) -> None:
    clock = Clock()
    lim = LoginRateLimiter(5, 300.0, 50, clock=clock, counts=counts)
    for _ in range(4):
        lim.failure("alice", "10.0.0.1")
    assert lim.retry_after("alice", "10.0.0.1") == 0  # 4 failures: still allowed
    lim.failure("Alice", "10.0.0.2")  # the fifth, any case, any address
    assert lim.retry_after("alice", "10.0.0.3") == pytest.approx(300.0)
    assert lim.retry_after("bob", "10.0.0.1") == 0  # another user of the same address is not locked
    clock.t += 300.0
    assert lim.retry_after("alice", "10.0.0.1") == 0
    for _ in range(5):
        lim.failure("alice", "10.0.0.1")
    assert lim.retry_after("alice", "10.0.0.1") == pytest.approx(600.0)  # the second lock-out doubles
    clock.t += 600.0
    for _ in range(5):
        lim.failure("alice", "10.0.0.1")
    assert lim.retry_after("alice", "10.0.0.1") == pytest.approx(1200.0)
    clock.t += 1200.0
    lim.success("alice")  # the right password clears the back-off
    for _ in range(5):
        lim.failure("alice", "10.0.0.9")
    assert lim.retry_after("alice", "10.0.0.9") == pytest.approx(300.0)


def test_back_off_is_capped(counts: Counts) -> None:
    clock = Clock()
    lim = LoginRateLimiter(1, 10.0, 10_000, clock=clock, counts=counts)
    waits = []
    for _ in range(8):
        lim.failure("x", "a")
        waits.append(lim.retry_after("x", "a"))
        clock.t += waits[-1]
    assert waits == [10.0, 20.0, 40.0, 80.0, 160.0, 160.0, 160.0, 160.0]


def test_address_limit_counts_failures_across_usernames(counts: Counts) -> None:
    clock = Clock()
    lim = LoginRateLimiter(5, 300.0, 50, clock=clock, counts=counts)
    for i in range(49):
        lim.failure(f"name{i}", "192.0.2.7")
        clock.t += 1.0
    assert lim.retry_after("carol", "192.0.2.7") == 0  # under both limits: carol may log in
    lim.failure("name49", "192.0.2.7")
    assert lim.retry_after("carol", "192.0.2.7") == pytest.approx(300.0 - 49.0)
    assert lim.retry_after("carol", "192.0.2.8") == 0  # another address is not affected
    clock.t += 300.0 - 49.0
    assert lim.retry_after("carol", "192.0.2.7") == 0  # the oldest failure left the window


# ------------------------------------------------------------------------------ the real service
def _serve(tmp: Path, **env: str) -> tuple[object, str, str]:
    port = free_port()
    proc = serve_subprocess(tmp, port, env=env)
    password = first_admin_password(proc)
    base = f"http://127.0.0.1:{port}"
    wait_healthy(base, proc)
    return proc, base, password


@pytest.fixture
def service(tmp_path: Path) -> Iterator[tuple[str, str]]:
    proc, base, password = _serve(tmp_path / "data")
    yield base, password
    stop_gracefully(proc)


def _login(c: httpx.Client, user: str, password: str, xff: str | None = None) -> int:
    headers = {"X-Forwarded-For": xff} if xff else {}
    return c.post("/api/v1/auth/token", data={"username": user, "password": password}, headers=headers).status_code


def test_spray_over_rotating_forwarded_for_is_throttled(service: tuple[str, str]) -> None:
    base, password = service
    with httpx.Client(base_url=base, timeout=30) as c:
        # 10 failures of other names from this address, then the right password: in
        for i in range(10):
            assert _login(c, f"clinician{i}", "wrong", xff=f"203.0.113.{i}") == 401
        assert _login(c, "admin", password) == 200
        # a spray of 70 names, each from a "different" forwarded address: the header is not believed (no
        # REHAB_FORWARDED_ALLOW_IPS), the socket's address is counted and is refused after 50 failures
        codes = [_login(c, f"user{i}", "guess", xff=f"198.51.100.{i}") for i in range(70)]
    assert codes[:40] == [401] * 40, codes
    assert 429 in codes and codes.index(429) <= 41, codes  # 10 + 40 = 50 failures: the 51st is refused
    assert set(codes[codes.index(429) :]) == {429}


def test_forwarded_for_is_believed_from_a_trusted_proxy(tmp_path: Path) -> None:
    """With the loopback proxy trusted, each forwarded address is its own (so the spray above would pass
    the address limit); the username limit still holds whatever the address."""
    proc, base, password = _serve(tmp_path / "data", REHAB_FORWARDED_ALLOW_IPS="127.0.0.1")
    try:
        with httpx.Client(base_url=base, timeout=30) as c:
            codes = [_login(c, f"user{i}", "guess", xff=f"198.51.100.{i}") for i in range(55)]
            assert set(codes) == {401}, codes
            same = [_login(c, "nurse", "guess", xff=f"198.51.100.{100 + i}") for i in range(6)]
            assert same == [401] * 5 + [429]
            assert _login(c, "admin", password, xff="198.51.100.200") == 200
    finally:
        stop_gracefully(proc)


def test_concurrent_failures_are_all_counted(counts: Counts) -> None:
    """Failures recorded at once (threads here; API processes in a deployment) are each counted: every
    fifth failure of the name locks it out once, and the address has them all."""
    clock = Clock()
    lim = LoginRateLimiter(5, 300.0, 1000, clock=clock, counts=counts)
    threads = [threading.Thread(target=lambda: [lim.failure("frank", "10.0.0.7") for _ in range(5)]) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    recs = counts.read(["user:frank", "ip:10.0.0.7"])
    assert recs["user:frank"].lockouts == 4 and not recs["user:frank"].failures, recs
    assert len(recs["ip:10.0.0.7"].failures) == 20, recs


def test_old_records_are_trimmed(counts: Counts) -> None:
    """A record is forgotten once a whole back-off has passed since its last failure, not before."""
    clock = Clock()
    lim = LoginRateLimiter(5, 10.0, 50, clock=clock, counts=counts)
    for _ in range(5):
        lim.failure("dora", "10.0.0.1")  # locked out, one lock-out counted
    clock.t += 10.0 * LoginRateLimiter.MAX_LOCK_FACTOR - 1.0
    lim.failure("eve", "10.0.0.2")  # trims (a minute has passed)
    assert counts.read(["user:dora"])["user:dora"].lockouts == 1  # kept: its back-off still counts
    clock.t += 2.0 + LoginRateLimiter.TRIM_EVERY_S
    lim.failure("eve", "10.0.0.2")
    assert all(r.empty() for r in counts.read(["user:dora", "ip:10.0.0.1"]).values())
    assert counts.read(["user:eve"])["user:eve"].failures  # the recent one stays


@pytest.mark.slow
def test_two_services_on_one_store_share_the_counts(tmp_path: Path) -> None:
    """Two ``rehab serve`` on one data directory (the documented deployment): the failures of a name, and of an
    address, count together whichever service takes them (each counted its own before: 5 failures through
    each, 10 in all, before the name was refused)."""
    env = {"REHAB_LOGIN_MAX_FAILURES_PER_ADDRESS": "12"}
    a, base_a, password = _serve(tmp_path / "data", **env)
    port_b = free_port()
    b = serve_subprocess(tmp_path / "data", port_b, env=env)
    try:
        wait_healthy(f"http://127.0.0.1:{port_b}", b)
        with (
            httpx.Client(base_url=base_a, timeout=30) as ca,
            httpx.Client(base_url=f"http://127.0.0.1:{port_b}", timeout=30) as cb,
        ):
            codes = [_login(ca if i % 2 == 0 else cb, "nurse", "wrong") for i in range(5)]
            assert codes == [401] * 5, codes
            assert _login(ca, "nurse", "wrong") == 429 and _login(cb, "nurse", "wrong") == 429
            # another user of the address logs in: her own limit is not reached, the address has 5 of 12
            assert _login(cb, "admin", password) == 200
            # the address: 7 more failures of other names through either service make 12, then both refuse it
            codes = [_login(cb if i % 2 == 0 else ca, f"name{i}", "wrong") for i in range(8)]
            assert codes == [401] * 7 + [429], codes
            assert _login(ca, "someone", "wrong") == 429 and _login(cb, "someone", "wrong") == 429
    finally:
        stop_gracefully(b)
        stop_gracefully(a)
