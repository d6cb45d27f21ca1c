"""Regenerate the figures and print the measured tables of docs/science.md.

    .venv/bin/python docs/science_figures.py            # writes docs/figures/stiction_cgpd.png, prints markdown

Every number comes from the project's own code (core.*); nothing here models anything. The
population figure comes from `rehab population --n 1000 --exercise hip-rom --seed 0`.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from app.cli import figures
from core.control import CGPD
from core.exercises import exercise
from core.margins import loop_margins
from core.params import FrictionParams, LuGre, MotorParams
from core.plant import Encoder, Plant
from core.scenarios import SCENARIOS, scenario
from core.simulate import simulate
from core.trajectory import Sine, Step

FIG = Path(__file__).resolve().parent / "figures"


def power_balance() -> None:
    from core import kernels
    from core.control import IDPD

    ref = Sine(amplitude=[0.6, 0.5, 0.4], omega=[2.0, 2.5, 3.0])
    print("\n## power balance u i - (Km i w + R i^2 + L i di/dt), 3 s at 1 kHz, max over the run\n")
    for label, motor in (("Km = Ke (default)", MotorParams()), ("Table 1 pair", MotorParams.paper_table1())):
        plant = Plant(motor=motor, friction=FrictionParams(), encoder=Encoder())
        r = simulate(IDPD(model=plant.rigid_body), ref, 3.0, plant=plant, control_rate=1000)
        didt = np.empty_like(r.current)
        for k in range(r.t.size):
            dx, aux = np.zeros(9), np.zeros(6)
            kernels.plant_derivative(
                plant.pack(),
                *plant.flags(),
                np.concatenate([r.q[k], r.qd[k], r.current[k]]),
                np.ascontiguousarray(r.tau[k]),
                np.zeros(3),
                dx,
                aux,
            )
            didt[k] = dx[6:9]
        pin = r.voltage * r.current
        res = pin - (motor.Km * r.current * motor.Kg * r.qd + motor.Rm * r.current**2 + motor.Lm * r.current * didt)
        print(
            f"| {label} | {np.abs(res).max():.3g} W | {np.abs(res).max() / np.abs(pin).max():.3g} of the peak "
            f"{np.abs(pin).max():.1f} W |"
        )


def stiction() -> None:
    step = Step([0.3, -0.3, 0.3])
    smooth = Plant(friction=FrictionParams())
    lugre = Plant(friction=FrictionParams(), stiction=LuGre())
    runs = {
        "no friction": simulate(CGPD(), step, 4.0),
        "LuGre stiction (Table 1 Fs, Fc, b)": simulate(CGPD(), step, 4.0, plant=lugre),
    }
    from core.stability import UnstableConfiguration

    kp, off = [], []
    for k in (50.0, 100.0, 200.0, 450.0, 900.0, 1800.0):
        try:
            r = simulate(CGPD(Kp=k, Kd=50.0), step, 6.0, plant=lugre)
        except UnstableConfiguration as exc:
            print(f"Kp = {k:g}: {exc}")
            continue
        if r.trip is not None:
            print(f"Kp = {k:g}: diverged at t = {r.trip.t:g} s (the transient leaves LuGre's RK4 range)")
            continue
        off.append(abs(r.error[-1, 0]))
        kp.append(k)
    kp, off = np.array(kp), np.array(off)
    figures.stiction_offset(runs, kp, {"LuGre (hip)": off}, 0.9, 0.8, FIG / "stiction_cgpd.png")
    print("\n## stiction: CGPD steady hip offset [mrad] vs Kp (Fs/Kp beside)\n")
    for k, o in zip(kp, off):
        print(f"| {k:g} | {1e3 * o:.3f} | {1e3 * 0.9 / k:.3f} |")
    r = simulate(CGPD(), step, 4.0, plant=smooth, check=False)
    print(f"smoothed friction (no stiction), paper CGPD: final hip error {r.error[-1, 0]:.2e} rad")


def margins() -> None:
    print("\n## margins: controller | scenario | joint | GM dB | PM deg | Ms | closed loop\n")
    ex = exercise("step")
    for sc_name in SCENARIOS:
        sc = scenario(sc_name)
        for name in ("cgpd", "idpd", "fuzzy"):
            m = loop_margins(
                sc.controller(name), sc.plant, dt=sc.dt, control_rate=sc.control_rate, reference=ex.reference
            )
            cells = [
                f"{j.gm_db:.1f} / {j.pm:.0f}° / {j.ms:.2f}" + ("" if j.stable else " (unstable)") for j in m.joints
            ]
            print(f"| {name} | {sc_name} | " + " | ".join(cells) + " |")


def tuning() -> None:
    from core.tuning import START, held_out, tune_fuzzy

    print("\n## fuzzy tuning on gait/patient: best 5 of the grid (joint)\n")
    tu = tune_fuzzy("joint")
    ok = sorted([c for c in tu.candidates if c.stable], key=lambda c: c.cost)
    for c in ok[:5]:
        print(f"| {c.gains['Lambda']:g} | {c.gains['K_D']} | {c.gains['gamma']} | {np.degrees(c.cost):.3f} |")
    print(f"refused: {sum(not c.stable for c in tu.candidates)} of {len(tu.candidates)}")
    print("\n## held out: RMS error after the first third [deg]\n")
    V = {
        "hand-chosen": dict(START),
        "tuned, joint": {},
        "tuned, coupled": {"approximator": "coupled"},
        "tuned, joint, Γ = 0": {"gamma": 0.0},
    }
    h = held_out(V)
    for case, row in h.cost.items():
        cells = [("refused" if h.refused[case][k] else f"{np.degrees(v):.3f}") for k, v in row.items()]
        print(f"| {case[0]} ({case[1]}) | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    import sys

    warnings.simplefilter("ignore")
    parts = {"power": power_balance, "stiction": stiction, "margins": margins, "tuning": tuning}
    for name in sys.argv[1:] or parts:
        parts[name]()
