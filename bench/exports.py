"""``python -m bench.exports``: a long session's data out, this code against the release before, in one run.

For each code tree (this one, and ``--baseline REV``, default ``aee8543``: the
release before issue 14, extracted with ``git archive``):

1. build a store holding one synthetic ``--seconds`` (default 3600) session at
   1 kHz through that tree's own ``crud.add_chunk`` - the chunks of a real
   simulated hip ROM run (patient plant, CGPD; ``tests/support/records.py``),
   repeated with time and index continued - state ``interrupted`` and no stored
   summary, as a session the service did not finish; report the cost per chunk
   of ``add_chunk`` + commit and the bytes per sample (chunk data, pyramid,
   whole database file);
2. start that tree's real ``rehab serve`` on the store (a separate process,
   no viewer) and time over HTTP, streaming and discarding the body:
   ``samples?max_points=3000`` and ``summary`` (best and median of 5; the
   summary's stored copy is deleted before each call, so each computes it),
   ``record`` (the printable report's clinical record, whose range within the
   exercise is computed on first use) and **the log page on first open**: the
   requests ``static/js/log.js`` (and the header's ``frame``) makes, in its
   order - ``auth/me``, ``dashboard/config``, the session, then at once its
   prescription, patient, ``summary``, ``events`` and ``record``, then
   ``samples?max_points=3000`` - from the first byte asked to the last byte
   read (best and median of 5, the stored summary and record deleted before
   each, so each computes them as on a session's first open), then every
   export format the tree has (CSV, JSON; this tree also Parquet,
   C3D decimated to fit 65 535 frames and a 65 s full-rate C3D window, FHIR):
   seconds for the whole export, rows per second and the growth of the
   server's resident memory (``/proc/PID/status`` VmRSS sampled every 10 ms,
   peak during the request minus before it);
3. in one process of that tree, without HTTP (trees with ``app/export/text.py``):
   the whole CSV export as the route streams it (``text.csv_stream``), and
   the same pass cut into its stages, each timed on its own: reading the
   chunks (``record.batches``: query, decode, join), the value matrix
   (``table.values``) and the formatter (``text.format_rows``), in rows/s.

Prints one markdown table per tree and the ratios. ``--quick`` = 300 s;
``--formats csv,json`` measures only those exports.
"""

from __future__ import annotations

import argparse
import json
import os
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from concurrent.futures import ThreadPoolExecutor

import httpx

from tests.support.server import free_port, wait_healthy

ROOT = Path(__file__).resolve().parents[1]
USER, PASSWORD = "records-admin", "records-password"
BUILD = """
import sys, time
from app.store.db import make_engine, make_sessionmaker, migrate
from tests.support.records import store_session
engine = make_engine(f"sqlite:///{sys.argv[1]}/rehab.db"); migrate(engine)
sm = make_sessionmaker(engine)
store_session(sm, 5.0, code="WARM-UP")
t = time.perf_counter()
sid = store_session(sm, float(sys.argv[2]), state="interrupted", code="LONG")
print(sid, time.perf_counter() - t)
"""


STAGES = """
import json, sys, time
from app.export import record, table, text
from app.store.db import make_engine, make_sessionmaker
sm = make_sessionmaker(make_engine(f"sqlite:///{sys.argv[1]}/rehab.db"))
sid = int(sys.argv[2])
with sm() as db:
    rec = record.load(db, sid, sm)
for _ in text.csv_stream(rec):  # compiled kernels loaded, the store's pages in the cache
    break
t = time.perf_counter()
size = sum(len(b) for b in text.csv_stream(rec))
stream_s = time.perf_counter() - t
spent = {"read": 0.0, "values": 0.0, "format": 0.0}
rows, it = 0, rec.batches(text.BATCH)
while True:
    t0 = time.perf_counter()
    block = next(it, None)
    t1 = time.perf_counter()
    if block is None:
        break
    vals = table.values(block)
    t2 = time.perf_counter()
    text.format_rows(block.t, vals)
    spent["read"] += t1 - t0
    spent["values"] += t2 - t1
    spent["format"] += time.perf_counter() - t2
    rows += block.t.size
print(json.dumps({"rows": rows, "bytes": size, "csv_stream": rows / stream_s,
                  **{k: rows / v for k, v in spent.items()}}))
"""


def tree(rev: str | None) -> Path:
    """This worktree, or ``rev`` extracted to a temporary directory (with this tree's store builder)."""
    if rev is None:
        return ROOT
    out = Path(tempfile.mkdtemp(prefix=f"rehab-{rev}-"))
    archive = subprocess.run(["git", "archive", rev], cwd=ROOT, capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(out)], input=archive, check=True)
    (out / "tests" / "support" / "records.py").write_bytes((ROOT / "tests" / "support" / "records.py").read_bytes())
    return out


def build(code: Path, data: Path, seconds: float) -> tuple[int, float]:
    """Store the warm-up and the long session with ``code``'s own store; returns (session id, build seconds)."""
    env = {**os.environ, "PYTHONPATH": str(code)}
    out = subprocess.run(
        [sys.executable, "-c", BUILD, str(data), str(seconds)],
        cwd=code,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    sid, wall = out.stdout.split()[-2:]
    return int(sid), float(wall)


def sizes(data: Path, sid: int) -> dict[str, float]:
    db = sqlite3.connect(data / "rehab.db")
    db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    n = db.execute("select sum(n) from sample_chunks where session_id=?", (sid,)).fetchone()[0]
    chunks = db.execute("select sum(length(data)) from sample_chunks where session_id=?", (sid,)).fetchone()[0]
    has_pyramid = db.execute("select count(*) from sqlite_master where name='sample_envelopes'").fetchone()[0]
    pyr = (
        db.execute("select coalesce(sum(length(data)), 0) from sample_envelopes where session_id=?", (sid,)).fetchone()[
            0
        ]
        if has_pyramid
        else 0
    )
    db.close()
    return {"samples": n, "chunk": chunks / n, "pyramid": pyr / n, "file": (data / "rehab.db").stat().st_size / n}


class RSS:
    """Peak resident memory of a process while a block runs."""

    def __init__(self, pid: int) -> None:
        self.pid = pid

    def now(self) -> int:
        with open(f"/proc/{self.pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
        return 0

    def __enter__(self) -> "RSS":
        self.before = self.peak = self.now()
        self.samples: list[int] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._watch, daemon=True)
        self._t.start()
        return self

    def _watch(self) -> None:
        while not self._stop.wait(0.01):
            self.samples.append(self.now())
            self.peak = max(self.peak, self.samples[-1])

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._t.join()
        self.peak = max(self.peak, self.now())

    @property
    def growth_mb(self) -> float:
        return (self.peak - self.before) / 1e6

    @property
    def late_growth_mb(self) -> float:
        """Peak in the second half of the request minus peak in the first half (0: memory stayed flat)."""
        half = len(self.samples) // 2
        if half < 2:
            return 0.0
        return (max(self.samples[half:]) - max(self.samples[:half])) / 1e6


def stages(code: Path, data: Path, sid: int) -> dict[str, float] | None:
    """Rows/s of the CSV export in one process of ``code``'s tree and of its stages (None: no such formatter)."""
    if not (code / "app" / "export" / "text.py").exists():
        return None
    env = {**os.environ, "PYTHONPATH": str(code)}
    out = subprocess.run(
        [sys.executable, "-c", STAGES, str(data), str(sid)],
        cwd=code,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.splitlines()[-1])


def log_page(client: httpx.Client, sid: int) -> float:
    """Seconds to load the log page's data as ``static/js/log.js`` asks for it (the parallel ones at once)."""

    def get(path: str, **params: object) -> dict:
        r = client.get(path, params=params)
        if r.status_code != 200:
            raise RuntimeError(f"{path}: HTTP {r.status_code} {r.text[:300]}")
        return r.json()

    t = time.perf_counter()
    get("/auth/me")
    get("/dashboard/config")
    s = get(f"/sessions/{sid}")
    with ThreadPoolExecutor(5) as pool:
        list(
            pool.map(
                lambda a: get(*a[:1], **a[1]),
                [
                    (f"/prescriptions/{s['prescription_id']}", {}),
                    (f"/patients/{s['patient_id']}", {}),
                    (f"/sessions/{sid}/summary", {}),
                    (f"/sessions/{sid}/events", {"limit": 1000}),
                    (f"/sessions/{sid}/record", {}),
                ],
            )
        )
    get(f"/sessions/{sid}/samples", max_points=3000)
    return time.perf_counter() - t


def forget_summary(data: Path, sid: int) -> None:
    """Delete the session's stored summary (and with it the record's stored range): the next read computes it."""
    db = sqlite3.connect(data / "rehab.db", timeout=30)
    db.execute("update sessions set summary = NULL where id = ?", (sid,))
    db.commit()
    db.close()


def serve(code: Path, data: Path) -> tuple[subprocess.Popen, str]:
    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(code), "REHAB_LOGIN_MAX_FAILURES": "1000"}
    env.pop("DATABASE_URL", None)
    # an API without a station where the tree has roles: nothing here runs a session, and a tree's runners
    # compile the simulation kernels first on a fresh cache (minutes)
    role = ["--role", "api"] if "--role" in (code / "app" / "cli" / "serve.py").read_text() else []
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "app.cli",
            "serve",
            "--port",
            str(port),
            "--data-dir",
            str(data),
            "--no-viewer",
            "--log-level",
            "warning",
            *role,
        ],
        cwd=code,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    base = f"http://127.0.0.1:{port}"
    wait_healthy(base, proc)
    return proc, base


def timed(client: httpx.Client, path: str, pid: int, **params: object) -> tuple[float, int, tuple[float, float]]:
    """(seconds, bytes, (RSS growth MB, growth in the second half MB)) of one streamed GET."""
    with RSS(pid) as rss:
        t = time.perf_counter()
        size = 0
        with client.stream("GET", path, params=params) as r:
            if r.status_code != 200:
                raise RuntimeError(f"{path}: HTTP {r.status_code} {r.read()[:300]!r}")
            for piece in r.iter_raw():
                size += len(piece)
        wall = time.perf_counter() - t
    return wall, size, (rss.growth_mb, rss.late_growth_mb)


def run_tree(label: str, code: Path, seconds: float, new: bool, only: set[str] | None = None) -> dict[str, object]:
    data = Path(tempfile.mkdtemp(prefix="rehab-exports-"))
    sid, build_s = build(code, data, seconds)
    sz = sizes(data, sid)
    n = sz["samples"]
    chunks = -(-n // 250)
    proc, base = serve(code, data)
    res: dict[str, object] = {"label": label, "samples": n, "add_chunk_ms": build_s / chunks * 1e3, **sz}
    try:
        c = httpx.Client(base_url=base + "/api/v1", timeout=600)
        c.headers["Authorization"] = (
            "Bearer " + c.post("/auth/token", data={"username": USER, "password": PASSWORD}).json()["access_token"]
        )
        lat = {}
        has_record = c.get(f"/sessions/{sid - 1}/record").status_code == 200
        for name, path, params in (
            ("samples?max_points=3000", f"/sessions/{sid}/samples", {"max_points": 3000}),
            ("summary", f"/sessions/{sid}/summary", {}),
            ("record", f"/sessions/{sid}/record", {}),
        ):
            if name == "record" and not has_record:
                continue
            c.get(f"/sessions/{sid - 1}/summary")  # warm the route
            times = []
            for _ in range(5):
                forget_summary(data, sid)
                times.append(timed(c, path, proc.pid, **params)[0])
            lat[name] = (min(times), statistics.median(times))
        if has_record:
            log_page(c, sid - 1)  # warm the routes
            times = []
            for _ in range(5):
                forget_summary(data, sid)
                times.append(log_page(c, sid))
            lat["log page, first open (10 requests)"] = (min(times), statistics.median(times))
        res["latency"] = lat
        formats = [("CSV", "export.csv", {}, n), ("JSON", "export.json", {}, n)]
        if new:
            every = -(-n // 65535)
            formats += [
                ("Parquet", "export.parquet", {}, n),
                (f"C3D, decimate {every}", "export.c3d", {"decimate": every}, -(-n // every)),
                ("C3D, 65 s window at 1 kHz", "export.c3d", {"t_from": 0, "t_to": 64.999}, 65000),
                ("FHIR Bundle", "export.fhir.json", {}, 0),
            ]
        rows = []
        for name, ext, params, count in formats:
            if only is not None and ext.removeprefix("export.") not in only:
                continue
            timed(c, f"/sessions/{sid - 1}/{ext}", proc.pid, **params)  # warm-up on the short session
            wall, size, grow = timed(c, f"/sessions/{sid}/{ext}", proc.pid, **params)
            rows.append((name, count, wall, size, grow))
        res["exports"] = rows
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    if only is None or "csv" in only:
        res["stages"] = stages(code, data, sid)
    return res


def report(r: dict[str, object]) -> None:
    print(f"\n### {r['label']}: {r['samples']:,} samples\n")
    print(
        f"- storage: chunks {r['chunk']:.1f} B/sample, pyramid {r['pyramid']:.1f} B/sample, database file "
        f"{r['file']:.1f} B/sample; add_chunk + commit {r['add_chunk_ms']:.2f} ms per 250-sample chunk"
    )
    for name, (best, med) in r["latency"].items():
        print(f"- {name}: best {best * 1e3:.0f} ms, median {med * 1e3:.0f} ms")
    print(
        "\n| export | rows | seconds | rows/s | MB | server RSS growth (of it in the 2nd half) |\n"
        "|---|---:|---:|---:|---:|---:|"
    )
    for name, count, wall, size, (grow, late) in r["exports"]:
        rate = f"{count / wall:,.0f}" if count else "–"
        print(f"| {name} | {count:,} | {wall:.2f} | {rate} | {size / 1e6:.1f} | {grow:.0f} MB ({late:+.0f} MB) |")
    st = r.get("stages")
    if st:
        print(
            f"\nCSV in one process, no HTTP ({st['rows']:,} rows, {st['bytes'] / st['rows']:.0f} B/row): "
            f"csv_stream {st['csv_stream']:,.0f} rows/s; its stages alone: read {st['read']:,.0f}, "
            f"values {st['values']:,.0f}, format_rows {st['format']:,.0f} rows/s"
        )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.exports", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=3600.0, help="length of the synthetic session at 1 kHz")
    ap.add_argument("--quick", action="store_true", help="a 300 s session")
    ap.add_argument("--baseline", default="aee8543", help="git revision to measure beside this tree ('' = none)")
    ap.add_argument(
        "--formats",
        default="",
        help="comma-separated exports to measure (csv, json, parquet, c3d, fhir.json); default all",
    )
    args = ap.parse_args(argv)
    seconds = 300.0 if args.quick else args.seconds
    only = set(args.formats.split(",")) if args.formats else None
    results = [run_tree("this tree", ROOT, seconds, new=True, only=only)]
    report(results[0])
    if args.baseline:
        base = tree(args.baseline)
        results.append(
            run_tree(
                f"baseline {args.baseline}",
                base,
                seconds,
                new=(base / "app" / "export" / "parquet.py").exists(),
                only=only,
            )
        )
        report(results[1])
        now, old = results
        print("\n### ratios (baseline / this tree)\n")
        for name in now["latency"]:
            if name in old["latency"]:
                print(f"- {name}: {old['latency'][name][0] / now['latency'][name][0]:.1f}x faster")
        for (name, _, wall, _, _), (_, _, wall_old, _, _) in zip(now["exports"], old["exports"]):
            print(f"- {name} export: {wall_old / wall:.1f}x faster")
        print(f"- bytes per sample (database file): {old['file']:.1f} -> {now['file']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
