"""``python -m bench.durability``: repeated kill -9 of a real service during live sessions.

``--cycles`` times (default 20) on one data directory: start ``rehab serve``
(SQLite, viewer off), check that the sessions the previous cycle left live
are now ``interrupted`` with their samples readable, start ``--sessions``
live sessions (hip ROM, patient plant, CGPD at 1 kHz, every sample stored)
while a client keeps creating patients (API writes in flight), wait a random
1.5-3 s, SIGKILL the process, then open the file: ``PRAGMA integrity_check``
must say ``ok``, every session's chunks must be contiguous and decodable, and
the last stored sample must be at most 1 s before the kill. Prints one row
per cycle and the worst figures.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import sqlite3
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

from tests.support.server import (
    admin_client,
    first_admin_password,
    free_port,
    hip_rom_session,
    serve_subprocess,
    wait_healthy,
)
from app.store.samples import decode


def check_file(db: Path, sids: list[int], t_at_kill: dict[int, float]) -> tuple[bool, float, int]:
    """(integrity ok and chunks contiguous, worst seconds of samples lost, samples stored)."""
    con = sqlite3.connect(db)
    ok = True
    worst = 0.0
    total = 0
    try:
        ok &= con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        for sid in sids:
            rows = con.execute(
                "SELECT first_index, n, t0, t1, data FROM sample_chunks WHERE session_id = ? ORDER BY seq", (sid,)
            ).fetchall()
            idx = 0
            for first, n, t0, t1, blob in rows:
                t, _ = decode(blob)
                ok &= first == idx and t.size == n and t[0] == t0 and t[-1] == t1
                idx += n
            total += idx
            last = rows[-1][3] if rows else 0.0
            worst = max(worst, t_at_kill[sid] - last)
    finally:
        con.close()
    return ok, worst, total


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.durability", description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=20)
    ap.add_argument("--sessions", type=int, default=3, help="live sessions per cycle")
    args = ap.parse_args(argv)
    data = Path(tempfile.mkdtemp(prefix="rehab-kill9-"))
    db = data / "rehab.db"
    rng = random.Random(0)
    password = None
    previous: list[int] = []
    all_ok = True
    worst_lost = 0.0
    print(
        "| cycle | live sessions | kill after | integrity + chunks | samples stored | worst lost | "
        "previous sessions interrupted |"
    )
    print("|---:|---:|---:|---|---:|---:|---|")
    for cycle in range(1, args.cycles + 1):
        port = free_port()
        base = f"http://127.0.0.1:{port}"
        proc = serve_subprocess(data, port)
        try:
            if password is None:
                password = first_admin_password(proc)
            wait_healthy(base, proc)
            c = admin_client(base, password)
            prev_ok = all(c.get(f"/api/v1/sessions/{s}").json()["state"] == "interrupted" for s in previous)
            prev_ok &= all(c.get(f"/api/v1/sessions/{s}/summary").status_code == 200 for s in previous)
            sids = [hip_rom_session(c, f"K{cycle}-{k}") for k in range(args.sessions)]
            stop_writes = threading.Event()

            def writer() -> None:  # API writes in flight when the kill comes
                with httpx.Client(base_url=base, headers=dict(c.headers), timeout=5) as w:
                    i = 0
                    while not stop_writes.is_set():
                        try:
                            w.post(
                                "/api/v1/patients",
                                json={"code": f"W{cycle}-{i}", "leg_side": "left", "body_mass_kg": 60, "height_m": 1.6},
                            )
                        except httpx.HTTPError:
                            return
                        i += 1

            th = threading.Thread(target=writer, daemon=True)
            th.start()
            wait = rng.uniform(1.5, 3.0)
            time.sleep(wait)
            seen = {s: (c.get(f"/api/v1/sessions/{s}").json()["live"]["sim_t"], time.monotonic()) for s in sids}
            os.kill(proc.pid, signal.SIGKILL)
            wall_kill = time.monotonic()
            proc.wait(10)
            stop_writes.set()
            th.join(10)
            c.close()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        t_at_kill = {s: t + (wall_kill - w) for s, (t, w) in seen.items()}
        ok, lost, stored = check_file(db, sids, t_at_kill)
        cycle_ok = ok and lost <= 1.0 and prev_ok
        all_ok &= cycle_ok
        worst_lost = max(worst_lost, lost)
        print(
            f"| {cycle} | {len(sids)} | {wait:.1f} s | {'ok' if ok else 'FAILED'} | {stored} | "
            f"{lost * 1000:.0f} ms | {'yes' if prev_ok else 'NO'} |",
            flush=True,
        )
        previous = sids
    # the last cycle's sessions, after one more restart
    port = free_port()
    proc = serve_subprocess(data, port)
    try:
        wait_healthy(f"http://127.0.0.1:{port}", proc)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as c:
            tok = c.post("/api/v1/auth/token", data={"username": "admin", "password": password}).json()["access_token"]
            c.headers["Authorization"] = f"Bearer {tok}"
            all_ok &= all(c.get(f"/api/v1/sessions/{s}").json()["state"] == "interrupted" for s in previous)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
    print(
        f"\n{args.cycles} kill -9 cycles: worst samples lost {worst_lost * 1000:.0f} ms; "
        + ("every check passed" if all_ok else "A CHECK FAILED")
    )
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
