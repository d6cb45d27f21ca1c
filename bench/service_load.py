"""``python -m bench.service_load``: API latency and throughput under 50 concurrent clients.

Builds a store of ``--sessions`` (default 1 000) completed sessions directly
through ``app.store.crud`` / ``app.store.models`` (100 patients, one hip ROM
prescription each, every session with ``--samples`` full-rate samples of a
real simulated run — patient plant, CGPD at 1 kHz — in 0.25 s chunks, its
events and its summary), starts a real ``rehab serve`` on it in a separate
process (viewer off), and drives it with ``--clients`` concurrent HTTP
clients (threads, one keep-alive connection each) for three operations:

* ``GET /api/v1/sessions?limit=50`` (listing, newest first),
* ``GET /api/v1/sessions/{id}/summary`` (random session),
* ``GET /api/v1/sessions/{id}/export.csv`` (random session, every sample).

Prints p50 / p99 latency and throughput per operation. Every response must
be a 200 (counted otherwise).
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np

from tests.support.server import free_port

PASSWORD = "bench-password-123"


def recorded_run(n_samples: int) -> tuple[np.ndarray, dict[str, np.ndarray], object]:
    """``n_samples`` records of a real hip ROM run at 1 kHz (patient plant, CGPD) and its exercise."""
    import types

    from app.live.plan import build_plan, default_patient_limits
    from app.api.schemas import PrescriptionCreate
    from app.settings import Settings
    from core.simulate import LiveSimulation

    patient = types.SimpleNamespace(body_mass_kg=75.0, height_m=1.75, **default_patient_limits())
    spec = PrescriptionCreate(
        patient_id=1,
        exercise_type="hip_rom",
        hip_flexion_min_deg=0,
        hip_flexion_max_deg=40,
        period_s=4.0,
        repetitions=3,
    )
    ex = build_plan(spec, patient, Settings(data_dir=tempfile.gettempdir(), viewer=False))
    sim = LiveSimulation(
        ex.make_controller(),
        ex.trajectory,
        plant=ex.plant,
        dt=ex.dt,
        control_rate=ex.control_rate,
        q0=ex.q0,
        record_every=4,
        limits=ex.limits.to_kernel(),
    )
    res = sim.advance(n_samples * 1e-3)
    k = min(n_samples, len(res.t))
    arrays = {
        "q": res.q[:k],
        "qd": res.qd[:k],
        "q_ref": res.q_ref[:k],
        "qd_ref": res.qd_ref[:k],
        "tau": res.tau[:k],
        "error": (res.q_ref - res.q)[:k],
    }
    return res.t[:k], arrays, (spec, ex)


def build_store(data_dir: Path, n_sessions: int, n_samples: int) -> None:
    """The store: an administrator, 100 patients, n_sessions completed sessions with samples and summaries."""
    from app.live import states
    from app.store import crud
    from app.store.db import make_engine, make_sessionmaker, migrate
    from app.store.models import Session
    from app.live.summary import SummaryAccumulator

    engine = make_engine(f"sqlite:///{data_dir / 'rehab.db'}")
    migrate(engine)
    sm = make_sessionmaker(engine)
    t, arrays, (spec, ex) = recorded_run(n_samples)
    acc = SummaryAccumulator()
    acc.update(t, arrays["q"], arrays["tau"], arrays["error"])
    summary = acc.result(0, [])
    chunk = 250
    with sm() as db:
        admin = crud.create_user(db, "admin", PASSWORD, is_admin=True)
        rxs = []
        for i in range(100):
            p = crud.create_patient(
                db,
                {
                    "code": f"LOAD-{i:03d}",
                    "leg_side": "right",
                    "body_mass_kg": 75.0,
                    "height_m": 1.75,
                    "notes": "",
                    **_limits(),
                },
                admin,
            )
            rxs.append(
                crud.create_prescription(
                    db,
                    p,
                    spec.model_dump(mode="json") | {"patient_id": p.id},
                    {k: v for k, v in ex.derived.items() if k != "stability"},
                    admin,
                )
            )
        for i in range(n_sessions):
            rx = rxs[i % len(rxs)]
            s = Session(
                patient_id=rx.patient_id,
                prescription_id=rx.id,
                state=states.COMPLETED,
                created_by=admin.id,
                sim_t=float(t[-1]),
                summary=summary,
            )
            db.add(s)
            db.flush()
            crud.add_event(
                db, s.id, "state", "session scheduled", t=0.0, data={"state": states.SCHEDULED}, commit=False
            )
            crud.add_event(
                db, s.id, "state", "session completed", t=float(t[-1]), data={"state": states.COMPLETED}, commit=False
            )
            for seq, a in enumerate(range(0, t.size, chunk)):
                crud.add_chunk(db, s.id, seq, a, t[a : a + chunk], {k: v[a : a + chunk] for k, v in arrays.items()})
            if i % 50 == 49:
                db.commit()
        db.commit()
    engine.dispose()


def _limits() -> dict:
    from app.live.plan import default_patient_limits

    return default_patient_limits()


def drive(base: str, token: str, clients: int, requests_each: int, path_of) -> dict:
    """``clients`` threads, each sending ``requests_each`` requests of ``path_of(rng)``; latencies and throughput."""
    lat: list[float] = []
    bad = [0]
    lock = threading.Lock()
    barrier = threading.Barrier(clients + 1)

    def worker(k: int) -> None:
        rng = random.Random(k)
        mine = []
        with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=120) as c:
            c.get("/api/v1/health")
            barrier.wait()
            for _ in range(requests_each):
                t0 = time.perf_counter()
                r = c.get(path_of(rng))
                _ = r.content
                mine.append(time.perf_counter() - t0)
                if r.status_code != 200:
                    with lock:
                        bad[0] += 1
        with lock:
            lat.extend(mine)

    with ThreadPoolExecutor(clients) as pool:
        futs = [pool.submit(worker, k) for k in range(clients)]
        barrier.wait()
        t0 = time.perf_counter()
        for f in futs:
            f.result()
        wall = time.perf_counter() - t0
    a = np.array(lat)
    return {
        "n": a.size,
        "p50_ms": float(np.percentile(a, 50) * 1e3),
        "p99_ms": float(np.percentile(a, 99) * 1e3),
        "rps": a.size / wall,
        "non_200": bad[0],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.service_load", description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=1000)
    ap.add_argument("--samples", type=int, default=2000, help="samples per session (1 kHz: 2000 = 2 s)")
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--requests", type=int, default=20, help="requests per client and operation")
    ap.add_argument("--workers", type=int, default=1, help="API worker processes (rehab serve --workers)")
    ap.add_argument("--only", choices=["list", "summary", "export"], help="one operation only")
    ap.add_argument(
        "--wrk",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="also drive the listing with wrk (C, Debian's wrk package) for this long, when installed",
    )
    args = ap.parse_args(argv)
    data = Path(tempfile.mkdtemp(prefix="rehab-load-"))
    t0 = time.perf_counter()
    build_store(data, args.sessions, args.samples)
    size_mb = (data / "rehab.db").stat().st_size / 1e6
    print(
        f"store: {args.sessions} sessions x {args.samples} samples, {size_mb:.0f} MB, built in "
        f"{time.perf_counter() - t0:.1f} s"
    )
    port = free_port()
    env = {**os.environ, "REHAB_LOGIN_MAX_FAILURES": "1000"}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "app.cli",
            "serve",
            "--data-dir",
            str(data),
            "--port",
            str(port),
            "--no-viewer",
            "--log-level",
            "warning",
            "--workers",
            str(args.workers),
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        start_new_session=True,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{base}/api/v1/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        token = httpx.post(f"{base}/api/v1/auth/token", data={"username": "admin", "password": PASSWORD}).json()[
            "access_token"
        ]
        ops = [
            ("list", "list sessions (limit 50)", lambda rng: "/api/v1/sessions?limit=50"),
            ("summary", "read a summary", lambda rng: f"/api/v1/sessions/{rng.randint(1, args.sessions)}/summary"),
            (
                "export",
                f"export CSV ({args.samples} samples)",
                lambda rng: f"/api/v1/sessions/{rng.randint(1, args.sessions)}/export.csv",
            ),
        ]
        ops = [(name, path) for key, name, path in ops if args.only in (None, key)]
        print(
            f"\n{args.clients} concurrent clients, {args.requests} requests each per operation, "
            f"{args.workers} API worker(s)\n"
        )
        print("| operation | requests | p50 | p99 | throughput | non-200 |")
        print("|---|---:|---:|---:|---:|---:|")
        for name, path in ops:
            drive(base, token, min(args.clients, 5), 2, path)  # warm-up
            r = drive(base, token, args.clients, args.requests, path)
            print(
                f"| {name} | {r['n']} | {r['p50_ms']:.0f} ms | {r['p99_ms']:.0f} ms | {r['rps']:.0f} /s | "
                f"{r['non_200']} |",
                flush=True,
            )
        if args.wrk and shutil.which("wrk"):
            print(f"\nwrk, {args.clients} connections, 2 threads, {args.wrk:g} s: GET /api/v1/sessions?limit=50")
            out = subprocess.run(
                [
                    "wrk",
                    "-t2",
                    f"-c{args.clients}",
                    f"-d{args.wrk:g}s",
                    "--latency",
                    "-H",
                    f"Authorization: Bearer {token}",
                    f"{base}/api/v1/sessions?limit=50",
                ],
                capture_output=True,
                text=True,
            ).stdout
            keys = ("50%", "99%", "Requests/sec", "Non-2xx", "Latency ", "requests in")
            print("\n".join(line for line in out.splitlines() if any(k in line for k in keys)))
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
