"""The research engine's section of ``python -m bench`` (issue 17): single run, C anchor, SIMD batch, fuzzy law.

Each function appends ``(benchmark, measured, ratio)`` rows and ``(check, result)`` agreement lines
to the lists it is given; every ratio is against a peer timed in the same run:

* :func:`single_run` — whole :func:`core.simulate.simulate` vs its bare compiled loop
  (:func:`bare_loop`: :func:`core.kernels.integrate` over a prepared reference grid, nothing else)
  vs the hand-written C loop of :mod:`bench.c_reference` (skipped with a note without a compiler),
  and the C loop's motion against ours.
* :func:`batch` — ``simulate_batch(engine="simd")`` vs ``engine="scalar"`` on CGPD and IDPD, ideal and
  realistic plants, continuous and sampled control, and the fuzzy law; trajectory-steps per second
  and the largest joint-angle difference between the two engines.
* :func:`fuzzy_law` — the adaptive fuzzy law's real-time factor, continuous and sampled at 1 kHz, next
  to CGPD's in the same run, and its agreement with the direct law it replaced (the recorded data of
  ``tests/core/test_fuzzy_fast.py``).
"""

from __future__ import annotations

import tempfile
from dataclasses import replace
import time
from pathlib import Path
from typing import Callable

import numpy as np

Rows = list[tuple[str, str, str]]
Checks = list[tuple[str, str]]

AMPLITUDE, OMEGA, OFFSET = (0.5, -0.4, 0.2), 1.0, (0.0, -0.2, 0.1)
FUZZY_DATA = Path(__file__).resolve().parent.parent / "tests" / "core" / "data" / "fuzzy_law_c6186a7.npz"


def reference():
    """The benchmark's sine (hip, knee and ankle together)."""
    from core.trajectory import Sine

    return Sine(amplitude=AMPLITUDE, omega=(OMEGA,) * 3, offset=OFFSET)


def best_of(fn: Callable[[], object], repeat: int) -> float:
    """Smallest wall-clock time of ``repeat`` calls of ``fn`` [s]."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bare_loop(controller, reference, duration: float, dt: float) -> Callable[[], None]:
    """A call of the compiled loop alone, as :func:`core.simulate.simulate` makes it on the ideal plant
    with continuous control (the same helpers prepare it): the reference grid, the initial state and
    the record buffers are built once here, so timing the returned callable times RK4 and the law only."""
    from core import kernels
    from core import simulate as S
    from core.plant import Plant

    plant = Plant()
    n = int(round(duration / dt))
    x0 = S._initial_state(controller, plant, 0.0, 0.0)
    ref, dist = S._grids(reference, plant, 0, dt, n)
    noise = S.encoder_noise(plant, 0, 0, n + 1)
    out_x, out_tau, out_aux, out_ref = S._record_buffers(n + 2, x0.size, plant)
    lim = S.Limits().pack()
    c, pp = controller.pack(), plant.pack()

    def call() -> None:
        x, mem, status = x0.copy(), np.zeros(kernels.MEM_SIZE), np.zeros(3, dtype=np.int64)
        kernels.integrate(
            *controller.flags(),
            c,
            pp,
            *plant.flags(),
            x,
            mem,
            ref,
            dist,
            noise,
            dt,
            n,
            0,
            1,
            True,
            lim,
            out_x,
            out_tau,
            out_aux,
            out_ref,
            status,
        )

    return call


def single_run(quick: bool, rows: Rows, checks: Checks) -> None:
    """10 s of CGPD at 0.25 ms: whole simulate(), its bare loop and the C reference side by side."""
    from bench.c_reference import build, run_cgpd
    from bench.models import NumpyLeg
    from core.control import CGPD
    from core.simulate import simulate

    dt, duration = 2.5e-4, (2.0 if quick else 10.0)
    ref = reference()
    n = int(round(duration / dt))
    repeat = 3 if quick else 10
    cgpd = CGPD()  # an input of simulate(), built once (its construction validates and packs: ~0.1 ms)
    simulate(cgpd, ref, 0.01, dt=dt)
    whole = best_of(lambda: simulate(cgpd, ref, duration, dt=dt), repeat)
    loop = bare_loop(CGPD(), ref, duration, dt)
    loop()
    bare = best_of(loop, repeat)
    rows.append(
        (
            f"single run: whole simulate(), CGPD {duration:g} s at 0.25 ms",
            f"{whole / n * 1e6:.3f} us/step",
            f"{duration / whole:,.0f}x real time, {whole / bare:.2f}x the bare loop",
        )
    )
    rows.append(
        (
            "single run: the bare compiled loop (kernels.integrate)",
            f"{bare / n * 1e6:.3f} us/step",
            f"{duration / bare:,.0f}x real time",
        )
    )
    with tempfile.TemporaryDirectory(prefix="bench-c-") as tmp:
        exe, how = build(tmp)
        if exe is None:
            rows.append(("single run: hand-written C reference", "skipped", how))
            return
        c_wall, c_q = run_cgpd(exe, NumpyLeg(), AMPLITUDE, OMEGA, OFFSET, duration, dt, repeat)
    rows.append(
        (
            f"single run: hand-written C reference ({how})",
            f"{c_wall / n * 1e6:.3f} us/step",
            f"{duration / c_wall:,.0f}x real time; whole simulate() at {c_wall / whole:.2f}x C's speed",
        )
    )
    ours = simulate(CGPD(), ref, duration, dt=dt).q
    checks.append(
        (f"C reference vs ours, CGPD {duration:g} s (same physics?)", f"max |dq| = {np.abs(c_q - ours).max():.2e} rad")
    )


def _batch_cases(quick: bool) -> list[tuple[str, Callable, object, float, float | None, float]]:
    """(label, controller factory(g), plant factory(scale), dt, control_rate, duration) of the batch rows."""
    from core.control import CGPD, IDPD, AdaptiveFuzzy
    from core.params import LegParams
    from core.plant import Plant

    ideal = lambda s: Plant(body=LegParams().scaled(s))  # noqa: E731
    realistic = lambda s: replace(Plant.realistic(), body=LegParams().scaled(s))  # noqa: E731
    T = 0.5 if quick else 2.0
    return [
        ("CGPD, ideal, 0.25 ms, continuous", lambda g: CGPD(Kp=450.0 * g * g, Kd=50.0 * g), ideal, 2.5e-4, None, T),
        ("IDPD, ideal, 1 ms, continuous", lambda g: IDPD(Kp=156.25 * g * g, Kd=25.0 * g), ideal, 1e-3, None, 4 * T),
        (
            "IDPD, realistic (motors, friction), 0.25 ms, sampled 1 kHz",
            lambda g: IDPD(Kp=156.25 * g * g, Kd=25.0 * g),
            realistic,
            2.5e-4,
            1000.0,
            T,
        ),
        (
            "CGPD, realistic, 0.25 ms, sampled 1 kHz",
            lambda g: CGPD(Kp=450.0 * g * g, Kd=50.0 * g),
            realistic,
            2.5e-4,
            1000.0,
            T,
        ),
        ("adaptive fuzzy, ideal, 0.25 ms, sampled 1 kHz", lambda g: AdaptiveFuzzy(), ideal, 2.5e-4, 1000.0, T / 4),
    ]


def batch(quick: bool, size: int, rows: Rows, checks: Checks) -> None:
    """The SIMD batch against the scalar batch, both on all cores (numba threads), per case."""
    from core.simulate import simulate_batch

    ref = reference()
    rng = np.random.default_rng(0)
    B = 64 if quick else size
    scale = rng.uniform(0.8, 1.25, (B, 3))
    gains = rng.uniform(0.8, 1.2, B)
    for label, make, plant_of, dt, rate, T in _batch_cases(quick):
        n_b = B if "fuzzy" not in label else max(16, B // 8)
        ctrls = [make(g) for g in gains[:n_b]]
        plants = [plant_of(s) for s in scale[:n_b]]
        kw = dict(plants=plants, dt=dt, control_rate=rate, record_every=4)
        walls, qs = {}, {}
        for engine in ("scalar", "simd"):
            simulate_batch(ctrls[:16], ref, 0.01, engine=engine, keep_results=False, **{**kw, "plants": plants[:16]})
            walls[engine] = best_of(
                lambda: simulate_batch(ctrls, ref, T, engine=engine, keep_results=False, **kw), 2 if quick else 3
            )
            qs[engine] = simulate_batch(ctrls, ref, T, engine=engine, keep_results=False, **kw).q
        steps = n_b * int(round(T / dt))
        rows.append(
            (
                f"batch {n_b} x {T:g} s: {label}",
                f"simd {steps / walls['simd'] / 1e6:.1f} M steps/s, scalar {steps / walls['scalar'] / 1e6:.1f}",
                f"simd {walls['scalar'] / walls['simd']:.2f}x scalar",
            )
        )
        checks.append(
            (f"SIMD vs scalar batch, {label}", f"max |dq| = {np.abs(qs['simd'] - qs['scalar']).max():.2e} rad")
        )


def fuzzy_law(quick: bool, rows: Rows, checks: Checks) -> None:
    """The adaptive fuzzy law's real-time factor, continuous and sampled, next to CGPD's in this run."""
    from core.control import CGPD, AdaptiveFuzzy
    from core.simulate import simulate

    ref = reference()
    T = 0.5 if quick else 2.0
    repeat = 2 if quick else 5
    simulate(CGPD(), ref, 0.01)
    cgpd = best_of(lambda: simulate(CGPD(), ref, T), repeat)
    fuzzy = AdaptiveFuzzy()
    for dt in (2.5e-4, 1e-3):
        for rate, label in ((None, "continuous"), (1000.0, "sampled at 1 kHz")):
            simulate(fuzzy, ref, 0.01, dt=dt, control_rate=rate)
            wall = best_of(lambda: simulate(fuzzy, ref, T, dt=dt, control_rate=rate), repeat)
            step = f"{dt * 1e3:g} ms"
            if dt > 2.5e-4:
                # how far this step is from one 8x finer (the run's step-size convergence)
                fine = simulate(fuzzy, ref, T, dt=dt / 8, control_rate=rate, record_every=8)
                coarse = simulate(fuzzy, ref, T, dt=dt, control_rate=rate)
                step += f", {np.abs(coarse.q - fine.q).max():.0e} rad from dt/8"
            rows.append(
                (
                    f"fuzzy law, {label}, {T:g} s at {step}",
                    f"{wall / T * 1e3:.2f} ms per simulated s",
                    f"{T / wall:,.0f}x real time ({wall / cgpd:.1f}x CGPD's cost at 0.25 ms)",
                )
            )
    if FUZZY_DATA.exists():
        before = np.load(FUZZY_DATA)
        worst = 0.0
        for approximator in ("joint", "coupled"):
            for rate, tag in ((None, "cont"), (1000.0, "sampled")):
                r = simulate(
                    AdaptiveFuzzy(approximator=approximator, feedforward=approximator == "coupled"),
                    ref,
                    2.0,
                    control_rate=rate,
                    record_every=20,
                )
                worst = max(worst, float(np.abs(r.q - before[f"sim_{approximator}_{tag}_q"]).max()))
        checks.append(("fast fuzzy law vs the direct law of c6186a7, 2 s x 4 cases", f"max |dq| = {worst:.2e} rad"))
