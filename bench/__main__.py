"""``python -m bench``: measure the simulator against its peers and print a table.

Every figure is measured in this run on this machine, and speed is reported
as a ratio against a peer measured side by side:

1. 10 s of CGPD (paper gains) on the ideal plant at dt = 0.25 ms, best of 10
   calls after a warm-up call: the real-time factor (simulated s per
   wall-clock s) of everything ``simulate()`` does.
2. Cost per RK4 step of the same closed loop: ours vs MuJoCo (RK4, 0.25 ms,
   stepped from Python with the CGPD torque computed in numpy each step) and
   vs a plain-numpy RK4 loop (:class:`bench.models.NumpyLeg`).
3. A batch of 1000 parameter sets x 5 s at 1 kHz (IDPD, dt = 1 ms: the paper's
   CGPD gains are unstable at a 1 ms step, see docs/design.md) in
   trajectory-steps per second.
4. Cold start: the first ``simulate`` call in a fresh interpreter with an
   empty numba cache (everything compiled) and with the warm cache.
5. The research engine (:mod:`bench.engine`, issue 17), side by side: whole
   ``simulate()`` vs its bare compiled loop vs a hand-written C loop built with
   the system compiler (:mod:`bench.c_reference`; skipped with a note without
   one), the SIMD batch vs the scalar batch on each law and plant, and the fast
   fuzzy law next to CGPD; with the agreement of each pair.
6. The therapy modes' laws (:mod:`bench.modes`, issue 13) in their compiled loop with a simulated
   patient, as real-time factors and as ratios against CGPD timed in the same run (same plant, step
   and control rate).

It also checks that MuJoCo, an independent engine, produces the same motion
(maximum joint-angle difference), so the speed is not bought with wrong physics.

Options: ``--quick`` shortens every run (for a smoke test), ``--batch N``
changes the batch size.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

from bench.engine import best_of
from bench.models import NumpyLeg, mujoco_model, run_mujoco_cgpd

COLD_SNIPPET = """
import time
t0 = time.perf_counter()
from core.control import CGPD
from core.simulate import simulate
from core.trajectory import Sine
t1 = time.perf_counter()
simulate(CGPD(), Sine(), 0.01)
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} logical CPUs, Python {platform.python_version()}, {platform.system()}"


def cold_start(env_extra: dict | None) -> tuple[float, float, float]:
    """(import s, first simulate s, process wall s) in a fresh interpreter."""
    env = dict(os.environ)
    if env_extra:
        env.update(env_extra)
    cwd = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    t = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", COLD_SNIPPET], env=env, cwd=cwd, capture_output=True, text=True, check=True
    )
    wall = time.perf_counter() - t
    imp, first = (float(v) for v in out.stdout.split()[-2:])
    return imp, first, wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short runs (smoke test; figures are noisy)")
    ap.add_argument("--batch", type=int, default=1000, help="parameter sets in the batch benchmark")
    ap.add_argument(
        "--all",
        action="store_true",
        help="also the proof sections: fault injection (bench.faults), API load with 50 clients on "
        "1 000 sessions (bench.service_load), live-session capacity (bench.live_sessions), "
        "live sessions under web traffic (bench.live_load), emergency-stop latency "
        "(bench.estop_latency), "
        "exports of a 1-hour session (bench.exports) and 20 kill -9 cycles (bench.durability)",
    )
    args = ap.parse_args(argv)
    if args.all:
        rc = _core(args)
        return rc or _proof_sections(args.quick)
    return _core(args)


def _proof_sections(quick: bool) -> int:
    """The fault table, the API load and the live-session capacity, each in a fresh interpreter."""
    sections = [
        ("Fault injection (python -m bench.faults)", ["-m", "bench.faults"]),
        (
            "API load (python -m bench.service_load)",
            ["-m", "bench.service_load"]
            + (["--sessions", "100", "--clients", "10", "--requests", "5"] if quick else []),
        ),
        (
            "Live sessions (python -m bench.live_sessions)",
            ["-m", "bench.live_sessions"]
            + (["--seconds", "3", "--sessions", "1", "10"] if quick else ["--sessions", "1", "10", "20", "30"]),
        ),
        (
            "Telemetry latency (python -m bench.telemetry_latency)",
            ["-m", "bench.telemetry_latency"]
            + (["--sessions", "1", "--seconds", "2"] if quick else ["--sessions", "1", "10", "20"]),
        ),
        (
            "Data out: exports, max_points and summary on a 1-hour session, against the release before "
            "(python -m bench.exports)",
            ["-m", "bench.exports"] + (["--quick"] if quick else []),
        ),
        (
            "Live sessions under web traffic, against the single-process design (python -m bench.live_load)",
            ["-m", "bench.live_load"] + (["--seconds", "5", "--scenarios", "flood"] if quick else []),
        ),
        (
            "Emergency stop: request to drive cut, from the owning and from another process "
            "(python -m bench.estop_latency)",
            ["-m", "bench.estop_latency"] + (["--trials", "5"] if quick else []),
        ),
        (
            "Durability: kill -9 during live sessions (python -m bench.durability)",
            ["-m", "bench.durability"] + (["--cycles", "2"] if quick else []),
        ),
    ]
    rc = 0
    for title, cmd in sections:
        print(f"\n## {title}\n", flush=True)
        rc |= subprocess.call([sys.executable, *cmd])
    return rc


def _core(args: argparse.Namespace) -> int:

    from core.control import CGPD, IDPD
    from core.params import LegParams
    from core.plant import Plant
    from core.simulate import simulate, simulate_batch
    from core.trajectory import Sine

    quick = args.quick
    dt = 2.5e-4
    duration = 1.0 if quick else 10.0
    reference = Sine(amplitude=(0.5, -0.4, 0.2), omega=(1.0, 1.0, 1.0), offset=(0.0, -0.2, 0.1))
    rows: list[tuple[str, str, str]] = []
    checks: list[tuple[str, str]] = []

    print(f"machine: {machine()}")
    print("warming up (numba compile or cache load) ...", flush=True)
    t = time.perf_counter()
    simulate(CGPD(), reference, 0.01, dt=dt)
    simulate(IDPD(), reference, 0.01, dt=1e-3)
    simulate_batch([IDPD(), IDPD()], reference, 0.01, dt=1e-3, keep_results=False)
    print(f"  warm-up took {time.perf_counter() - t:.2f} s")

    # 1. Real time factor -----------------------------------------------------
    n_steps = int(round(duration / dt))
    wall = best_of(lambda: simulate(CGPD(), reference, duration, dt=dt), 10)
    rtf = duration / wall
    ours_step = wall / n_steps
    rows.append(
        ("CGPD, ideal plant, dt 0.25 ms", f"{duration:g} s simulated in {wall * 1e3:.1f} ms", f"{rtf:,.0f}x real time")
    )
    # simulate() checks stability first; the verdict is cached per configuration, so the row above pays
    # only the cache look-up. A configuration seen for the first time pays the linearisation too:
    from core import stability

    def first_time() -> None:
        stability._RADII.clear()
        simulate(CGPD(), reference, duration, dt=dt)

    wall_new = best_of(first_time, 10)
    rows.append(
        (
            "  the same, a configuration not checked before",
            f"{duration:g} s simulated in {wall_new * 1e3:.1f} ms",
            f"{duration / wall_new:,.0f}x (check {(wall_new - wall) * 1e3:.2f} ms)",
        )
    )

    # 2. Per step vs MuJoCo and plain numpy -------------------------------------
    p = LegParams()
    mj_dur = 0.5 if quick else 2.0
    mj_steps = int(round(mj_dur / dt))
    run_mujoco_cgpd(p, reference, 0.01, dt, continuous=False)  # warm-up
    mj_wall = best_of(lambda: run_mujoco_cgpd(p, reference, mj_dur, dt, continuous=False), 2)
    mj_step = mj_wall / mj_steps
    rows.append(
        (
            "per RK4 step: MuJoCo (Python loop, numpy CGPD)",
            f"{mj_step * 1e6:.2f} us vs ours {ours_step * 1e6:.3f} us",
            f"ours {mj_step / ours_step:,.0f}x faster",
        )
    )

    mjc_wall = best_of(lambda: run_mujoco_cgpd(p, reference, mj_dur, dt, continuous=True), 2)
    mjc_step = mjc_wall / mj_steps
    rows.append(
        (
            "per RK4 step: MuJoCo, CGPD at every stage (callback)",
            f"{mjc_step * 1e6:.2f} us vs ours {ours_step * 1e6:.3f} us",
            f"ours {mjc_step / ours_step:,.0f}x faster",
        )
    )

    np_dur = 0.1 if quick else 0.5
    np_steps = int(round(np_dur / dt))
    leg = NumpyLeg(p)
    np_wall = best_of(lambda: leg.run_cgpd(reference, np_dur, dt), 2)
    np_step = np_wall / np_steps
    rows.append(
        (
            "per RK4 step: plain numpy RK4 loop",
            f"{np_step * 1e6:.1f} us vs ours {ours_step * 1e6:.3f} us",
            f"ours {np_step / ours_step:,.0f}x faster",
        )
    )

    # 3. Batch ----------------------------------------------------------------------
    B = 50 if quick else args.batch
    b_dur, b_dt = 5.0, 1e-3
    rng = np.random.default_rng(0)
    scale = rng.uniform(0.7, 1.4, (B, 3))
    plants = [Plant(body=LegParams().scaled(s)) for s in scale]
    gains = rng.uniform(0.8, 1.2, B)
    controllers = [IDPD(Kp=156.25 * g * g, Kd=25.0 * g) for g in gains]
    # warm up with the whole batch: its size chooses the engine (SIMD lanes for many runs), and a warm-up of
    # four rows left the lane kernel's first compile (35 s on a fresh cache) inside the timed run
    simulate_batch(controllers, reference, 0.05, plants=plants, dt=b_dt, record_every=10, keep_results=False)
    b_wall = best_of(
        lambda: simulate_batch(
            controllers, reference, b_dur, plants=plants, dt=b_dt, record_every=10, keep_results=False
        ),
        1 if not quick else 2,
    )
    b_steps = B * int(round(b_dur / b_dt))
    rows.append(
        (
            f"batch {B} parameter sets x {b_dur:g} s at 1 kHz (IDPD)",
            f"{b_wall:.2f} s wall",
            f"{b_steps / b_wall / 1e6:.1f} M trajectory-steps/s",
        )
    )
    # The batch's first row equals a single run (the bit-for-bit property, spot check).
    one = simulate(controllers[0], reference, 0.5, plant=plants[0], dt=b_dt, record_every=10)
    two = simulate_batch(controllers[:3], reference, 0.5, plants=plants[:3], dt=b_dt, record_every=10)
    checks.append(("batch row 0 == single run (bit for bit)", str(np.array_equal(one.q, two.results[0].q))))

    # 4. Cold start -----------------------------------------------------------------
    cold_start(None)  # make sure the regular cache is populated
    warm = cold_start(None)
    with tempfile.TemporaryDirectory(prefix="numba-cold-") as tmp:
        cold = cold_start({"NUMBA_CACHE_DIR": tmp})
    rows.append(
        (
            "cold start, empty numba cache",
            f"import {cold[0]:.2f} s + first call {cold[1]:.2f} s",
            f"{cold[2]:.2f} s process",
        )
    )
    rows.append(
        (
            "cold start, warm numba cache",
            f"import {warm[0]:.2f} s + first call {warm[1]:.2f} s",
            f"{warm[2]:.2f} s process ({cold[1] / max(warm[1], 1e-9):.0f}x faster first call)",
        )
    )

    # 5. The research engine: single run vs bare loop vs C, SIMD batch, fuzzy law ----
    from bench import engine

    print("research engine (single run, C anchor, SIMD batch, fuzzy law) ...", flush=True)
    engine.single_run(quick, rows, checks)
    engine.batch(quick, args.batch, rows, checks)
    engine.fuzzy_law(quick, rows, checks)

    # 6. The therapy modes' laws (issue 13) against CGPD timed here, same plant, step and rate ----
    from bench import modes

    print("therapy modes (impedance, assist-as-needed, resistive, transparent) ...", flush=True)
    modes.therapy_modes(quick, rows, best_of)

    # Independent-engine agreement --------------------------------------------------
    agree_dur = 0.5 if quick else 2.0
    ours = simulate(CGPD(), reference, agree_dur, dt=dt).q
    mj_cont = run_mujoco_cgpd(p, reference, agree_dur, dt, continuous=True)
    mj_zoh = run_mujoco_cgpd(p, reference, agree_dur, dt, continuous=False)
    npq = leg.run_cgpd(reference, min(agree_dur, np_dur), dt)
    checks.append(
        (
            f"MuJoCo vs ours, CGPD {agree_dur:g} s, control at every RK4 stage",
            f"max |dq| = {np.abs(mj_cont - ours).max():.2e} rad",
        )
    )
    # Holding the torque over a 0.25 ms step is a 4 kHz zero-order hold of the true state: with the
    # paper's Kd the discrete damping loop has eigenvalue 1 - dt*lambda_max(M^-1 Kd), below -1 near q = 0.
    from core.dynamics import LegDynamics

    lam = float(np.max(np.linalg.eigvals(np.linalg.inv(LegDynamics(p).mass_matrix(np.zeros(3))) * 50.0).real))
    checks.append(
        (
            f"MuJoCo vs ours, CGPD {agree_dur:g} s, torque held over each step (timed loop)",
            f"max |dq| = {np.abs(mj_zoh - ours).max():.2e} rad (dt*lambda_max(M^-1 Kd) at q=0 = "
            f"{dt * lam:.2f}; > 2 means that hold is unstable)",
        )
    )
    checks.append(
        (
            f"plain numpy RK4 vs ours, CGPD {min(agree_dur, np_dur):g} s",
            f"max |dq| = {np.abs(npq - ours[: npq.shape[0]]).max():.2e} rad",
        )
    )
    free = free_fall_agreement(p)
    checks.append(("MuJoCo vs ours, free fall 1 s (tau = 0) from q = (0.3, -0.5, 1.2)", f"max |dq| = {free:.2e} rad"))

    print()
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    print(f"{'benchmark':<{w0}}  {'measured':<{w1}}  ratio")
    print("-" * (w0 + w1 + 30))
    for a, b, c in rows:
        print(f"{a:<{w0}}  {b:<{w1}}  {c}")
    print()
    w = max(len(c[0]) for c in checks)
    print(f"{'check':<{w}}  result")
    print("-" * (w + 30))
    for a, b in checks:
        print(f"{a:<{w}}  {b}")
    return 0


def free_fall_agreement(p, duration: float = 1.0, dt: float = 2.5e-4) -> float:
    """Max joint-angle difference of a free fall, ours (tau = 0 controller) vs MuJoCo."""
    import mujoco

    from bench.zero import ZeroTorque
    from core.simulate import simulate
    from core.trajectory import Step

    q0 = np.array([0.3, -0.5, 1.2])
    ours = simulate(ZeroTorque(), Step(target=q0), duration, dt=dt, q0=q0, check=False).q  # no controller to check
    model, data = mujoco_model(p, dt)
    data.qpos[:] = q0
    out = [data.qpos.copy()]
    for _ in range(ours.shape[0] - 1):
        mujoco.mj_step(model, data)
        out.append(data.qpos.copy())
    return float(np.abs(np.array(out) - ours).max())


if __name__ == "__main__":
    sys.exit(main())
