"""``make bench``: the therapy modes' laws in their compiled loop (core.hri_kernels), as real-time factors
and as ratios against CGPD timed in the same run on the same plant, step and control rate (issue 13, item 9).

Each law runs 10 s (2 s with ``--quick``) of hip flexion cycles on the ``patient`` scenario (encoder,
spasticity, 1 kHz control, dt 0.25 ms) with a simulated patient at 80 % strength (0 % for active assist);
the coupled stability check is left out of the timing (``check=False``): it runs once per prescription,
not per step. CGPD runs the same plant and reference without a patient: what the passive mode costs.
"""

from __future__ import annotations

from typing import Callable

Rows = list[tuple[str, str, str]]


def therapy_modes(quick: bool, rows: Rows, best_of: Callable[[Callable[[], object], int], float]) -> None:
    """Append one row per mode law: µs per step, real-time factor, and the ratio to CGPD's."""
    from core.active_patient import ActivePatient
    from core.clinical import clinical_deg_to_joint
    from core.interaction import mode_controller, simulate_interaction
    from core.scenarios import scenario
    from core.simulate import simulate
    from core.trajectory import RomCycle

    sc = scenario("patient")
    dt, rate = 2.5e-4, sc.control_rate or 1000.0
    duration = 2.0 if quick else 10.0
    repeat = 3 if quick else 5
    neutral = clinical_deg_to_joint([0.0, 0.0, 0.0])
    ref = RomCycle(
        neutral,
        clinical_deg_to_joint([50.0, 0.0, 0.0]),
        4.0,
        cycles=int(duration // 4) + 1,
        hold=0.5,
        start=neutral,
        lead_in=0.0,
    )
    n = int(round(duration / dt))
    cgpd = sc.controller("cgpd")

    def passive() -> object:
        return simulate(cgpd, ref, duration, plant=sc.plant, control_rate=rate, dt=dt)

    passive()
    base = best_of(passive, repeat)
    rows.append(
        (
            f"therapy modes: CGPD (passive mode), patient plant, {duration:g} s at 0.25 ms / {rate:g} Hz",
            f"{base / n * 1e6:.3f} us/step",
            f"{duration / base:,.0f}x real time (the reference below)",
        )
    )
    for mode, strength in (
        ("active_assist", 0.0),
        ("assist_as_needed", 80.0),
        ("resistive", 80.0),
        ("transparent", 80.0),
    ):
        law = mode_controller(mode, sc.plant, repetition=(0.0, 4.0))
        patient = ActivePatient(strength_pct=strength)

        def one() -> object:
            return simulate_interaction(
                law, ref, duration, patient, plant=sc.plant, q0=neutral, dt=dt, control_rate=rate, check=False
            )

        one()
        wall = best_of(one, repeat)
        rows.append(
            (
                f"therapy modes: {mode}, patient {strength:g} %",
                f"{wall / n * 1e6:.3f} us/step",
                f"{duration / wall:,.0f}x real time = {base / wall:.2f}x CGPD's",
            )
        )
