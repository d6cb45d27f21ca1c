"""``python -m bench.telemetry_latency``: end-to-end latency of the live telemetry WebSocket.

Starts a real ``rehab serve`` (separate process, viewer off), runs N live
sessions (hip ROM, patient plant, CGPD at 1 kHz, every sample stored) and
watches one of them through ``WS /api/v1/sessions/{id}/telemetry`` for
``--seconds``. Each ``state`` message carries the wall-clock time the runner
published it (``wall``) and the runner's lag behind the wall clock
(``lag_s``), so on one machine:

* delivery = receive time − publish time (runner → state bus → WebSocket → client);
* data age = delivery + lag (how old the newest simulated sample is when it arrives).

Prints p50 / p99 / max of both and the message rate, per N (default 1, 10).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import websockets

from tests.support.server import (
    admin_client,
    first_admin_password,
    free_port,
    hip_rom_session,
    serve_subprocess,
    wait_healthy,
)


async def _watch(url: str, seconds: float) -> tuple[list[float], list[float]]:
    delivery, age = [], []
    async with websockets.connect(url) as ws:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            msg = json.loads(await asyncio.wait_for(ws.recv(), timeout=10))
            now = time.time()
            if msg.get("type") == "state" and "wall" in msg:
                d = now - msg["wall"]
                delivery.append(d)
                age.append(d + max(0.0, msg.get("lag_s") or 0.0))
    return delivery, age


def run(n: int, seconds: float) -> dict:
    data = Path(tempfile.mkdtemp(prefix="rehab-telemetry-"))
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc = serve_subprocess(data, port)
    try:
        password = first_admin_password(proc)
        wait_healthy(base, proc)
        c = admin_client(base, password)
        tok = c.headers["Authorization"].removeprefix("Bearer ")
        sids = [hip_rom_session(c, f"T{k}") for k in range(n)]
        time.sleep(1.0)
        url = f"ws://127.0.0.1:{port}/api/v1/sessions/{sids[0]}/telemetry?token={tok}"
        delivery, age = asyncio.run(_watch(url, seconds))
        c.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except Exception:
            proc.kill()
            proc.wait()
    d, a = np.array(delivery) * 1e3, np.array(age) * 1e3
    return {
        "n": n,
        "msgs": d.size,
        "rate": d.size / seconds,
        "d50": np.percentile(d, 50),
        "d99": np.percentile(d, 99),
        "dmax": d.max(),
        "a50": np.percentile(a, 50),
        "a99": np.percentile(a, 99),
        "amax": a.max(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.telemetry_latency", description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, nargs="*", default=[1, 10])
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args(argv)
    print("| live sessions | states received /s | delivery p50 / p99 / max | data age p50 / p99 / max |")
    print("|---:|---:|---|---|")
    for n in args.sessions:
        r = run(n, args.seconds)
        print(
            f"| {n} | {r['rate']:.1f} | {r['d50']:.1f} / {r['d99']:.1f} / {r['dmax']:.1f} ms | "
            f"{r['a50']:.1f} / {r['a99']:.1f} / {r['amax']:.1f} ms |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
