"""CGPD vs IDPD vs adaptive fuzzy on one exercise and scenario, and gain sweeps.

Every controller of a comparison sees the same plant, reference, initial
state, disturbances and encoder noise (same seed); each is first checked by
:func:`core.stability.check_stability`, and a rejected one is reported, not run.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from typing import TYPE_CHECKING

from core.control import CONTROLLERS
from core.exercises import Exercise
from core.metrics import Metrics, evaluate
from core.scenarios import Scenario
from core.plant import Plant
from core.simulate import SimulationResult, simulate, simulate_batch
from core.stability import StabilityReport, check_stability
from core.trajectory import Trajectory

if TYPE_CHECKING:
    from core.cluster import DaskRunner, LocalRunner, Progress
    from core.margins import LoopMargins

#: The controllers a comparison runs, in the order it reports them (core.control.CONTROLLERS).
CONTROLLER_NAMES = tuple(CONTROLLERS)
#: A run whose tracking error ever exceeds this [rad] has left any physical
#: meaning (a full turn): it is counted as diverged even before it overflows.
DIVERGENCE_ERROR = 2 * np.pi
#: ... or whose joint speed exceeds this [rad/s]: no human joint moves faster than
#: about 20 rad/s, so a faster run is a numerical or sampling limit cycle (these
#: can stay bounded in angle, e.g. an ankle chattering at 1 000 rad/s).
DIVERGENCE_SPEED = 50.0


def diverged(result: SimulationResult) -> bool:
    """True if the run overflowed, or its error or speed left physical meaning
    (:data:`DIVERGENCE_ERROR`, :data:`DIVERGENCE_SPEED`)."""
    if result.trip is not None and result.trip.cause == "non_finite":
        return True
    e, qd = result.error, result.qd
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(qd))):
        return True
    return bool(np.abs(e).max() > DIVERGENCE_ERROR or np.abs(qd).max() > DIVERGENCE_SPEED)


@dataclass
class Entry:
    """One controller's run in a comparison."""

    name: str
    stability: StabilityReport
    result: SimulationResult | None = None
    metrics: Metrics | None = None
    margins: LoopMargins | None = None  #: per-joint GM, PM, Ms (when asked for)

    @property
    def diverged(self) -> bool:
        return self.result is None or diverged(self.result)


@dataclass
class Comparison:
    """Entries per controller name, with the exercise and scenario they ran on."""

    exercise: Exercise
    scenario: Scenario
    duration: float
    entries: dict[str, Entry] = field(default_factory=dict)


def compare(
    exercise: Exercise,
    scenario: Scenario,
    *,
    duration: float | None = None,
    gains: dict | None = None,
    controllers: tuple[str, ...] = CONTROLLER_NAMES,
    seed: int = 0,
    record_every: int = 4,
    margins: bool = False,
) -> Comparison:
    """Run each controller on ``exercise`` under ``scenario`` (``gains``: {name: kwargs}); with ``margins``
    also each loop's gain and phase margins and sensitivity peak (:func:`core.margins.loop_margins`)."""
    T = float(duration if duration is not None else exercise.duration)
    if not (np.isfinite(T) and T > 0):
        raise ValueError(f"duration: must be positive, got {duration}")
    out = Comparison(exercise, scenario, T)
    for name in controllers:
        ctrl = scenario.controller(name, (gains or {}).get(name))
        report = check_stability(
            ctrl, scenario.plant, dt=scenario.dt, control_rate=scenario.control_rate, reference=exercise.reference
        )
        entry = Entry(name, report)
        if margins:
            from core.margins import loop_margins  # python-control: only when asked for

            entry.margins = loop_margins(
                ctrl, scenario.plant, dt=scenario.dt, control_rate=scenario.control_rate, reference=exercise.reference
            )
        if report.stable:
            res = simulate(
                ctrl,
                exercise.reference,
                T,
                plant=scenario.plant,
                dt=scenario.dt,
                control_rate=scenario.control_rate,
                q0=exercise.q0,
                seed=seed,
                record_every=record_every,
            )
            entry.result = res
            if not entry.diverged:
                entry.metrics = evaluate(res)
        out.entries[name] = entry
    return out


@dataclass
class Sweep:
    """A Kp x Kd grid of one controller class: metric arrays of shape (len(kp), len(kd), 3)."""

    kp: np.ndarray
    kd: np.ndarray
    ise: np.ndarray
    overshoot: np.ndarray
    settling_time: np.ndarray
    unstable: np.ndarray  #: rejected by the stability check, shape (len(kp), len(kd))
    diverged: np.ndarray  #: non-finite in simulation, shape (len(kp), len(kd))


def sweep_gains(
    controller: str,
    kp: np.ndarray,
    kd: np.ndarray,
    exercise: Exercise,
    scenario: Scenario,
    *,
    duration: float | None = None,
    runner: "LocalRunner | DaskRunner | None" = None,
    progress: "Progress | None" = None,
) -> Sweep:
    """Run the whole Kp x Kd grid and check each cell's stability.

    Locally (``runner=None``) the grid is one batch (numba ``prange`` over all cores); a
    :class:`core.cluster.DaskRunner` cuts it into pieces of whole lane groups run on the cluster's
    workers, with the same engine, so the cells are identical. ``progress(done, total, label)``
    counts simulated cells."""
    from core.cluster import LocalRunner, batch_engine, piece_size, pieces

    if controller not in ("cgpd", "idpd"):
        raise ValueError(f"controller: a Kp x Kd sweep needs 'cgpd' or 'idpd', got {controller!r}")
    kp = np.asarray(kp, dtype=float)
    kd = np.asarray(kd, dtype=float)
    T = float(duration if duration is not None else exercise.duration)
    ctrls, unstable = [], np.zeros((kp.size, kd.size), dtype=bool)
    for i, p in enumerate(kp):
        for k, d in enumerate(kd):
            c = scenario.controller(controller, {"Kp": p, "Kd": d})
            ctrls.append(c)
            unstable[i, k] = not check_stability(
                c,
                scenario.plant,
                dt=scenario.dt,
                control_rate=scenario.control_rate,
                poses=[exercise.q0, exercise.reference(0.0)[0]],
            ).stable
    runner = runner if runner is not None else LocalRunner()
    engine = batch_engine(ctrls[0].kind, len(ctrls))
    size = len(ctrls) if isinstance(runner, LocalRunner) else piece_size(len(ctrls), runner.n_workers)
    parts = pieces(ctrls, size)
    jobs = [
        SweepPiece(
            list(part), exercise.reference, T, scenario.plant, scenario.dt, scenario.control_rate, exercise.q0, engine
        )
        for part in parts
    ]
    cells = [cell for out in runner.map(sweep_piece, jobs, progress, "sweep", [len(p) for p in parts]) for cell in out]
    shape = (kp.size, kd.size, 3)
    ise, over, settle = np.full(shape, np.nan), np.full(shape, np.nan), np.full(shape, np.nan)
    bad = np.zeros((kp.size, kd.size), dtype=bool)
    for n, cell in enumerate(cells):
        i, k = divmod(n, kd.size)
        if cell is None:
            bad[i, k] = True
            continue
        ise[i, k], over[i, k], settle[i, k] = cell
    return Sweep(kp, kd, ise, over, settle, unstable, bad)


@dataclass
class SweepPiece:
    """Consecutive cells of a sweep, run as one batch by :func:`sweep_piece` (here or on a worker)."""

    controllers: list
    reference: Trajectory
    duration: float
    plant: Plant
    dt: float
    control_rate: float | None
    q0: np.ndarray
    engine: str


def sweep_piece(job: SweepPiece) -> list[tuple[np.ndarray, np.ndarray, np.ndarray] | None]:
    """Per cell of ``job``: (ISE, overshoot, settling time) per joint, or ``None`` if it diverged."""
    batch = simulate_batch(
        job.controllers,
        job.reference,
        job.duration,
        plants=job.plant,
        dt=job.dt,
        control_rate=job.control_rate,
        q0=job.q0,
        record_every=4,
        engine=job.engine,
    )
    out: list[tuple[np.ndarray, np.ndarray, np.ndarray] | None] = []
    for res in batch.results:
        if diverged(res):
            out.append(None)
            continue
        m = evaluate(res)
        out.append((m.ise, m.overshoot, m.settling_time))
    return out
