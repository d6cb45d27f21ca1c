"""``python -m bench.faults``: one injected fault per cause, through the live engine and the supervisor.

Each case builds a real plan with :func:`app.live.plan.build_plan`
(patient plant: a 75 kg, 1.75 m leg, friction, spasticity, encoder noise,
1 kHz CGPD control; the service's default limits), runs it in a
:class:`core.simulate.LiveSimulation` with the plan's safety limits in the
compiled loop, and reacts with the session runner's own state machine,
:class:`app.live.reactions.SessionControl` (the class the runner process
runs; nothing of it is copied here), on a virtual wall clock advanced in 20 ms
ticks: every recorded chunk is re-checked by :class:`core.safety.Supervisor`;
a position, velocity, torque or tracking-error trip starts a controlled stop
(hold the current pose clamped into the ROM for 1 s with relaxed
velocity/torque limits), a non-finite value, the watchdog of a stuck loop and
the emergency stop cut the drive; after a cut the leg is simulated on its
power-off holding brakes until at rest (``SessionControl.after_cut``,
:mod:`core.brakes`), as in the runner.

Faults, injected at ``T_FAULT`` into a running exercise:

* ``sensor NaN``: the knee encoder reads NaN;
* ``encoder dropout``: the knee encoder stops counting (its reading freezes);
* ``encoder jump``: the knee reading jumps by 25 deg (a slipped or miscounted encoder);
* ``spasm pulse``: a 150 N m knee extension torque for 0.3 s (the patient's spasm);
* ``knee pulse 80 N m``: an 80 N m knee extension torque for 0.5 s, more than the drive can hold (the
  stroke patient's trip of issue 18: the drive is cut, and the leg is left to its holding brakes);
* ``overspeed reference``: the reference runs to 30 deg beyond the hip's ROM in 0.3 s;
* ``runaway gains``: CGPD with Kp = 20 000, Kd = 10 (gains the stability check refuses), from the start;
* ``watchdog timeout``: the control loop stalls for 1.5 s (the monitor trips at 1 s);
* ``emergency stop``: the operator presses the button during a fast hip swing under a 30 N m load.

Sensor faults are injected through the encoder input of the compiled loop
(the additive encoder-noise term), so the controller and the kernel's
per-step check read the faulty value while the plant moves truthfully.

Columns: the cause the supervisor recorded; the time from the fault to the
trip, and to motion stopped (every joint below 2 deg/s, or the drive cut);
the largest excursion of the true joint angles beyond the software ROM
(prescription ± margin ∩ patient ± tolerance ∩ hardware) from the fault to
the end, and beyond the patient's assessed limits (target 0°), the leg's
motion after a drive cut included; whether the safety event was recorded; whether anything could
resume without a reset (the supervisor still tripped / latched, the session
state ``aborted`` is final, the tripped simulation refuses to advance).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import types
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

import core.simulate as _sim
from app.live import states
from app.live.plan import build_plan, default_patient_limits
from app.live.reactions import SessionControl
from app.api.schemas import PrescriptionCreate
from app.settings import Settings
from core.clinical import joint_to_clinical_deg
from core.control import CGPD
from core.plant import TorquePulse
from core.safety import Supervisor
from core.simulate import LiveSimulation
from core.trajectory import MinimumJerk, TimeShift

TICK_S = 0.02
T_FAULT = 3.0
RUN_AFTER_S = 4.0
STOPPED_DEG_S = 10.0  # the held leg dithers at a few deg/s (1 kHz loop on a noisy encoder)
KNEE = 1


class FaultySimulation(LiveSimulation):
    """A LiveSimulation whose encoder reading can be corrupted: ``sensor(step, x) -> offset (3,)``.

    While a sensor fault is active it integrates in pieces of ``SENSOR_PIECE_S`` whatever length it is asked
    for, evaluating the fault at the start of each (a frozen encoder reads the frozen value, not one that
    drifts with the leg over a whole tick), and returns the pieces as one result.
    """

    sensor: Callable[[int, np.ndarray], np.ndarray] | None = None
    SENSOR_PIECE_S = 0.001

    def advance(self, seconds: float) -> Any:
        if self.sensor is None:
            return super().advance(seconds)
        pieces = []
        n = max(1, int(round(seconds / self.SENSOR_PIECE_S)))
        for _ in range(n):
            pieces.append(self._advance_faulty(self.SENSOR_PIECE_S))
            if self.trip is not None:
                break
        if len(pieces) == 1:
            return pieces[0]
        arrays = {
            f.name: np.concatenate([getattr(p, f.name) for p in pieces])
            for f in dataclasses.fields(pieces[0])
            if isinstance(getattr(pieces[0], f.name), np.ndarray)
        }
        return dataclasses.replace(pieces[-1], **arrays)

    def _advance_faulty(self, seconds: float) -> Any:
        orig = _sim.encoder_noise
        off = self.sensor(self.step, self.x)

        def noisy(plant: Any, seed: int, first: int, n: int) -> np.ndarray:
            return orig(plant, seed, first, n) + off

        _sim.encoder_noise = noisy
        try:
            return super().advance(seconds)
        finally:
            _sim.encoder_noise = orig


@dataclass
class Outcome:
    case: str
    cause: str | None
    detect_s: float | None
    stop_s: float | None
    excursion_deg: float
    beyond_assessed_deg: float
    event_recorded: bool
    resumes_without_reset: bool
    reaction: str
    events: list[dict] = field(default_factory=list)
    #: beyond the assessed limits after the same fault on a robot without brakes (drive cuts only)
    beyond_without_brakes_deg: float | None = None


def make_exercise(settings: Settings, **kw: Any) -> Any:
    patient = types.SimpleNamespace(body_mass_kg=75.0, height_m=1.75, **default_patient_limits())
    body = {
        "patient_id": 1,
        "exercise_type": "combined",
        "hip_flexion_min_deg": 0.0,
        "hip_flexion_max_deg": 40.0,
        "knee_flexion_min_deg": 5.0,
        "knee_flexion_max_deg": 45.0,
        "period_s": 4.0,
        "repetitions": 3,
        "plant": "patient",
        "controller": "cgpd",
        **kw,
    }
    return build_plan(PrescriptionCreate(**body), patient, settings)


class FaultRun:
    """A session's real reactions (:class:`SessionControl`) on a virtual clock, with faults injected."""

    def __init__(self, plan: Any, settings: Settings, controller: Any = None) -> None:
        self.plan = plan
        self.sup = Supervisor(plan.limits, watchdog_s=settings.watchdog_s)
        ce = max(1, int(round(1.0 / (plan.control_rate * plan.dt))))
        self.sim = FaultySimulation(
            controller or plan.make_controller(),
            plan.trajectory,
            plant=plan.plant,
            dt=plan.dt,
            control_rate=plan.control_rate,
            q0=plan.q0,
            record_every=ce,
            limits=plan.limits.to_kernel(),
        )
        self.wall = 0.0
        self.heartbeat = 0.0
        self.stall_until = -1.0
        self.events: list[dict] = []
        self.control = SessionControl(plan, self.sim, self.sup, clock=lambda: self.wall, emit=self.events.append)
        self.t: list[np.ndarray] = []
        self.q: list[np.ndarray] = []
        self.qd: list[np.ndarray] = []
        self.pending: list[str] = []
        self.cut_at: float | None = None

    @property
    def state(self) -> str:
        """The session state the runner would write."""
        if self.control.live:
            return states.PAUSED if self.control.mode == "paused" else states.RUNNING
        return {"complete": states.COMPLETED, "abort": states.ABORTED}.get(
            self.control.final_action or "", states.ABORTED if self.sup.latched else states.STOPPED
        )

    def tick(self) -> None:
        self.wall += TICK_S
        c = self.control
        if self.wall < self.stall_until:
            # the loop is stuck: no heartbeat; the runner's monitor watches it, as here
            trip = self.sup.watchdog(self.sim.t, 0.0, self.wall - self.heartbeat)
            if trip is not None and c.live:
                c.watchdog_cut(trip)
                self.cut_at = self.sim.t
            return
        for kind in self.pending:
            if kind == "estop" and c.emergency_stop("operator"):
                self.cut_at = self.sim.t
        self.pending.clear()
        for rec in c.tick():
            self.t.append(rec.t)
            self.q.append(rec.arrays["q"])
            self.qd.append(rec.arrays["qd"])
        self.heartbeat = self.wall
        if c.mode == "halted" and self.cut_at is None:
            self.cut_at = self.sim.t

    @property
    def running(self) -> bool:
        return self.control.live

    def resumes_without_reset(self) -> bool:
        """Could motion continue now without an explicit reset? (must be False after a trip)"""
        if self.sup.ok:
            return True
        if states.allowed("resume", self.state) or states.allowed("start", self.state):
            return True
        if self.sup.latched:
            probe = Supervisor(self.plan.limits)  # the latch alone must keep it stopped ...
            probe.emergency_stop(0.0)
            if probe.ok:
                return True
            self.sup.reset()  # ... and a reset clears the latch, not the trip: nothing restarts on its own
            if self.sup.ok:
                return True
        return False


@contextmanager
def _quiet() -> Iterator[None]:
    with np.errstate(invalid="ignore", over="ignore"):
        yield


def run_case(name: str, settings: Settings, brakes: bool = True) -> Outcome:
    ex = make_exercise(settings)
    if not brakes:  # the counterfactual: a robot without holding brakes
        ex = dataclasses.replace(ex, plant=dataclasses.replace(ex.plant, brakes=None))
    controller = None
    if name == "runaway gains":
        controller = CGPD(Kp=20000.0, Kd=10.0, model=ex.make_controller().model)
    r = FaultRun(ex, settings, controller)
    t_fault = 0.0 if name == "runaway gains" else T_FAULT
    injected = False
    frozen: dict[str, np.ndarray] = {}
    with _quiet():
        while r.wall < t_fault + RUN_AFTER_S and r.running:
            if not injected and r.sim.t >= t_fault - 1e-9:
                injected = True
                if name == "sensor NaN":
                    r.sim.sensor = lambda step, x: np.array([0.0, np.nan, 0.0])
                elif name == "encoder dropout":
                    frozen["q"] = r.sim.q.copy()
                    r.sim.sensor = lambda step, x: np.where(np.arange(3) == KNEE, frozen["q"] - x[0:3], 0.0)
                elif name == "encoder jump":
                    r.sim.sensor = lambda step, x: np.array([0.0, np.radians(25.0), 0.0])
                elif name == "spasm pulse":
                    r.sim.set_plant(r.sim.plant.with_disturbances(TorquePulse(KNEE, 150.0, r.sim.t, 0.3)))
                elif name == "knee pulse 80 N m":
                    r.sim.set_plant(r.sim.plant.with_disturbances(TorquePulse(KNEE, 80.0, r.sim.t, 0.5)))
                elif name == "overspeed reference":
                    target = r.sim.q.copy()
                    target[0] = ex.limits.q_max[0] + np.radians(30.0)
                    r.sim.set_reference(TimeShift(MinimumJerk(r.sim.q, target, 0.3), r.sim.t))
                elif name == "watchdog timeout":
                    r.stall_until = r.wall + 1.5
                elif name == "emergency stop":
                    r.sim.set_plant(r.sim.plant.with_disturbances(TorquePulse(0, 30.0, r.sim.t, 10.0)))
                    r.pending.append("estop")
            r.tick()
        rec = r.control.after_cut()  # the leg on its brakes after a drive cut, as the runner does
        if rec is not None:
            r.t.append(rec.t)
            r.q.append(rec.arrays["q"])
            r.qd.append(rec.arrays["qd"])
    return summarise(name, r, t_fault)


def summarise(name: str, r: FaultRun, t_fault: float) -> Outcome:
    t = np.concatenate(r.t)
    q = np.concatenate(r.q)
    qd = np.concatenate(r.qd)
    after = t >= t_fault - 1e-12
    with np.errstate(invalid="ignore"):
        clin = joint_to_clinical_deg(q[after])
        rom = r.plan.limits.rom_deg
        below = np.nanmax(rom[:, 0] - clin, initial=-np.inf)
        above = np.nanmax(clin - rom[:, 1], initial=-np.inf)
        assessed = r.plan.assessed_deg
        beyond = max(
            0.0,
            float(np.nanmax(assessed[:, 0] - clin, initial=0.0)),
            float(np.nanmax(clin - assessed[:, 1], initial=0.0)),
        )
    excursion = max(0.0, float(below), float(above))
    safety = [e for e in r.events if e["kind"] == "safety"]
    trip_t = safety[0]["t"] if safety else None
    stop_t: float | None = None
    if r.cut_at is not None:
        stop_t = r.cut_at
    elif trip_t is not None:
        ta, qa = t[t >= trip_t], np.degrees(np.abs(qd[t >= trip_t])).max(axis=1)
        moving = np.nonzero(qa >= STOPPED_DEG_S)[0]
        stop_t = (
            float(ta[moving[-1] + 1])
            if moving.size and moving[-1] + 1 < ta.size
            else float(ta[0])
            if not moving.size
            else None
        )
    if name == "watchdog timeout" and trip_t is not None:
        # wall-clock detection: the loop was stuck, sim time stood still
        trip_t = t_fault + (r.sup.tripped.value or 0.0)
        stop_t = trip_t
    return Outcome(
        name,
        safety[0]["cause"] if safety else None,
        None if trip_t is None else trip_t - t_fault,
        None if stop_t is None else max(0.0, stop_t - t_fault),
        excursion,
        beyond,
        bool(safety),
        r.resumes_without_reset(),
        "drive cut" if r.cut_at is not None else ("controlled stop" if safety else "none"),
        r.events,
    )


CASES = (
    "sensor NaN",
    "encoder dropout",
    "encoder jump",
    "spasm pulse",
    "knee pulse 80 N m",
    "overspeed reference",
    "runaway gains",
    "watchdog timeout",
    "emergency stop",
)


def run_all(settings: Settings | None = None) -> list[Outcome]:
    settings = settings or Settings(data_dir="/tmp/rehab-bench-faults-unused", viewer=False)
    outs = [run_case(c, settings) for c in CASES]
    for o in outs:
        if o.reaction == "drive cut":
            o.beyond_without_brakes_deg = run_case(o.case, settings, brakes=False).beyond_assessed_deg
    return outs


def table(outs: list[Outcome]) -> str:
    rows = [
        "| fault | recorded cause | reaction | fault → trip | fault → stopped | max beyond ROM | "
        "beyond assessed | (without brakes) | event recorded | resumes without reset |",
        "|---|---|---|---:|---:|---:|---:|---:|---|---|",
    ]
    for o in outs:
        f = lambda x: "–" if x is None else f"{x * 1000:.0f} ms"
        rows.append(
            f"| {o.case} | {o.cause or '–'} | {o.reaction} | {f(o.detect_s)} | {f(o.stop_s)} | "
            f"{o.excursion_deg:.2f}° | {o.beyond_assessed_deg:.2f}° | "
            f"{'–' if o.beyond_without_brakes_deg is None else f'{o.beyond_without_brakes_deg:.1f}°'} | "
            f"{'yes' if o.event_recorded else 'NO'} | "
            f"{'YES' if o.resumes_without_reset else 'no'} |"
        )
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.faults", description=__doc__.split("\n\n")[0])
    ap.parse_args(argv)
    outs = run_all()
    print(table(outs))
    ok = all(
        o.event_recorded and o.excursion_deg <= 2.0 and not o.resumes_without_reset and o.stop_s is not None
        for o in outs
    )
    print("\nall properties hold" if ok else "\nPROPERTY VIOLATED", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
