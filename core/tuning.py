"""Tuning a controller's defaults on one exercise, so that they can be reported on others.

A default chosen on the exercise it is then reported on flatters it (the fuzzy
controller's defaults had been chosen on the paper's hip sine, Table 2's fuzzy
exercise). :func:`tune_fuzzy` searches a small grid of scale factors on the
adaptive fuzzy controller's Λ, K_D and Γ on **one** exercise and scenario, keeps
only points the stability check accepts, and picks the lowest tracking cost;
everything else (the paper's step and sine, the other clinical exercises) is
held out. The procedure, not a number, is what is fixed here: the defaults in
:mod:`core.control.fuzzy` are its result, and a test re-runs it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import product
from typing import Sequence

import numpy as np

from core.comparison import diverged
from core.control.fuzzy import FuzzyGains
from core.exercises import exercise
from core.scenarios import scenario
from core.simulate import SimulationResult, simulate_batch
from core.stability import check_stability

#: Scale factors tried on each of Λ, K_D and Γ around the hand-chosen starting point.
FACTORS = (0.5, 1.0, 2.0)
#: The hand-chosen starting point (the defaults before issue 16).
START: FuzzyGains = {"Lambda": 8.0, "K_D": (20.0, 10.0, 2.0), "gamma": (2000.0, 1000.0, 40.0)}
#: Where the fuzzy defaults are tuned: the clinical gait pattern moves all three joints, on the
#: patient scenario (a 75 kg / 1.75 m leg, friction, spasticity, 1 kHz sampled control).
TUNING_EXERCISE = "gait"
TUNING_SCENARIO = "patient"


def tracking_cost(result: SimulationResult, t_from: float) -> float:
    """RMS tracking error over all three joints from ``t_from`` on [rad] (after the learning transient)."""
    e = result.error[result.t >= t_from]
    return float(np.sqrt(np.mean(e**2)))


@dataclass
class Candidate:
    """One grid point: its gains, the stability verdict and the tracking cost (NaN if not run)."""

    gains: dict
    stable: bool
    growth_rate: float
    cost: float = float("nan")


@dataclass
class Tuning:
    """The grid, its best accepted point, and where it was tuned."""

    exercise: str
    scenario: str
    approximator: str
    candidates: list[Candidate] = field(default_factory=list)

    @property
    def best(self) -> Candidate:
        ok = [c for c in self.candidates if c.stable and np.isfinite(c.cost)]
        if not ok:
            raise ValueError("no grid point was accepted by the stability check")
        return min(ok, key=lambda c: c.cost)


def _scaled(value, factor: float):
    return float(value) * factor if np.ndim(value) == 0 else [float(v) * factor for v in value]


def tune_fuzzy(
    approximator: str = "joint",
    *,
    exercise_name: str = TUNING_EXERCISE,
    scenario_name: str = TUNING_SCENARIO,
    factors: Sequence[float] = FACTORS,
    start: FuzzyGains | None = None,
    record_every: int = 20,
) -> Tuning:
    """Grid search of Λ, K_D, Γ scale factors for :class:`~core.control.AdaptiveFuzzy` on one exercise.

    The cost is :func:`tracking_cost` after the first third of the run; every candidate is first
    checked by :func:`core.stability.check_stability` (refused points are kept, with no cost), the
    accepted ones run as one :func:`core.simulate.simulate_batch`.
    """
    ex, sc = exercise(exercise_name), scenario(scenario_name)
    start = start or START
    out = Tuning(exercise_name, scenario_name, approximator)
    run = []
    for fl, fk, fg in product(factors, repeat=3):
        gains = {
            "Lambda": _scaled(start["Lambda"], fl),
            "K_D": _scaled(start["K_D"], fk),
            "gamma": _scaled(start["gamma"], fg),
            "approximator": approximator,
        }
        ctrl = sc.controller("fuzzy", gains)
        rep = check_stability(ctrl, sc.plant, dt=sc.dt, control_rate=sc.control_rate, reference=ex.reference)
        cand = Candidate(gains, rep.stable, rep.growth_rate)
        out.candidates.append(cand)
        if rep.stable:
            run.append((cand, ctrl))
    if run:
        batch = simulate_batch(
            [c for _, c in run],
            ex.reference,
            ex.duration,
            plants=sc.plant,
            dt=sc.dt,
            control_rate=sc.control_rate,
            q0=ex.q0,
            record_every=record_every,
        )
        for (cand, _), res in zip(run, batch.results):
            cand.cost = float("nan") if diverged(res) else tracking_cost(res, ex.duration / 3)
    return out


#: The exercises a tuning is reported on besides its own (the paper's step and sine, the clinical ones),
#: each on the scenario it is used with: the paper's on the ideal plant, the clinical ones on the patient.
HELD_OUT = (
    ("step", "ideal"),
    ("sine", "ideal"),
    ("hip-rom", "patient"),
    ("knee-rom", "patient"),
    ("ankle-rom", "patient"),
    ("gait", "patient"),
)


@dataclass
class HeldOut:
    """Tracking cost of each fuzzy variant on each (exercise, scenario): NaN where refused or diverged."""

    variants: dict[str, dict]
    cost: dict[tuple[str, str], dict[str, float]]
    refused: dict[tuple[str, str], dict[str, bool]]


def held_out(variants: dict[str, dict], cases: Sequence[tuple[str, str]] = HELD_OUT, record_every: int = 8) -> HeldOut:
    """:func:`tracking_cost` (after the first third of each run) of the fuzzy controller with each of
    ``variants`` ({label: gains}) on each (exercise, scenario) of ``cases``; each is checked first."""
    cost: dict = {}
    refused: dict = {}
    for ex_name, sc_name in cases:
        ex, sc = exercise(ex_name), scenario(sc_name)
        cost[(ex_name, sc_name)], refused[(ex_name, sc_name)] = {}, {}
        for label, gains in variants.items():
            ctrl = sc.controller("fuzzy", gains)
            ok = check_stability(ctrl, sc.plant, dt=sc.dt, control_rate=sc.control_rate, reference=ex.reference).stable
            refused[(ex_name, sc_name)][label] = not ok
            c = float("nan")
            if ok:
                res = simulate_batch(
                    [ctrl],
                    ex.reference,
                    ex.duration,
                    plants=sc.plant,
                    dt=sc.dt,
                    control_rate=sc.control_rate,
                    q0=ex.q0,
                    record_every=record_every,
                ).results[0]
                c = float("nan") if diverged(res) else tracking_cost(res, ex.duration / 3)
            cost[(ex_name, sc_name)][label] = c
    return HeldOut(dict(variants), cost, refused)
