"""Does the 3D viewer slow the control loop? ``python -m bench.viewer_pace`` (or ``python bench/viewer_pace.py``).

Starts the real service (uvicorn in a thread, temporary SQLite store, the
viser viewer ON, as ``rehab serve`` runs it), starts one live session (hip ROM,
``patient`` plant, CGPD at 1 kHz, full-rate recording) and measures the
session runner's real-time pace with 0, 1 and 5 connected viewers. The viewers
are headless viser clients (:mod:`tests.support.viewer_probe`) in a *separate process*,
as browsers would be, all watching that session (scene at 60 Hz, plots at 30 Hz).

Per viewer count, over ``--seconds``:

* pace: simulated time advanced / wall-clock time (1.000 = real time);
* lag: wall-clock time since the start minus simulated time, read every 50 ms
  (median / p99 / max; about one 20 ms tick when keeping pace);
* tick: the runner's loop period (mean and p99 of the intervals between ticks);
* viewer: the render thread's frame time (mean) and, from the viewers' side,
  plot updates per second and bytes per second each viewer received;
* CPU: this process's CPU time per wall-clock second.

A last control row runs with no viewer but ``--control-hogs`` busy-looping
processes: on a small machine the headless viewers' own process competes with
the runner for the cores (browsers would run elsewhere); the control row shows
what that CPU competition alone does to the lag.

Not a timed test: it prints a table; see docs/benchmarks.md, "The viewer and the control loop".
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _start_service():
    from tests.support.server import free_port, start_in_process
    from app.settings import Settings

    settings = Settings(
        data_dir=tempfile.mkdtemp(prefix="rehab-viewer-bench-"),
        viewer=True,
        viewer_port=free_port(),
        allow_unsupervised=True,
    )
    local = start_in_process(settings)
    return local.app, local.server, local.thread, local.client


def _session(c) -> int:
    from tests.support.server import hip_rom_session

    return hip_rom_session(c, "BENCH-V", repetitions=500, plant="patient", controller="cgpd")


def measure(app, sid: int, n_viewers: int, seconds: float) -> dict:
    mgr = app.state.manager
    viewer = app.state.viewer.viewer
    proc = None
    if n_viewers:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tests.support.viewer_probe",
                viewer.url,
                "--n",
                str(n_viewers),
                "--session",
                str(sid),
                "--seconds",
                str(seconds + 2.0),
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            text=True,
        )
        line = proc.stdout.readline()  # {"ready": true} once every viewer has its plots
        assert "ready" in line, line
    r = mgr.get(sid)
    lags, tick_times, lag_at = [], [], []
    last_ticks = r.ticks
    frames0, ft = viewer.frame_count, []
    cpu0, wall0, sim0 = os.times(), time.monotonic(), r.sim.t
    t_prev = wall0
    while time.monotonic() - wall0 < seconds:
        time.sleep(0.05)
        now = time.monotonic()
        lags.append(now - r.wall0 - r.sim.t)
        lag_at.append(now - wall0)
        dticks = r.ticks - last_ticks
        if dticks:
            tick_times.append((now - t_prev) / dticks)
        last_ticks, t_prev = r.ticks, now
        ft.append(viewer.frame_time)
    cpu1, wall1, sim1, frames1 = os.times(), time.monotonic(), r.sim.t, viewer.frame_count
    seen = {}
    if proc is not None:
        out = proc.communicate(timeout=60)[0]
        for line in out.splitlines():
            if line.startswith("{") and "viewers" in line:
                seen = json.loads(line)
    vs = seen.get("viewers", [])
    lag = np.array(lags)
    return {
        "viewers": n_viewers,
        "pace": (sim1 - sim0) / (wall1 - wall0),
        "lag_med_ms": 1e3 * np.median(lag),
        "lag_p99_ms": 1e3 * np.percentile(lag, 99),
        "lag_max_ms": 1e3 * lag.max(),
        "lag_max_at_s": lag_at[int(np.argmax(lag))],
        "tick_ms": 1e3 * np.mean(tick_times),
        "tick_p99_ms": 1e3 * np.percentile(tick_times, 99),
        "frame_ms": 1e3 * float(np.mean(ft)),
        "viewer_fps": (frames1 - frames0) / (wall1 - wall0),
        "plot_hz": float(np.mean([v["plot_updates_per_s"] for v in vs])) if vs else float("nan"),
        "kB_s": float(np.mean([v["kbytes_per_s"] for v in vs])) if vs else float("nan"),
        "cpu": ((cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)) / (wall1 - wall0),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--viewers", type=int, nargs="*", default=[0, 1, 5])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument(
        "--control-hogs",
        type=int,
        default=2,
        help="finish with a control run: 0 viewers but this many busy-looping processes (the CPU the "
        "headless viewers' own process takes from the runner on a small machine); 0 skips it",
    )
    args = ap.parse_args()
    app, server, th, c = _start_service()
    try:
        sid = _session(c)
        time.sleep(1.0)
        print(
            f"{'viewers':>7} {'pace':>6} {'lag med':>8} {'lag p99':>8} {'lag max':>8} {'tick':>6} {'tick p99':>8} "
            f"{'frame':>6} {'fps':>4} {'plot Hz':>7} {'kB/s':>6} {'CPU':>5}"
        )
        for n in args.viewers:
            m = measure(app, sid, n, args.seconds)
            print(
                f"{m['viewers']:>7} {m['pace']:>6.3f} {m['lag_med_ms']:>6.1f}ms {m['lag_p99_ms']:>6.1f}ms "
                f"{m['lag_max_ms']:>6.1f}ms {m['tick_ms']:>4.1f}ms {m['tick_p99_ms']:>6.1f}ms "
                f"{m['frame_ms']:>4.1f}ms "
                f"{m['viewer_fps']:>4.0f} {m['plot_hz']:>7.1f} {m['kB_s']:>6.0f} {m['cpu']:>5.2f}",
                flush=True,
            )
        if args.control_hogs:
            hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.control_hogs)]
            try:
                m = measure(app, sid, 0, args.seconds)
            finally:
                for h in hogs:
                    h.kill()
            print(
                f"{'0+' + str(args.control_hogs) + 'hog':>7} {m['pace']:>6.3f} {m['lag_med_ms']:>6.1f}ms "
                f"{m['lag_p99_ms']:>6.1f}ms {m['lag_max_ms']:>6.1f}ms {m['tick_ms']:>4.1f}ms "
                f"{m['tick_p99_ms']:>6.1f}ms "
                f"{m['frame_ms']:>4.1f}ms {m['viewer_fps']:>4.0f}       -      -  {m['cpu']:>5.2f}   "
                f"(control: no viewer, {args.control_hogs} CPU-bound processes)",
                flush=True,
            )
        c.post(f"/api/v1/sessions/{sid}/stop")
    finally:
        c.close()
        server.should_exit = True
        th.join(timeout=30)


if __name__ == "__main__":
    main()
