"""Fixtures of the service tests: ``srv`` (one service per module) and ``make_server`` (a factory)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterator

import pytest

from tests.support.service import Server, start_server


HERE = Path(__file__).parent


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark the store and API tests (``tests/app/test_api_*.py``) ``postgres``: CI (``.ci/run``) runs them again
    on a PostgreSQL server, ``tests/app/with_postgres.sh .venv/bin/python -m pytest -m postgres tests/app``."""
    for item in items:
        if item.path.parent == HERE and item.path.name.startswith("test_api_"):
            item.add_marker(pytest.mark.postgres)


@pytest.fixture
def store(tmp_path: Path) -> Iterator[Any]:
    """A migrated SQLite store of this test's own, as its sessionmaker (the record and sample tests without a
    service)."""
    from app.store.db import make_engine, make_sessionmaker, migrate

    engine = make_engine(f"sqlite:///{tmp_path / 'rehab.db'}")
    migrate(engine)
    yield make_sessionmaker(engine)
    engine.dispose()


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """One service per test module."""
    s = start_server(tmp_path_factory.mktemp("data"))
    yield s
    s.stop()


@pytest.fixture
def make_server(tmp_path: Any) -> Iterator[Callable[..., Server]]:
    """Factory for a service with particular settings (stopped after the test)."""
    started: list[Server] = []

    def make(**overrides: Any) -> Server:
        s = start_server(tmp_path / f"data{len(started)}", **overrides)
        started.append(s)
        return s

    yield make
    for s in started:
        s.stop()
