"""``python -m bench.estop_latency``: how long an emergency stop takes to cut the drive, from any process.

Two all-in-one ``rehab serve`` processes, A and B, share one store: a SQLite file, then a throwaway
PostgreSQL server when Debian's ``postgresql`` is installed. Sessions run on A's station. For each trial a
session is started on A, runs for half a second, and an emergency stop is sent

* **through B**: another process; the command reaches A's runner through the store (a 20 ms poll of
  ``session_commands`` on SQLite, ``NOTIFY`` on PostgreSQL);
* **through A**: the station's own process; the command also goes down the runner's control pipe.

Latency is from the client sending the request to the runner cutting the drive (the runner's
``drive_cut_wall``; one machine, one clock), and from the API receiving it (the runner's ``latency_ms``).
Issue 11's targets: p99 <= 50 ms on PostgreSQL, <= 100 ms on SQLite. The single-process design could not do
it at all: a stop through a second process answered 409 and reached nothing.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _trials(via, owner, n: int, label: str) -> dict:
    send_to_cut, api_to_cut, http = [], [], []
    for i in range(n):
        sid = owner.session(f"{label}-{i}-{time.monotonic_ns()}", repetitions=20)
        time.sleep(0.5)
        t0 = time.time()
        r = via.c.post(f"/api/v1/sessions/{sid}/emergency-stop", json={"reason": "bench"})
        http.append(time.time() - t0)
        cmd = r.json()["command"]
        if not (cmd and cmd["acknowledged"] and cmd["drive_cut"]):
            raise RuntimeError(f"the stop was not confirmed: {r.json()}")
        from sqlalchemy import select

        with owner_store(owner) as db:
            from app.store.models import SessionCommand

            res = db.scalar(select(SessionCommand.result).where(SessionCommand.id == cmd["id"]))
        send_to_cut.append(res["drive_cut_wall"] - t0)
        api_to_cut.append(cmd["latency_ms"] / 1e3)
    return {
        name: (float(np.percentile(a, 50)) * 1e3, float(np.percentile(a, 99)) * 1e3, float(np.max(a)) * 1e3)
        for name, a in (
            ("request -> cut", np.array(send_to_cut)),
            ("API -> cut", np.array(api_to_cut)),
            ("HTTP answer", np.array(http)),
        )
    }


_engines: dict = {}


def owner_store(svc):
    """A store session on the services' database (read the runner's acknowledgement)."""
    from app.store.db import make_engine, make_sessionmaker

    url = svc.db_url
    if url not in _engines:
        _engines[url] = make_sessionmaker(make_engine(url, pool_size=2))
    return _engines[url]()


def measure(db_url: str | None, trials: int) -> dict:
    from tests.support.server import ServiceProcess

    data = Path(tempfile.mkdtemp(prefix="rehab-estop-"))
    a = ServiceProcess(data, db_url)
    b = ServiceProcess(data, db_url, password=a.password)
    for svc in (a, b):
        svc.db_url = db_url or f"sqlite:///{(data / 'rehab.db').resolve()}"
    try:
        return {
            "through another process": _trials(b, a, trials, "B"),
            "through the station's own process": _trials(a, a, trials, "A"),
        }
    finally:
        a.close()
        b.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.estop_latency", description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=30, help="emergency stops per path and store")
    ap.add_argument("--no-postgres", action="store_true", help="SQLite only")
    args = ap.parse_args(argv)
    from tests.support import postgres

    print(f"emergency stop: request -> drive cut, {args.trials} stops per row (p50 / p99 / max, ms)\n")
    print("| store | sent through | request → drive cut | API receipt → drive cut | HTTP answer |")
    print("|---|---|---|---|---|")
    stores = [("SQLite", None)]
    pg = None
    if not args.no_postgres and postgres.available():
        pg = postgres.throwaway()
        stores.append(("PostgreSQL", pg.__enter__()))
    try:
        for name, url in stores:
            for path, r in measure(url, args.trials).items():
                cells = " | ".join("%.0f / %.0f / %.0f" % r[k] for k in ("request -> cut", "API -> cut", "HTTP answer"))
                print(f"| {name} | {path} | {cells} |", flush=True)
    finally:
        if pg is not None:
            pg.__exit__(None, None, None)
    if len(stores) == 1:
        print("\n(PostgreSQL skipped: no initdb; `apt-get install -y postgresql`)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
