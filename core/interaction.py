"""Simulating the therapy modes: robot, leg and a patient who takes part (:mod:`core.hri_kernels`).

:func:`simulate_interaction` runs one of the mode laws (:mod:`core.control.impedance` and its
subclasses) with an :class:`~core.active_patient.ActivePatient` and a
:class:`~core.active_patient.TorqueSensor`; :class:`LiveInteraction` advances the same run chunk by
chunk (the session runner's engine; a split run equals one call). :func:`mode_controller` builds the
law of a named mode for a plant, with the nominal robot and leg split as the law needs it.

Which interaction signal is used where: the **sensor reading** feeds the resistive mode's target
effort and the supervisor's interaction-torque limit (what a device could use); the **model-based
estimate** (drive torque minus the nominal robot's friction, gravity and inertia) is recorded beside
it for comparison; the **true** interaction and patient torques (known to the simulation only) feed
the metrics of work and participation (:func:`core.metrics.interaction_metrics`).
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from core import hri_kernels, kernels
from core.active_patient import PA_CAP, PA_ILIM, PA_ND, ActivePatient, TorqueSensor
from core.control.assist_as_needed import AssistAsNeeded
from core.control.impedance import H_FF, H_FI, H_REP, Impedance
from core.control.resistive import Resistive
from core.control.transparent import Transparent
from core.dynamics import LegDynamics
from core.motor_learning import new_memory
from core.params import LegParams
from core.plant import Plant, leg_segments
from core.simulate import (
    NOISE_BLOCK,
    Limits,
    SimulationResult,
    LoopTrip,
    _ctrl_every,
    _grids,
    _trip,
    encoder_noise,
    DEFAULT_DT,
)
from core.trajectory import Trajectory

#: The therapy modes (``passive`` is the existing CGPD/IDPD/fuzzy tracking of :mod:`core.simulate`).
MODES = ("passive", "assist_as_needed", "active_assist", "resistive", "transparent")
#: The therapy modes with a guidance, the share of the plan's correction the robot gives (the therapist sets it, and
#: may change it live).
GUIDED_MODES = ("assist_as_needed", "active_assist")
#: The modes in which the robot does not move the leg along the plan: the patient must take part.
PATIENT_MOVES = ("resistive", "transparent")
MODE_CLASSES = {
    "assist_as_needed": AssistAsNeeded,
    "active_assist": Impedance,
    "resistive": Resistive,
    "transparent": Transparent,
}
TRIP_CAUSES = {"interaction_torque": hri_kernels.TRIP_INTERACTION}
#: The impedance a controlled stop holds the leg with at least [N m/rad], [N m s/rad]: active assist's defaults.
TAKE_OVER_K = inspect.signature(Impedance).parameters["K"].default
TAKE_OVER_B = inspect.signature(Impedance).parameters["B"].default


def mode_controller(
    mode: str, plant: Plant, *, guidance: float = 1.0, repetition: tuple[float, float] = (0.0, np.inf), **kwargs
) -> Impedance:
    """The law of ``mode`` for ``plant``: the nominal robot is the plant's links (with the reflected
    rotor inertia when the drive is modelled) and the nominal leg its patient's segments; the plant's
    friction is compensated when it has one. ``kwargs`` go to the class (K, B, forgetting, B_res, ...)."""
    if mode not in MODE_CLASSES:
        raise ValueError(f"mode: expected one of {sorted(MODE_CLASSES)}, got {mode!r}")
    robot = plant.body.with_rotor(plant.motor) if plant.motor is not None else plant.body
    leg = leg_segments(plant.body, plant.patient) if plant.patient is not None else None
    kwargs.setdefault("friction", plant.friction)
    if mode in ("assist_as_needed", "active_assist"):
        kwargs.setdefault("guidance", guidance)
    return MODE_CLASSES[mode](model=robot, guided_model=leg, repetition=repetition, **kwargs)


@dataclass
class InteractionResult(SimulationResult):
    """:class:`~core.simulate.SimulationResult` with the interaction records (one row per record)."""

    tau_patient: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  #: voluntary torque [N m]
    tau_interaction: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  #: robot on leg, true [N m]
    tau_sensor: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  #: the sensor's reading [N m]
    tau_estimate: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  #: model-based estimate [N m]
    fatigue: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  #: F, fraction of strength left
    guidance: np.ndarray = field(default_factory=lambda: np.zeros(0))  #: g in [0, 1]
    load_scale: np.ndarray = field(default_factory=lambda: np.zeros(0))  #: λ
    repetition: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))  #: repetitions completed
    mode: str = ""


def _patient_noise(patient: ActivePatient, sensor: TorqueSensor, first_step: int, n: int) -> np.ndarray:
    """Unit normals (sensor, variability) for steps ``first_step ..`` in seeded blocks (chunk-independent)."""
    if n == 0 or (patient.variability == 0 and not np.any(np.asarray(sensor.noise_std) > 0)):
        return np.zeros((1, 6))
    b0, b1 = first_step // NOISE_BLOCK, (first_step + n - 1) // NOISE_BLOCK
    blocks = [np.random.default_rng([patient.seed, 13, b]).standard_normal((NOISE_BLOCK, 6)) for b in range(b0, b1 + 1)]
    start = first_step - b0 * NOISE_BLOCK
    return np.ascontiguousarray(np.concatenate(blocks)[start : start + n])


class LiveInteraction:
    """A mode run advanced chunk by chunk; ``set_guidance`` changes g between chunks (the live command)."""

    def __init__(
        self,
        controller: Impedance,
        reference: Trajectory,
        patient: ActivePatient | None = None,
        *,
        plant: Plant | None = None,
        sensor: TorqueSensor | None = None,
        dt: float = DEFAULT_DT,
        control_rate: float = 1000.0,
        q0: Sequence[float] | np.ndarray | float = 0.0,
        seed: int = 0,
        record_every: int | None = None,
        limits: Limits | None = None,
    ) -> None:
        if not getattr(controller, "interaction", False):
            raise ValueError("controller: a therapy-mode law (core.control.impedance and its subclasses) is needed")
        self.controller = controller
        self.reference = reference
        self.patient = patient if patient is not None else ActivePatient()
        self.plant = plant if plant is not None else Plant()
        if self.plant.stiction is not None:
            raise ValueError("plant: the therapy-mode loop does not model LuGre stiction")
        self.sensor = sensor if sensor is not None else TorqueSensor()
        self.dt = dt
        self.control_rate = control_rate
        self.ctrl_every = _ctrl_every(dt, control_rate)
        if self.ctrl_every == 0:
            raise ValueError("control_rate: the therapy modes run sampled; give a rate in Hz")
        self.record_every = record_every if record_every is not None else self.ctrl_every
        if self.record_every < 1:
            raise ValueError(f"record_every: must be >= 1, got {self.record_every}")
        self.granule = int(np.lcm(self.ctrl_every, self.record_every))
        self.seed = seed
        self.limits = limits or Limits()
        Ts = self.ctrl_every * dt
        leg = leg_segments(self.plant.body, self.plant.patient) if self.plant.patient is not None else None
        if leg is None and self.patient.strength > 0:
            raise ValueError("plant: a patient who takes part needs his leg on the plant (Plant(patient=...))")
        self._pat = self.patient.pack(leg if leg is not None else _NO_LEG, self.sensor, Ts)
        self._c = controller.pack()
        self._pp = self.plant.pack()
        self.x = np.zeros(9)
        self.x[0:3] = np.broadcast_to(np.asarray(q0, dtype=float), (3,))
        self.mem = np.zeros(kernels.MEM_SIZE)
        self.ps = np.zeros(hri_kernels.PS_SIZE)
        self.ps[hri_kernels.PS_FAT : hri_kernels.PS_FAT + 3] = 1.0
        self.ps[hri_kernels.PS_GUIDE] = controller.guidance
        self.ps[hri_kernels.PS_LOAD] = controller.load_scale
        if leg is not None and self.patient.strength > 0:
            # he sits in the robot at rest already carrying his share of his leg's weight (his law's steady
            # state at q0): started from no torque, his leg fell under its weight until his activation rose
            # (5 deg at the hip in transparent mode, and a held knee pushed past his assessed 0 deg)
            share = 1.0 - controller.joint_guidance(controller.guidance)
            cap = self._pat[PA_CAP : PA_CAP + 3]
            hold = share * LegDynamics(leg).gravity_vector(self.x[0:3])
            self.ps[hri_kernels.PS_ACT : hri_kernels.PS_ACT + 3] = np.clip(hold, -cap, cap)
        self.pbuf = np.zeros(9 * max(int(self._pat[PA_ND]), 1))
        self.pbuf[0::9], self.pbuf[1::9], self.pbuf[2::9] = self.x[0], self.x[1], self.x[2]
        #: the patient's trial-to-trial memory (core.motor_learning), phase samples over the law's period
        self.lrn = new_memory(controller.repetition[1], self.patient.learning_bin_s)
        self.step = 0
        self.trip: LoopTrip | None = None
        self.drive_cut = False  #: after :meth:`coast`: the drive is off for good

    @property
    def t(self) -> float:
        return self.step * self.dt

    @property
    def guidance(self) -> float:
        return float(self.ps[hri_kernels.PS_GUIDE])

    def set_guidance(self, value: float) -> None:
        """Set the guidance g in [0, 1] from now on (a therapist's live change; the adaptive law goes on from it)."""
        if not (np.isfinite(value) and 0.0 <= value <= 1.0):
            raise ValueError(f"guidance: must be between 0 and 1, got {value}")
        self.ps[hri_kernels.PS_GUIDE] = float(value)

    @property
    def q(self) -> np.ndarray:
        return self.x[0:3].copy()

    @property
    def qd(self) -> np.ndarray:
        return self.x[3:6].copy()

    @property
    def load_scale(self) -> float:
        return float(self.ps[hri_kernels.PS_LOAD])

    @property
    def interaction_limit(self) -> np.ndarray:
        """The interaction-torque limit on the sensor's reading [N m] per joint."""
        return self._pat[PA_ILIM : PA_ILIM + 3].copy()

    def set_reference(self, reference: Trajectory) -> None:
        """Follow a new plan from now on (evaluated at absolute simulated time)."""
        self.reference = reference

    def set_limits(self, limits: Limits) -> None:
        """Replace the per-step limits of :func:`core.kernels.integrate` (the interaction limit is apart:
        :meth:`set_interaction_limit`)."""
        self.limits = limits

    def set_interaction_limit(self, limit_nm: Sequence[float] | float) -> None:
        """Replace the interaction-torque limit on the sensor's reading [N m] (e.g. relaxed in a controlled stop)."""
        lim = np.broadcast_to(np.asarray(limit_nm, dtype=float), (3,))
        if np.any(np.isnan(lim)) or np.any(lim <= 0):
            raise ValueError(f"limit_nm: must be positive, got {lim.tolist()}")
        self._pat[PA_ILIM : PA_ILIM + 3] = lim

    def set_plant(self, plant: Plant) -> None:
        """Replace the plant from now on (a disturbance added; the same body and patient)."""
        if plant.stiction is not None:
            raise ValueError("plant: the therapy-mode loop does not model LuGre stiction")
        self.plant = plant
        self._pp = plant.pack()

    def set_repetition_start(self, t_first: float) -> None:
        """Where the per-repetition laws count repetitions from [s of simulated time]: the plan's first
        repetition, shifted by the time spent paused; ``inf`` holds the adaptation (a pause, a stop)."""
        if np.isnan(t_first) or t_first < 0:
            raise ValueError(f"t_first: must be a time >= 0 s or inf, got {t_first}")
        self._c[H_REP] = float(t_first)

    def take_over(self, K: Sequence[float] = TAKE_OVER_K, B: Sequence[float] = TAKE_OVER_B) -> None:
        """The robot takes the leg (a controlled stop): full guidance, no load, the adaptation held, and
        where the mode's own stiffness or damping is lower (transparent, resistive) the impedance
        ``K``, ``B`` of active assist, so that the hold pose is held whatever the mode; no force feedback."""
        self.set_repetition_start(np.inf)
        self.ps[hri_kernels.PS_GUIDE] = 1.0
        self.ps[hri_kernels.PS_LOAD] = 0.0
        self._c[H_FF : H_FF + 3] = 0.0  # it holds the leg: no force feedback yielding to the patient
        self._c[H_FI : H_FI + 3] = 0.0
        kp = self._c[kernels.C_KP : kernels.C_KP + 9].reshape(3, 3)
        kd = self._c[kernels.C_KD : kernels.C_KD + 9].reshape(3, 3)
        for i in range(3):
            kp[i, i] = max(kp[i, i], float(np.asarray(K)[i]))
            kd[i, i] = max(kd[i, i], float(np.asarray(B)[i]))

    def clear_trip(self) -> None:
        self.trip = None

    def coast(self, seconds: float, cut_at: float | None = None):
        """The leg after a drive cut at ``cut_at`` (default now), as :meth:`core.simulate.LiveSimulation.coast`:
        zero motor torque, the plant's external torques and its holding brakes (:func:`core.brakes.coast`).
        The patient's voluntary torque is not simulated there (he is taken to relax when the robot stops;
        a modelling choice, docs/modes.md). The run ends: it cannot be advanced again."""
        from core.brakes import coast

        res = coast(self.plant, self.x[0:9], self.t, seconds, self.dt, self.record_every, cut_at=cut_at)
        self.x[0:9] = res.x[0:9]
        self.step += int(round(seconds / self.dt))
        self.drive_cut = True
        return res

    def advance(self, seconds: float, *, include_end: bool = False) -> InteractionResult:
        """Integrate about ``seconds`` (whole control/record periods, at least one)."""
        if self.trip is not None:
            raise RuntimeError(f"simulation tripped ({self.trip.cause}); the supervisor must handle it first")
        if self.drive_cut:
            raise RuntimeError("the drive was cut: the simulation cannot be advanced under control again")
        n = max(1, int(round(seconds / (self.dt * self.granule)))) * self.granule
        n_rec = n // self.record_every + 2
        out_x, out_tau, out_aux = np.zeros((n_rec, 9)), np.zeros((n_rec, 3)), np.zeros((n_rec, 6))
        out_p, out_ref = np.zeros((n_rec, hri_kernels.R_SIZE)), np.zeros((n_rec, 9))
        status = np.zeros(3, dtype=np.int64)
        ref, dist = _grids(self.reference, self.plant, self.step, self.dt, n)
        noise = encoder_noise(self.plant, self.seed, self.step, n + 1)
        pnoise = _patient_noise(self.patient, self.sensor, self.step, n + 1)
        lim = self.limits.pack()
        flags = self.plant.flags()[:3]
        count = hri_kernels.integrate_hri(
            *flags,
            self._c,
            self._pp,
            self._pat,
            self.x,
            self.mem,
            self.ps,
            self.pbuf,
            self.lrn,
            ref,
            dist,
            noise,
            pnoise,
            self.dt,
            n,
            self.ctrl_every,
            self.step,
            self.record_every,
            include_end,
            lim,
            out_x,
            out_tau,
            out_aux,
            out_p,
            out_ref,
            status,
        )
        steps = self.step + np.arange(count) * self.record_every
        trip = None
        if status[0] != kernels.TRIP_NONE:
            steps[-1] = self.step + int(status[2])
            trip = self._trip(
                status,
                out_x[count - 1],
                out_tau[count - 1],
                out_ref[count - 1],
                out_p[count - 1],
                steps[-1] * self.dt,
                lim,
            )
            self.trip = trip
            self.step += int(status[2])
        else:
            self.step += n
        return _interaction_result(
            self.controller, steps, out_x, out_tau, out_aux, out_p, out_ref, count, self.dt, self.control_rate, trip
        )

    def _trip(self, status, x, tau, ref, p, t, lim) -> LoopTrip:
        if status[0] == hri_kernels.TRIP_INTERACTION:
            j = int(status[1])
            return LoopTrip(
                cause="interaction_torque",
                joint=j,
                t=float(t),
                value=float(p[hri_kernels.R_SENS + j]),
                limit=float(np.asarray(self.sensor.limit_nm)[j]),
            )
        return _trip(status, x, tau, ref, t, lim)


#: A massless stand-in leg for a plant with no patient (the patient then produces nothing).
_NO_LEG = LegParams(masses=np.full(3, 1e-12), inertia=np.zeros(3))


def _interaction_result(controller, steps, x, tau, aux, p, ref, n, dt, control_rate, trip) -> InteractionResult:
    R = hri_kernels
    return InteractionResult(
        t=steps[:n] * dt,
        q=x[:n, 0:3],
        qd=x[:n, 3:6],
        q_ref=ref[:n, 0:3],
        qd_ref=ref[:n, 3:6],
        qdd_ref=ref[:n, 6:9],
        tau=tau[:n],
        tau_joint=aux[:n, 0:3],
        current=x[:n, 6:9],
        voltage=aux[:n, 3:6],
        theta=np.zeros((n, 0)),
        controller=controller.name,
        dt=dt,
        control_rate=control_rate,
        trip=trip,
        tau_patient=p[:n, R.R_PATIENT : R.R_PATIENT + 3],
        tau_interaction=p[:n, R.R_INT : R.R_INT + 3],
        tau_sensor=p[:n, R.R_SENS : R.R_SENS + 3],
        tau_estimate=p[:n, R.R_EST : R.R_EST + 3],
        fatigue=p[:n, R.R_FAT : R.R_FAT + 3],
        guidance=p[:n, R.R_GUIDE],
        load_scale=p[:n, R.R_LOAD],
        repetition=p[:n, R.R_REP].astype(int),
        mode=getattr(controller, "mode", ""),
    )


def concatenate(parts: Sequence[InteractionResult]) -> InteractionResult:
    """One result from the chunks of a live run."""
    first = parts[0]
    kw: dict[str, Any] = {}
    for name in InteractionResult.__dataclass_fields__:
        v = getattr(first, name)
        kw[name] = np.concatenate([getattr(p, name) for p in parts]) if isinstance(v, np.ndarray) else v
    kw["trip"] = parts[-1].trip
    return InteractionResult(**kw)


def simulate_interaction(
    controller: Impedance,
    reference: Trajectory,
    duration: float,
    patient: ActivePatient | None = None,
    *,
    plant: Plant | None = None,
    sensor: TorqueSensor | None = None,
    dt: float = DEFAULT_DT,
    control_rate: float = 1000.0,
    q0: Sequence[float] | np.ndarray | float = 0.0,
    seed: int = 0,
    record_every: int | None = None,
    limits: Limits | None = None,
    check: bool = True,
) -> InteractionResult:
    """Run a therapy-mode law with a patient who takes part for ``duration`` s.

    By default the coupled robot-patient loop is first checked over the patient's stiffness range
    (:func:`core.coupled_stability.refuse_coupled_unstable`), and a setting that would oscillate is
    refused naming the remedy; ``check=False`` runs it anyway. ``controller`` is left unchanged.
    """
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration: must be a positive number of seconds, got {duration}")
    plant = plant if plant is not None else Plant()
    patient = patient if patient is not None else ActivePatient()
    if check:
        from core.coupled_stability import refuse_coupled_unstable

        refuse_coupled_unstable(
            controller, plant, patient, control_rate=control_rate, q0=q0, reference=reference, sensor=sensor
        )
    live = LiveInteraction(
        controller,
        reference,
        patient,
        plant=plant,
        sensor=sensor,
        dt=dt,
        control_rate=control_rate,
        q0=q0,
        seed=seed,
        record_every=record_every,
        limits=limits,
    )
    n = int(round(duration / dt))
    parts = []
    chunk = max(1, 8192 // live.granule) * live.granule
    done = 0
    while done < n:
        m = min(chunk, n - done)
        m = max(live.granule, (m // live.granule) * live.granule)
        parts.append(live.advance(m * dt, include_end=done + m >= n))
        done += m
        if live.trip is not None:
            break
    return concatenate(parts)


#: The runs of :func:`mode_study` by default: (mode, patient strength %) — the figure of docs/modes.md
#: (assist-as-needed with a weak and an able patient) and one run of each other mode.
MODE_STUDY_RUNS = (
    ("assist_as_needed", 10.0),
    ("assist_as_needed", 80.0),
    ("active_assist", 0.0),
    ("resistive", 80.0),
    ("transparent", 80.0),
)


@dataclass
class ModeRun:
    """One run of :func:`mode_study`: its mode, the patient's strength, the result and its metrics."""

    mode: str
    strength_pct: float
    result: InteractionResult
    metrics: dict
    wall_s: float


def mode_study(
    runs: Sequence[tuple[str, float]] = MODE_STUDY_RUNS,
    *,
    repetitions: int = 10,
    period_s: float = 6.0,
    hip_deg: tuple[float, float] = (0.0, 50.0),
    fatigue: bool = False,
    scenario_name: str = "patient",
    seed: int = 0,
) -> list[ModeRun]:
    """The therapy modes side by side on one exercise: hip flexion ``hip_deg`` for ``repetitions`` cycles of
    ``period_s`` (0.5 s pauses at the ends, after a 2 s lead-in from neutral) on ``scenario_name``'s plant,
    each run with an :class:`ActivePatient` of the given strength; metrics of
    :func:`core.metrics.interaction_metrics` (``rehab compare --modes``, docs/modes.md)."""
    import time

    from core.clinical import clinical_deg_to_joint
    from core.metrics import interaction_metrics
    from core.scenarios import scenario
    from core.trajectory import RomCycle

    sc = scenario(scenario_name)
    lead = 2.0
    neutral = clinical_deg_to_joint([0.0, 0.0, 0.0])
    ref = RomCycle(
        clinical_deg_to_joint([hip_deg[0], 0, 0]),
        clinical_deg_to_joint([hip_deg[1], 0, 0]),
        period_s,
        cycles=repetitions,
        hold=0.5,
        start=neutral,
        lead_in=lead,
    )
    out = []
    for mode, strength in runs:
        c = mode_controller(mode, sc.plant, repetition=(lead, period_s))
        patient = ActivePatient(strength_pct=strength, fatigue=fatigue, seed=seed)
        t0 = time.perf_counter()
        res = simulate_interaction(
            c, ref, ref.duration, patient, plant=sc.plant, q0=neutral, seed=seed, control_rate=sc.control_rate or 1000.0
        )
        wall = time.perf_counter() - t0
        out.append(ModeRun(mode, float(strength), res, interaction_metrics(res), wall))
    return out
