"""``python -m bench.live_sessions``: do concurrent live sessions keep pace with the wall clock?

Starts the real service (uvicorn in a thread, temporary SQLite store, viewer
off), creates N patients with a hip ROM prescription each (patient scenario,
CGPD, 1 kHz control, full-rate recording), starts N sessions and samples
every runner for ``--seconds``:

* lag: wall-clock time since the session started minus simulated time, as
  each runner measures it before its tick advances (about one tick when
  keeping pace), read from the states the runners publish;
* drift: the same at the instant each state is published - it must not grow;
* CPU: CPU time of the service process and every runner process per
  wall-clock second (cores busy);
* stored: samples committed per second across all sessions.

Prints one row per N (default 1, 10, 20).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time


def run(n: int, seconds: float) -> dict:
    """Run ``n`` concurrent sessions for ``seconds`` and return the figures."""
    from app.settings import Settings
    from tests.support.pace import BusPace
    from tests.support.server import hip_rom_session, start_in_process

    data = tempfile.mkdtemp(prefix="rehab-bench-")
    settings = Settings(data_dir=data, viewer=False, allow_unsupervised=True)
    local = start_in_process(settings)
    c = local.client
    sids = [hip_rom_session(c, f"B{i}", repetitions=100, start=False) for i in range(n)]
    for sid in sids:  # started together, after all are scheduled
        c.post(f"/api/v1/sessions/{sid}/start")
    hub = local.app.state.live
    time.sleep(1.0)
    pids = [c.get(f"/api/v1/sessions/{sid}").json()["live"]["pid"] for sid in sids]
    first = _stored(local, sids)
    cpu0, wall0 = process_cpu([os.getpid(), *pids]), time.monotonic()
    pace = BusPace(hub.bus, sids).run(seconds)
    cpu1, wall1 = process_cpu([os.getpid(), *pids]), time.monotonic()
    stored = (_stored(local, sids) - first) / (wall1 - wall0)
    alive = sum(1 for sid in sids if c.get(f"/api/v1/sessions/{sid}").json()["state"] == "running")
    for sid in sids:
        c.post(f"/api/v1/sessions/{sid}/stop")
    local.stop()
    f = pace.figures()
    return {
        "sessions": n,
        "alive": alive,
        "tick_ms": settings.tick_s * 1e3,
        "lag_median_ms": f["lag_median_ms"],
        "lag_p95_ms": f["lag_p95_ms"],
        "lag_max_ms": f["lag_max_ms"],
        "drift_median_ms": f["drift_median_ms"],
        "cpu_cores": (cpu1 - cpu0) / (wall1 - wall0),
        "samples_per_s": stored,
    }


def _stored(local, sids) -> int:
    from app.store import crud

    with local.app.state.sessionmaker() as db:
        return sum(crud.sample_count(db, sid) for sid in sids)


def process_cpu(pids: list[int]) -> float:
    """CPU seconds (user + system) used so far by the processes ``pids`` (Linux ``/proc``)."""
    tck = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tck
        except (OSError, IndexError, ValueError):
            pass
    return total


def main() -> None:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sessions", type=int, nargs="*", default=[1, 10, 20])
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    print(
        f"{'sessions':>8} {'alive':>5} {'tick ms':>7} {'lag med':>8} {'lag p95':>8} {'lag max':>8} "
        f"{'drift med':>9} {'CPU cores':>9} {'samples/s':>9}"
    )
    for n in args.sessions:
        r = run(n, args.seconds)
        print(
            f"{r['sessions']:>8} {r['alive']:>5} {r['tick_ms']:>7.0f} {r['lag_median_ms']:>7.1f}m "
            f"{r['lag_p95_ms']:>7.1f}m {r['lag_max_ms']:>7.1f}m {r['drift_median_ms']:>8.1f}m {r['cpu_cores']:>9.2f} "
            f"{r['samples_per_s']:>9.0f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
