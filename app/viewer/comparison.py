"""The live comparison: three controllers, or three therapy modes, on one reference, in lockstep.

Two kinds (``compare``): ``controllers`` (CGPD, IDPD and the adaptive fuzzy controller moving a passive
leg, :class:`core.simulate.LiveSimulation`) and ``modes`` (active assist, assist as needed and
resistive, :data:`MODE_LANES`, each with the same seeded :class:`core.active_patient.ActivePatient`
of ``strength_pct`` on the patient scenario's leg, :class:`core.interaction.LiveInteraction`). For the
modes the engine also keeps each lane's interaction metrics (participation, patient and robot work,
:class:`core.metrics.InteractionAccumulator`) and the latest interaction and patient torques for the
viewer's joint arcs.

:class:`ComparisonEngine` holds three :class:`core.simulate.LiveSimulation`
instances built from one :func:`core.scenarios.scenario` (same plant, same
nominal model, same step and control rate, same encoder-noise seed) and the
same reference. :meth:`ComparisonEngine.tick` advances all three by the same
simulated time, paced to the wall clock (at most ``MAX_ADVANCE_S`` per call, so
a stalled viewer slows the demo instead of making it jump). A torque pulse is
added to all three plants at the same simulated instant. The engine keeps a
rolling history for the plots and running metrics from the full-rate records
(:class:`core.metrics.StreamingMetrics`, the fold the session summary uses; a non-finite
sample is skipped):

* ISE = ∫ e² dt per joint [rad² s] (the paper's Eq. 19),
* max |e| per joint [deg],
* RMS torque per joint [N m] over the samples.

A controller whose run trips a limit (non-finite state, |q̇| > 30 rad/s or
|e| > 2 rad: a diverging loop) is frozen where it tripped and reported; the
other two carry on.

This module orchestrates ``core``; it contains no physics of its own.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.viewer.plots import RollingHistory
from app.vocabulary import CONTROLLER_COLOURS, CONTROLLER_SHORT, CONTROLLERS, MODE_COLOURS, MODE_LABELS, rgb
from core.active_patient import ActivePatient
from core.interaction import LiveInteraction, mode_controller
from core.metrics import InteractionAccumulator
from core.plant import TorquePulse
from core.scenarios import SCENARIOS, scenario as make_scenario
from core.simulate import Limits, LiveSimulation
from core.exercises import exercise as core_exercise
from core.trajectory import Gait, RomCycle, Trajectory
from core.clinical import clinical_deg_to_joint
from core.metrics import StreamingMetrics
from core.control.fuzzy import TUNED as FUZZY_TUNED

LABELS = CONTROLLER_SHORT
COLORS = {k: rgb(v) for k, v in CONTROLLER_COLOURS.items()}  #: viser takes (r, g, b)
CSS = CONTROLLER_COLOURS
#: The three therapy modes the mode comparison runs side by side (the patient's effort matters in each).
MODE_LANES = ("active_assist", "assist_as_needed", "resistive")
#: What a comparison compares: its lanes, their labels and colours (app.vocabulary).
KINDS = {
    "controllers": (CONTROLLERS, CONTROLLER_SHORT, CONTROLLER_COLOURS),
    "modes": (MODE_LANES, {m: MODE_LABELS[m] for m in MODE_LANES}, {m: MODE_COLOURS[m] for m in MODE_LANES}),
}
#: The scenario of the mode comparison: the one whose plant carries a patient's leg he can move.
MODE_SCENARIO = "patient"
DEFAULT_STRENGTH_PCT = 60.0
MAX_ADVANCE_S = 0.1
DEMO_LIMITS = Limits(qd_max=(30.0, 30.0, 30.0), e_max=(2.0, 2.0, 2.0))

#: Default gains shown in the GUI (the controllers' own defaults; the fuzzy entries scale its
#: tuned per-joint vectors K_D and Γ, core.control.fuzzy.TUNED).
DEFAULT_GAINS: dict[str, dict[str, float]] = {
    "cgpd": {"Kp": 450.0, "Kd": 50.0},
    "idpd": {"Kp": 156.25, "Kd": 25.0},
    "fuzzy": {"Lambda": float(FUZZY_TUNED["Lambda"]), "K_D_scale": 1.0, "gamma_scale": 1.0},
}


@dataclass(frozen=True)
class DemoExercise:
    key: str
    label: str
    trajectory: Trajectory
    q0: tuple[float, float, float]
    #: one repetition [s] (assist as needed adapts its guidance once per repetition; inf: never)
    period: float = float("inf")
    #: the joints it moves (hip, knee, ankle); a therapy mode holds the others (``Impedance.held``)
    moves: tuple[bool, bool, bool] = (True, True, True)

    @property
    def held(self) -> tuple[bool, ...]:
        return tuple(not m for m in self.moves)


def _rom() -> DemoExercise:
    low = clinical_deg_to_joint([10.0, 10.0, 0.0])
    high = clinical_deg_to_joint([50.0, 70.0, 10.0])
    traj = RomCycle(low, high, period=6.0, cycles=1000, hold=0.5)
    return DemoExercise("rom", "ROM cycles: hip 10-50°, knee 10-70°, ankle 0-10° (6 s)", traj, tuple(low), 6.0)


def _gait() -> DemoExercise:
    g = Gait(period=4.0, scale=0.8)
    return DemoExercise("gait", "Gait-like pattern (4 s cycle, 80 % of normative range)", g, tuple(g(0.0)[0]), 4.0)


def _paper(key: str, label: str, period: float = float("inf")) -> DemoExercise:
    """The paper's experiment ``key`` exactly as ``rehab reproduce`` runs it (:mod:`core.exercises`)."""
    ex = core_exercise(key)
    return DemoExercise(key, label, ex.reference, tuple(float(v) for v in ex.q0), period, moves=(True, False, False))


#: The paper's two references come from core; the ROM and gait ones run endlessly for the demo.
EXERCISES: dict[str, DemoExercise] = {
    "sine": _paper("sine", "Hip sine 1 rad at 1 rad/s (paper Figs. 4b, 6b, 9)", 2 * np.pi),
    "step": _paper("step", "Step to q = (1, 0, 0) rad (paper Fig. 4a)"),
    "rom": _rom(),
    "gait": _gait(),
}


def build_controller(sc: Any, name: str, gains: dict[str, float]) -> Any:
    """A controller from the GUI's gain entries (scalars; see :data:`DEFAULT_GAINS`)."""
    if name == "fuzzy":
        g = {
            "Lambda": float(gains["Lambda"]),
            "K_D": tuple(float(gains["K_D_scale"]) * np.array(FUZZY_TUNED["K_D"])),
            "gamma": tuple(float(gains["gamma_scale"]) * np.array(FUZZY_TUNED["gamma"])),
        }
    else:
        g = {"Kp": float(gains["Kp"]), "Kd": float(gains["Kd"])}
    return sc.controller(name, g)


class ComparisonEngine:
    """Three controllers (or three therapy modes), one scenario, one reference, stepped together (see the module
    docstring).

    Threads: :meth:`start` runs a stepping thread (60 Hz, paced to the wall
    clock) that is the only one advancing the simulations; GUI callbacks call
    :meth:`configure`, :meth:`reset`, :meth:`disturb`, :meth:`set_paused`
    (serialised with stepping by ``lock``); views read :meth:`snapshot` and
    :meth:`window`, which never wait for a simulation step (a snapshot is an
    immutable dict replaced after every step). Without :meth:`start`, call
    :meth:`tick` or :meth:`advance` yourself (the tests do).
    """

    #: history columns: q_ref (3) | q per lane (3 x 3) | tau (3 x 3) | error (3 x 3)
    WIDTH = 3 + 27

    def __init__(
        self,
        exercise: str = "sine",
        scenario: str = "ideal",
        *,
        window_s: float = 10.0,
        history_hz: float = 60.0,
        compare: str = "controllers",
        strength_pct: float = DEFAULT_STRENGTH_PCT,
    ) -> None:
        if compare not in KINDS:
            raise ValueError(f"compare: expected one of {sorted(KINDS)}, got {compare!r}")
        self.compare = compare
        self.strength_pct = _strength(strength_pct)
        if compare == "modes":
            scenario = MODE_SCENARIO
        self.lock = threading.RLock()
        self._hist_lock = threading.Lock()
        self.window_s = window_s
        self.history_hz = history_hz
        self.history = RollingHistory(self.WIDTH, capacity=int(window_s * history_hz * 1.5) + 64)
        self.exercise_key = exercise
        self.scenario_key = scenario
        self.gains = {k: dict(v) for k, v in DEFAULT_GAINS.items()}
        self.paused = False
        self.config_version = 0
        self.version = 0
        self.message = ""
        self.log: list[str] = []
        self.active = threading.Event()  # set while someone watches (the thread steps only then)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_wall: float | None = None
        self._debt = 0.0
        self.steps = 0
        with self.lock:
            self._build()

    # ------------------------------------------------------------------ thread
    def start(self) -> "ComparisonEngine":
        """Run the stepping thread (idempotent)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="rehab-comparison", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self.active.set()
        if self._thread is not None:
            self._thread.join(timeout=10)

    def _run(self) -> None:
        period = 1.0 / self.history_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            if not self.active.is_set():
                self._last_wall = None  # suspended: resume where it was, without a jump
                self.active.wait(0.5)
                next_t = time.monotonic()
                continue
            t0 = time.monotonic()
            try:
                self.tick(t0)
            except Exception:  # noqa: BLE001 - keep the demo alive; the error is shown
                import logging

                logging.getLogger("rehab.viewer").exception("comparison step failed")
                self.message = "the simulation step failed; press Reset"
                self.paused = True
                self._publish()
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()

    # ------------------------------------------------------------------ configuration
    @property
    def lanes(self) -> tuple[str, ...]:
        """What runs side by side: controller keys, or mode keys (:data:`KINDS`)."""
        return KINDS[self.compare][0]

    def _mode_sim(self, sc: Any, mode: str, ex: DemoExercise, strength_pct: float) -> LiveInteraction:
        """One lane of the mode comparison: the mode's law for the plant, the seeded patient, the exercise."""
        ctrl = mode_controller(mode, sc.plant, repetition=(0.0, ex.period), held=ex.held)
        return LiveInteraction(
            ctrl,
            ex.trajectory,
            ActivePatient(strength_pct=strength_pct, seed=1),
            plant=sc.plant,
            dt=sc.dt,
            control_rate=sc.control_rate or 1000.0,
            q0=ex.q0,
            seed=1,
            limits=DEMO_LIMITS,
        )

    def _build(self) -> None:
        ex = EXERCISES[self.exercise_key]
        self.exercise = ex
        self.sc = make_scenario(self.scenario_key)
        self.sims: dict[str, Any] = {}
        for name in self.lanes:
            if self.compare == "modes":
                self.sims[name] = self._mode_sim(self.sc, name, ex, self.strength_pct)
                continue
            ctrl = build_controller(self.sc, name, self.gains[name])
            self.sims[name] = LiveSimulation(
                ctrl,
                ex.trajectory,
                plant=self.sc.plant,
                dt=self.sc.dt,
                control_rate=self.sc.control_rate,
                q0=ex.q0,
                seed=1,
                limits=DEMO_LIMITS,
            )
        self.metrics = {name: StreamingMetrics() for name in self.lanes}
        self.iacc = {name: InteractionAccumulator() for name in self.lanes} if self.compare == "modes" else {}
        self.trips: dict[str, Any] = {name: None for name in self.lanes}
        self.t = 0.0
        with self._hist_lock:
            self.history.clear()
        self.log = []
        q0 = np.asarray(ex.q0, dtype=float)
        L = self.lanes
        self.state = {
            "q_ref": q0.copy(),
            "q": {n: q0.copy() for n in L},
            "tau": {n: np.zeros(3) for n in L},
            "error": {n: np.zeros(3) for n in L},
            "interaction": {n: np.zeros(3) for n in L},
            "patient": {n: np.zeros(3) for n in L},
            "guidance": {n: float("nan") for n in L},
        }
        self._record()
        self._last_wall = None
        self.version += 1
        self._publish()

    def configure(
        self,
        *,
        exercise: str | None = None,
        scenario: str | None = None,
        gains: dict[str, dict[str, float]] | None = None,
        compare: str | None = None,
        strength_pct: float | None = None,
    ) -> str:
        """Change what is compared, the exercise, scenario, gains or the patient's strength and restart. Unstable
        gains, and a patient the modes' coupled loop would oscillate with, are refused (``ValueError``)."""
        if exercise is not None and exercise not in EXERCISES:
            raise ValueError(f"exercise: expected one of {sorted(EXERCISES)}, got {exercise!r}")
        if scenario is not None and scenario not in SCENARIOS:
            raise ValueError(f"scenario: expected one of {list(SCENARIOS)}, got {scenario!r}")
        if compare is not None and compare not in KINDS:
            raise ValueError(f"compare: expected one of {sorted(KINDS)}, got {compare!r}")
        kind = compare or self.compare
        strength = self.strength_pct if strength_pct is None else _strength(strength_pct)
        if kind == "modes":
            if scenario is not None and scenario != MODE_SCENARIO:
                raise ValueError(
                    f"scenario: the therapy modes run on the {MODE_SCENARIO!r} scenario (a leg the "
                    f"patient moves), not {scenario!r}"
                )
            scenario = MODE_SCENARIO
            self._check_modes(exercise or self.exercise_key, strength)
        elif compare is not None and compare != self.compare and scenario is None:
            scenario = "ideal"
        new_gains = {k: dict(v) for k, v in self.gains.items()}
        for name, g in (gains or {}).items():
            if name not in new_gains:
                raise ValueError(f"gains: unknown controller {name!r}")
            new_gains[name].update({k: float(v) for k, v in g.items() if k in new_gains[name]})
        ex_key = exercise or self.exercise_key
        sc_key = scenario or self.scenario_key
        changed = {n: g for n, g in new_gains.items() if g != self.gains[n]}
        if changed:
            self._check_gains(changed, ex_key, sc_key)  # outside the lock: stepping goes on meanwhile
        with self.lock:
            self.exercise_key, self.scenario_key, self.gains = ex_key, sc_key, new_gains
            self.compare, self.strength_pct = kind, strength
            who = f"; patient at {strength:g} % strength" if kind == "modes" else ""
            self.message = f"restarted: {EXERCISES[ex_key].label}; scenario {sc_key}{who}"
            self.config_version += 1
            self._build()
            return self.message

    def _check_gains(self, gains: dict[str, dict[str, float]], ex_key: str, sc_key: str) -> None:
        from core.stability import check_stability

        sc = make_scenario(sc_key)
        for name, g in gains.items():
            try:
                ctrl = build_controller(sc, name, g)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{LABELS[name]} gains refused: {exc}") from None
            rep = check_stability(
                ctrl, sc.plant, dt=sc.dt, control_rate=sc.control_rate, reference=EXERCISES[ex_key].trajectory
            )
            if not rep.stable:
                raise ValueError(f"{LABELS[name]} gains refused by the stability check: {rep.message}")

    def _check_modes(self, ex_key: str, strength_pct: float) -> None:
        """The coupled robot-patient check of every mode lane
        (:func:`core.coupled_stability.refuse_coupled_unstable`)."""
        from core.coupled_stability import refuse_coupled_unstable

        sc = make_scenario(MODE_SCENARIO)
        ex = EXERCISES[ex_key]
        for mode in MODE_LANES:
            ctrl = mode_controller(mode, sc.plant, repetition=(0.0, ex.period), held=ex.held)
            try:
                refuse_coupled_unstable(
                    ctrl,
                    sc.plant,
                    ActivePatient(strength_pct=strength_pct, seed=1),
                    control_rate=sc.control_rate or 1000.0,
                    q0=ex.q0,
                    reference=ex.trajectory,
                )
            except ValueError as exc:
                raise ValueError(f"{MODE_LABELS[mode]} refused by the coupled stability check: {exc}") from None

    def refuse(self, message: str) -> None:
        """Show a refused change (the configuration stays as it was)."""
        with self.lock:
            self.message = f"⚠ {message}"
            self.config_version += 1
            self._publish()

    def reset(self) -> None:
        """Start the current configuration again from t = 0."""
        with self.lock:
            self.message = "reset"
            self.config_version += 1
            self._build()

    def set_paused(self, paused: bool) -> None:
        with self.lock:
            self.paused = bool(paused)
            self._last_wall = None
            self.config_version += 1
            self._publish()

    def disturb(self, joint: int, magnitude: float, duration: float = 0.2) -> str:
        """A torque pulse on ``joint`` applied to all three plants at the same simulated instant."""
        if joint not in (0, 1, 2):
            raise ValueError(f"joint: expected 0, 1 or 2, got {joint}")
        if not (np.isfinite(magnitude) and abs(magnitude) <= 200.0):
            raise ValueError("magnitude: must be finite and at most 200 N m")
        if not (np.isfinite(duration) and 0 < duration <= 5.0):
            raise ValueError("duration: must be in (0, 5] s")
        with self.lock:
            for sim in self.sims.values():
                sim.set_plant(
                    sim.plant.with_disturbances(TorquePulse(joint, float(magnitude), self.t, float(duration)))
                )
            msg = f"t = {self.t:.2f} s: {magnitude:g} N m on the {('hip', 'knee', 'ankle')[joint]} for {duration:g} s"
            self.log.append(msg)
            self.message = "torque pulse " + msg
            self.config_version += 1
            self._publish()
            return self.message

    # ------------------------------------------------------------------ stepping
    def tick(self, now: float | None = None) -> bool:
        """Advance to the wall clock (lockstep); returns whether anything moved.

        Wall time not yet simulated (less than a control period) is carried to
        the next tick, so the demo keeps real time exactly; after a stall longer
        than ``MAX_ADVANCE_S`` the backlog is dropped (the demo slows, never jumps).
        """
        now = time.monotonic() if now is None else now
        with self.lock:
            if self.paused or self._last_wall is None:
                self._last_wall = now
                self._debt = 0.0
                return False
            self._debt = min(self._debt + (now - self._last_wall), MAX_ADVANCE_S)
            self._last_wall = now
            t_before = self.t
            moved = self.advance(self._debt)
            self._debt = max(0.0, self._debt - (self.t - t_before))
            return moved

    def advance(self, seconds: float) -> bool:
        """Advance every controller by ``seconds`` of simulated time (whole control periods)."""
        with self.lock:
            any_sim = next(iter(self.sims.values()))
            granule = any_sim.dt * any_sim.granule
            n = int((seconds + 1e-9) // granule)
            if n < 1:
                return False
            target = self.t + n * granule
            moved = False
            for name, sim in self.sims.items():
                if self.trips[name] is not None:
                    continue
                lag = target - sim.t
                if lag < 0.5 * granule:
                    continue
                res = sim.advance(lag)
                moved = True
                if len(res.t):
                    err = res.q_ref - res.q
                    self.metrics[name].update(res.t, err, res.tau)
                    if name in self.iacc:
                        self.iacc[name].update(
                            res.t,
                            res.q,
                            res.qd,
                            res.tau_patient,
                            res.tau_interaction,
                            res.tau_sensor,
                            res.guidance,
                            res.repetition,
                        )
                        self.state["interaction"][name] = res.tau_sensor[-1].copy()
                        self.state["patient"][name] = res.tau_patient[-1].copy()
                        self.state["guidance"][name] = float(res.guidance[-1])
                    self.state["q"][name] = res.q[-1].copy()
                    self.state["tau"][name] = res.tau[-1].copy()
                    self.state["error"][name] = err[-1].copy()
                    self.state["q_ref"] = res.q_ref[-1].copy()
                if sim.trip is not None:
                    tr = sim.trip
                    self.trips[name] = {
                        "cause": tr.cause,
                        "joint": tr.joint,
                        "t": tr.t,
                        "value": tr.value,
                        "limit": tr.limit,
                    }
                    self.log.append(
                        f"t = {tr.t:.2f} s: {KINDS[self.compare][1][name]} tripped "
                        f"({tr.cause.replace('_', ' ')}, {('hip', 'knee', 'ankle')[tr.joint]})"
                    )
            self.t = target
            self.steps += 1
            if moved:
                self._record()
                self.version += 1
            self._publish()
            return moved

    def _record(self) -> None:
        s = self.state
        L = self.lanes
        row = np.concatenate(
            [s["q_ref"]] + [s["q"][n] for n in L] + [s["tau"][n] for n in L] + [s["error"][n] for n in L]
        )
        with self._hist_lock:
            self.history.append(self.t, row)

    def _publish(self) -> None:
        L = self.lanes
        lanes, labels, css = KINDS[self.compare]
        inter = {
            n: {
                k: v
                for k, v in self.iacc[n].result().items()
                if k in ("participation_pct", "patient_work_j", "robot_work_j")
            }
            for n in self.iacc
        }
        self._snap = {
            "t": self.t,
            "q_ref": self.state["q_ref"].copy(),
            "compare": self.compare,
            "lanes": lanes,
            "labels": dict(labels),
            "css": dict(css),
            "strength_pct": self.strength_pct,
            "q": {n: self.state["q"][n].copy() for n in L},
            "tau": {n: self.state["tau"][n].copy() for n in L},
            "error": {n: self.state["error"][n].copy() for n in L},
            "interaction": {n: self.state["interaction"][n].copy() for n in L},
            "patient": {n: self.state["patient"][n].copy() for n in L},
            "guidance": dict(self.state["guidance"]),
            "interaction_metrics": inter,
            "metrics": {
                n: (self.metrics[n].ise.copy(), self.metrics[n].e_max.copy(), self.metrics[n].rms_torque.copy())
                for n in L
            },
            "trips": dict(self.trips),
            "paused": self.paused,
            "version": self.version,
            "config_version": self.config_version,
            "exercise": self.exercise_key,
            "scenario": self.scenario_key,
            "gains": {k: dict(v) for k, v in self.gains.items()},
            "message": self.message,
            "log": list(self.log[-5:]),
            "lengths": tuple(float(x) for x in self.sc.plant.body.lengths),
            "description": self.sc.description,
            "history_version": self.history.version,
        }

    # ------------------------------------------------------------------ reading (never waits for a step)
    def snapshot(self) -> dict[str, Any]:
        """The state after the latest step (an immutable dict; do not modify)."""
        return self._snap

    def window(self) -> tuple[np.ndarray, np.ndarray]:
        with self._hist_lock:
            return self.history.window(self.window_s)

    def warm(self, scenarios: tuple[str, ...] | None = None, *, modes: bool = False) -> None:
        """Load (or compile) the simulation kernels of ``scenarios`` (and of the mode comparison with ``modes``)
        on throw-away copies."""
        if modes:
            sc = make_scenario(MODE_SCENARIO)
            for mode in MODE_LANES:
                self._mode_sim(sc, mode, self.exercise, self.strength_pct).advance(0.01)
        for sc_key in scenarios or (self.scenario_key,):
            if self.compare == "modes" and not modes:
                self.warm(modes=True)
                break
            sc = make_scenario(sc_key)
            for name in CONTROLLERS:
                sim = LiveSimulation(
                    build_controller(sc, name, DEFAULT_GAINS[name]),
                    self.exercise.trajectory,
                    plant=sc.plant,
                    dt=sc.dt,
                    control_rate=sc.control_rate,
                    q0=self.exercise.q0,
                    limits=DEMO_LIMITS,
                )
                sim.advance(0.01)


def _strength(value: Any) -> float:
    """The simulated patient's strength [% of normative], 1-100 (the mode comparison needs a patient who takes part)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"strength_pct: expected a number, got {value!r}") from None
    if not (np.isfinite(v) and 1.0 <= v <= 100.0):
        raise ValueError(f"strength_pct: must be between 1 and 100 % of normative strength, got {value!r}")
    return v
