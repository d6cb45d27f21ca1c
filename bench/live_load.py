"""``python -m bench.live_load``: do live sessions keep pace while the API is flooded?

A real ``rehab serve`` (SQLite, viewer off) and, in this process, the clients of issue 11's measurements:

* **flood**: 5 live sessions (hip ROM, patient plant, CGPD at 1 kHz, every sample stored) while 30 client
  threads (half ``GET /sessions?limit=50``, half ``export.csv``) and 2 sending fuzzy-controller previews
  hammer the API for ``--seconds``;
* **listing**: the same 5 sessions under 15 threads of listing only;
* **starts**: 28 live sessions, then 4 concurrent ``POST /start``.

For each: sessions aborted (or interrupted), and each runner's worst lag behind the wall clock (its own
measurement, ``live.max_lag_s``). The client threads run at a lower priority (nice 10), as clients on other
machines would, so that they load the API process rather than take the runners' cores.

Issue 11 measured the single-process design (runners in the API process): the flood aborted 5 of 5
sessions ("control loop stalled", lag up to 300 ms); listing only: none aborted, lag p95 71 ms, max 131 ms;
28 live + 4 starts: 20 of 32 aborted.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

BEFORE = {
    "flood": "5 of 5 aborted, lag up to 300 ms",
    "listing": "0 aborted, lag p95 71 ms, max 131 ms",
    "starts": "20 of 32 aborted",
}


def _client(
    base: str, token: str, method: str, path: str, body: dict | None, stop: threading.Event, counts: dict
) -> None:
    os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 10)
    with httpx.Client(base_url=base, timeout=120, headers={"Authorization": f"Bearer {token}"}) as c:
        while not stop.is_set():
            try:
                code = c.request(method, path, json=body).status_code
                counts[code] = counts.get(code, 0) + 1
            except httpx.HTTPError:
                counts["error"] = counts.get("error", 0) + 1


def _sessions(c: httpx.Client, n: int, tag: str, start: bool = True) -> list[int]:
    from tests.support.service import hip_rom

    out = []
    for i in range(n):
        p = c.post(
            "/api/v1/patients",
            json={
                "code": f"{tag}-{i}-{time.monotonic_ns()}",
                "leg_side": "right",
                "body_mass_kg": 75,
                "height_m": 1.75,
            },
        ).json()["id"]
        rx = c.post(
            "/api/v1/prescriptions",
            json=hip_rom(p, repetitions=100, plant="patient", controller="cgpd", control_rate_hz=1000.0),
        ).json()["id"]
        sid = c.post("/api/v1/sessions", json={"prescription_id": rx}).json()["id"]
        if start:
            r = c.post(f"/api/v1/sessions/{sid}/start")
            if r.status_code != 200:
                raise RuntimeError(r.text)
        out.append(sid)
    return out


def _verdict(c: httpx.Client, sids: list[int]) -> tuple[int, float, dict[str, int]]:
    ended, worst, why = 0, 0.0, {}
    for sid in sids:
        s = c.get(f"/api/v1/sessions/{sid}").json()
        if s["state"] != "running":
            ended += 1
            key = f"{s['state']}: {(s['end_reason'] or '')[:60]}"
            why[key] = why.get(key, 0) + 1
        else:
            worst = max(worst, s["live"]["max_lag_s"])
    return ended, worst, why


def run(scenario: str, seconds: float) -> str:
    from tests.support.server import (
        admin_client,
        first_admin_password,
        free_port,
        serve_subprocess,
        stop_gracefully,
        wait_healthy,
    )

    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc = serve_subprocess(Path(tempfile.mkdtemp(prefix="rehab-load-")), port)
    try:
        password = first_admin_password(proc)
        wait_healthy(base, proc)
        c = admin_client(base, password, timeout=120)
        token = c.headers["Authorization"].split()[1]
        if scenario == "starts":
            live = _sessions(c, 28, "L")
            more = _sessions(c, 4, "S", start=False)
            ths = [threading.Thread(target=lambda s=s: c.post(f"/api/v1/sessions/{s}/start")) for s in more]
            for th in ths:
                th.start()
            for th in ths:
                th.join(120)
            time.sleep(seconds)
            sids = live + more
        else:
            sids = _sessions(c, 5, "F")
            time.sleep(1.0)
            stop, counts = threading.Event(), {}
            jobs = [("GET", "/api/v1/sessions?limit=50", None)] * 15
            if scenario == "flood":
                from tests.support.service import hip_rom

                p = c.get(f"/api/v1/sessions/{sids[0]}").json()["patient_id"]
                preview = hip_rom(p, repetitions=3, controller="fuzzy", plant="patient", control_rate_hz=1000.0)
                jobs += [("GET", f"/api/v1/sessions/{sids[0]}/export.csv", None)] * 15
                jobs += [("POST", "/api/v1/prescriptions/preview", preview)] * 2
            ths = [threading.Thread(target=_client, args=(base, token, m, pth, b, stop, counts)) for m, pth, b in jobs]
            for th in ths:
                th.start()
            time.sleep(seconds)
            stop.set()
            for th in ths:
                th.join(120)
        ended, worst, why = _verdict(c, sids)
        for sid in sids:
            c.post(f"/api/v1/sessions/{sid}/stop")
        c.close()
        text = f"{ended} of {len(sids)} ended early, worst runner lag {worst * 1e3:.0f} ms"
        return text + (" (" + "; ".join(f"{n}x {k}" for k, n in why.items()) + ")" if why else "")
    finally:
        stop_gracefully(proc)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.live_load", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument(
        "--scenarios", nargs="*", default=["flood", "listing", "starts"], choices=["flood", "listing", "starts"]
    )
    args = ap.parse_args(argv)
    print("| scenario | runners in the API process (issue 11) | a process per runner (now) |")
    print("|---|---|---|")
    for sc in args.scenarios:
        print(f"| {sc} | {BEFORE[sc]} | {run(sc, args.seconds)} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
