"""From a clinical prescription to the core objects a session runs.

Translates the prescription's clinical-degree fields into a
:mod:`core.trajectory` reference, a :mod:`core.plant` plant, a
:mod:`core.control` controller and :class:`core.safety.SafetyLimits`, and
validates it (HTTP 422 naming the field in ``loc`` and the limit in ``ctx``,
with a message in clinical words):

* every range lies within the patient's assessed limits, the clinical norms
  (``core.clinical.CLINICAL_NORMS_DEG``) and the hardware stops
  (``core.clinical.HARDWARE_LIMITS_DEG``), min below max;
* the planned peak joint speed stays under the speed limit (the service's
  ``REHAB_MAX_SPEED_DEG_S`` or the prescription's tighter ``max_speed_deg_s``);
* the session is not longer than ``REHAB_MAX_SESSION_S``;
* the gains build a controller, and ``core.stability.check_stability`` accepts
  the controller / plant / step / control-rate combination.

**Two versions of the fields** (``spec_version``, docs/prescriptions.md).
Version 2, the default, is CPM-like: ``period_s`` is the time of the motion
of one cycle (out and back) and the pauses at the flexion end
(``hold_flexion_s``) and at the extension end (``hold_extension_s``) are
*added* to it; ``warmup_cycles`` run before, and apart from, the prescribed
``repetitions`` at a growing range; the pace may also be given as
``speed_percent`` of the speed limit; ``duration_s`` is the time of the
prescribed repetitions. Version 1, what every prescription stored before
migration 0005 means, keeps its meaning: ``hold_s`` at both ends *inside*
``period_s``, and the warm-up cycles are the first of the repetitions.

**Therapy modes** (``mode``, docs/modes.md): ``passive`` (the default) is the
passive motion of before; the other modes run a law of ``core.control``'s
therapy modes with a simulated patient who takes part
(``core.interaction.LiveInteraction``), the torque sensor's interaction-torque
limit set above the leg's own weight over the plan, and the coupled
robot-patient stability check (``core.coupled_stability``) instead of the
passive controller's.

No physics here: the numbers come from ``core``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np

from app.errors import FieldError
from app.api.schemas import PrescriptionCreate
from app.settings import Settings
from app.vocabulary import CLINICAL_LABELS, CONTROLLER_LABELS, EXERCISE_LABELS, MODE_LABELS, MOTIONS
from core.brakes import HoldingBrakes
from core.clinical import CLINICAL_NAMES, CLINICAL_NORMS_DEG, HARDWARE_LIMITS_DEG, JOINTS, clinical_deg_to_joint, \
    joint_to_clinical_deg
from core.feasibility import check_feasibility
from core.safety import SafetyError, SafetyLimits, combine_rom
from core.stability import check_stability
from core.trajectory import Gait, MinimumJerk, RomCycle, Trajectory

JOINT_FIELDS = CLINICAL_NAMES
SINGLE = {"hip_rom": 0, "knee_rom": 1, "ankle_rom": 2}
DEFAULT_PERIOD_S = {"rom": 8.0, "gait": 6.0}
#: The meaning of a new prescription's fields (the module docstring).
SPEC_VERSION = 2
#: Minimum-jerk peak speed is 1.875 x (range / move time).
MJ_PEAK = 1.875
#: The velocity trip limit sits this factor above the planning speed limit.
VELOCITY_TRIP_FACTOR = 1.25
#: Time the leg is held at the final pose before a session completes [s].
SETTLE_S = 1.0
#: Version 2: the move from rest to the start of the range peaks at no more than this share of the speed limit.
LEAD_IN_SPEED_SHARE = 0.5
#: The shortest and longest motion of one cycle [s].
PERIOD_RANGE_S = (0.5, 600.0)
#: The therapy modes whose guidance the therapist sets (and may change live).
GUIDED_MODES = ("assist_as_needed", "active_assist")
#: The modes in which the robot does not move the leg along the plan: the patient must take part.
PATIENT_MOVES = ("resistive", "transparent")
#: A therapy mode's control rate when neither the prescription nor the plant gives one [Hz].
MODE_CONTROL_RATE_HZ = 1000.0


class TimeShift(Trajectory):
    """``reference`` delayed by ``offset`` seconds: q_d(t) = reference(t - offset)."""

    def __init__(self, reference: Trajectory, offset: float) -> None:
        self.reference = reference
        self.offset = float(offset)

    def evaluate(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.reference.evaluate(np.atleast_1d(np.asarray(t, dtype=float)) - self.offset)


class Hold(Trajectory):
    """Hold ``pose`` (rad) with zero velocity and acceleration (pause, controlled stop)."""

    def __init__(self, pose: Any) -> None:
        self.pose = np.asarray(pose, dtype=float).reshape(3)

    def evaluate(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = np.atleast_1d(np.asarray(t, dtype=float)).size
        q = np.broadcast_to(self.pose, (n, 3)).copy()
        return q, np.zeros((n, 3)), np.zeros((n, 3))


class LeadInThen(Trajectory):
    """``lead`` (a finite move) then ``main`` delayed by ``lead.duration``."""

    def __init__(self, lead: Trajectory, main: Trajectory, total: float) -> None:
        self.lead, self.main, self.switch = lead, main, float(lead.duration)
        self.duration = float(total)

    def evaluate(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        a = self.lead.evaluate(t)
        b = self.main.evaluate(t - self.switch)
        m = (t >= self.switch)[:, None]
        return tuple(np.where(m, y, x) for x, y in zip(a, b))  # type: ignore[return-value]


def patient_rom_deg(patient: Any) -> np.ndarray:
    """A patient's assessed limits as (3, 2) clinical degrees."""
    return np.array([[getattr(patient, f"{j}_min_deg"), getattr(patient, f"{j}_max_deg")] for j in JOINT_FIELDS],
                    dtype=float)


def default_patient_limits() -> dict[str, float]:
    """Clinical norms as the default assessed limits."""
    out = {}
    for i, j in enumerate(JOINT_FIELDS):
        out[f"{j}_min_deg"] = float(CLINICAL_NORMS_DEG[i, 0])
        out[f"{j}_max_deg"] = float(CLINICAL_NORMS_DEG[i, 1])
    return out


def check_patient_limits(values: dict[str, float]) -> None:
    """Assessed limits must be ordered (min < max); raises :class:`FieldError`."""
    err: FieldError | None = None
    for j in JOINT_FIELDS:
        lo, hi = values[f"{j}_min_deg"], values[f"{j}_max_deg"]
        if not lo < hi:
            msg = (f"{CLINICAL_LABELS[j]}: the assessed maximum ({hi:g}°) must be above the assessed minimum "
                   f"({lo:g}°)")
            err = err.add(f"{j}_max_deg", msg, limit=lo) if err else FieldError(f"{j}_max_deg", msg, limit=lo)
    if err:
        raise err


@dataclass
class SessionPlan:
    """Everything a session run needs, built from a validated prescription."""

    trajectory: Trajectory
    duration: float                  #: end of the planned motion [s]
    period: float                    #: one cycle, pauses included [s]
    lead_in: float                   #: time before the first cycle (warm-up or repetition) starts [s]
    cycles: int                      #: the prescribed repetitions (warm-up cycles of version 2 excluded)
    q0: np.ndarray                   #: start pose (rad)
    plant: Any
    make_controller: Callable[[], Any]
    controller_name: str
    control_rate: float | None      #: None = continuous-time control
    dt: float
    limits: SafetyLimits
    visited_deg: np.ndarray          #: (3, 2) range the plan visits
    peak_speed_deg_s: np.ndarray
    derived: dict[str, Any] = field(default_factory=dict)
    warmup: float = 0.0              #: time of the warm-up cycles before the repetitions (version 2) [s]
    #: the patient's assessed limits, (3, 2) clinical degrees: the summary flags any motion beyond them
    assessed_deg: np.ndarray | None = None
    mode: str = "passive"            #: the therapy mode (core.interaction.MODES)
    #: the therapy mode's law (``None`` in passive mode)
    make_mode: Callable[[], Any] | None = None
    active_patient: Any = None       #: core.active_patient.ActivePatient (a therapy mode)
    sensor: Any = None               #: core.active_patient.TorqueSensor with the interaction-torque limit

    @property
    def exercise_start(self) -> float:
        """When the first prescribed repetition starts [s of exercise time]."""
        return self.lead_in + self.warmup

    def make_sim(self, *, seed: int = 0, record_every: int | None = None) -> Any:
        """The live engine of this plan: ``core.simulate.LiveSimulation`` in passive mode,
        ``core.interaction.LiveInteraction`` (the same advance / coast interface) in a therapy mode."""
        if self.make_mode is None:
            from core.simulate import LiveSimulation

            return LiveSimulation(self.make_controller(), self.trajectory, plant=self.plant, dt=self.dt,
                                  control_rate=self.control_rate, q0=self.q0, seed=seed, record_every=record_every,
                                  limits=self.limits.to_kernel())
        from core.interaction import LiveInteraction

        return LiveInteraction(self.make_mode(), self.trajectory, replace(self.active_patient, seed=seed),
                               plant=self.plant, sensor=self.sensor, dt=self.dt, control_rate=self.control_rate,
                               q0=self.q0, seed=seed, record_every=record_every, limits=self.limits.to_kernel())

    def repetitions_done(self, t_traj: float) -> int:
        """Completed prescribed repetitions after ``t_traj`` seconds of exercise time."""
        start = self.lead_in + self.warmup
        if t_traj <= start:
            return 0
        return int(min(self.cycles, math.floor((t_traj - start) / self.period + 1e-9)))


def _allowed(patient_rom: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[list[str]], list[list[str]]]:
    """Tightest (lo, hi) per joint over patient, norms, hardware, and which source set it."""
    sources = [("the patient's assessed limit", patient_rom), ("the clinical norm", CLINICAL_NORMS_DEG),
               ("the hardware limit", HARDWARE_LIMITS_DEG)]
    lo = np.max([s[:, 0] for _, s in sources], axis=0)
    hi = np.min([s[:, 1] for _, s in sources], axis=0)
    lo_src = [[n for n, s in sources if s[i, 0] == lo[i]] for i in range(3)]
    hi_src = [[n for n, s in sources if s[i, 1] == hi[i]] for i in range(3)]
    return lo, hi, lo_src, hi_src


def allowed_range_deg(patient: Any) -> np.ndarray:
    """The (3, 2) clinical range a prescription may use: the patient's assessed limits ∩ the clinical norms ∩
    the hardware stops."""
    lo, hi, _, _ = _allowed(patient_rom_deg(patient))
    return np.stack([lo, hi], axis=1)


def core_patient(patient: Any) -> Any:
    """``core.plant.Patient`` from a stored patient (``None`` passes through)."""
    from core.plant import Patient

    if patient is None:
        return None
    return Patient(body_mass_kg=float(patient.body_mass_kg), height_m=float(patient.height_m))


def make_scenario(kind: str, patient: Any) -> Any:
    """``core.scenarios.scenario(kind, patient)``: plant, controllers' nominal model, control rate."""
    from core.scenarios import scenario

    try:
        return scenario(kind, core_patient(patient))
    except ValueError as exc:
        raise FieldError("plant", str(exc)) from None


def _minsec(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    return (f"{m} min {s:02d} s" if s else f"{m} min") if m else f"{s} s"


@dataclass
class _Pace:
    """Timing of one cycle: each move, the pauses, and the whole cycle [s]."""

    move: float
    hold_high: float
    hold_low: float

    @property
    def cycle(self) -> float:
        return 2.0 * self.move + self.hold_high + self.hold_low


def build_plan(spec: PrescriptionCreate, patient: Any, settings: Settings, *,
               check_stability: bool = True) -> SessionPlan:
    """Validate ``spec`` for ``patient`` and build the core objects; raises :class:`FieldError`."""
    prom = patient_rom_deg(patient)
    lo_ok, hi_ok, lo_src, hi_src = _allowed(prom)
    rest_clin = np.clip(np.zeros(3), lo_ok, hi_ok)
    v2 = spec.spec_version >= 2
    err: FieldError | None = None

    def fail(fieldname: str, msg: str, limit: Any = None, source: str | None = None) -> None:
        nonlocal err
        if err is None:
            err = FieldError(fieldname, msg, limit=limit, source=source)
        else:
            err.add(fieldname, msg, limit=limit, source=source)

    # ---- which joints move, and their ranges
    kind = spec.exercise_type
    data = spec.model_dump()
    moving = [SINGLE[kind]] if kind in SINGLE else ([0, 1, 2] if kind == "combined" else [])
    low = rest_clin.copy()
    high = rest_clin.copy()
    given: list[int] = []
    for i in moving:
        j = JOINT_FIELDS[i]
        label = CLINICAL_LABELS[j]
        a, b = data[f"{j}_min_deg"], data[f"{j}_max_deg"]
        if a is None and b is None and kind == "combined":
            continue
        if a is None or b is None:
            fail(f"{j}_min_deg" if a is None else f"{j}_max_deg",
                 f"{EXERCISE_LABELS[kind]} needs where the {label.lower()} range starts and where it ends")
            continue
        given.append(i)
        if not a < b:
            fail(f"{j}_max_deg", f"{label}: the range must end above where it starts (from {a:g}° to {b:g}° given)",
                 limit=a)
            continue
        if a < lo_ok[i]:
            fail(f"{j}_min_deg", f"{label} from {a:g}° is below {' and '.join(lo_src[i])} of {lo_ok[i]:g}° "
                 f"({JOINTS[i]} {MOTIONS[JOINTS[i]][0]}): start at {lo_ok[i]:g}° or more",
                 limit=float(lo_ok[i]), source=lo_src[i][0])
        if b > hi_ok[i]:
            fail(f"{j}_max_deg", f"{label} to {b:g}° is above {' and '.join(hi_src[i])} of {hi_ok[i]:g}°: "
                 f"end at {hi_ok[i]:g}° or less", limit=float(hi_ok[i]), source=hi_src[i][0])
        low[i], high[i] = a, b
    if kind == "combined" and not given and err is None:
        fail("hip_flexion_min_deg", "The combined cycle needs at least one joint's range")
    if kind == "gait":
        for j in JOINT_FIELDS:
            for s in ("min", "max"):
                if data[f"{j}_{s}_deg"] is not None:
                    fail(f"{j}_{s}_deg", "The gait pattern takes no joint ranges: set its size with the gait scale")
    paces = [f for f in ("period_s", "speed_deg_s", "speed_percent") if data.get(f) is not None]
    if len(paces) > 1:
        fail(paces[-1], "Give one pace only: the cycle time, the peak speed or the speed as % of the limit")
    if spec.repetitions is not None and spec.duration_s is not None:
        fail("duration_s", "Give either the number of repetitions or the duration, not both")
    if v2 and spec.hold_s:
        fail("hold_s", "This prescription format sets a pause at each end, added to the cycle: use the pause at "
                       "the flexion end and the pause at the extension end instead", limit=0)
    if not v2:
        for f in ("hold_flexion_s", "hold_extension_s", "speed_percent"):
            if data.get(f):
                fail(f, "Pauses at each end and the speed as % of the limit belong to the current prescription "
                        "format (version 2), not to version 1", limit=0)
    if err:
        raise err

    allowed = settings.max_speed_deg_s if spec.max_speed_deg_s is None else min(settings.max_speed_deg_s,
                                                                                spec.max_speed_deg_s)
    pct_speed = None if spec.speed_percent is None else float(spec.speed_percent) / 100.0 * allowed
    pace_field = paces[0] if paces else "period_s"
    q_rest = clinical_deg_to_joint(rest_clin)
    warmup_s = 0.0

    # ---- pace and length
    if kind == "gait":
        unit = Gait(period=1.0, scale=spec.gait_scale)
        tt = np.linspace(0.0, 1.0, 2001)
        qg, qdg, _ = unit.evaluate(tt)
        clin_g = joint_to_clinical_deg(qg)
        unit_speed = float(np.degrees(np.abs(qdg)).max())  # deg/s at a 1 s period
        if spec.period_s is not None:
            period = float(spec.period_s)
        elif spec.speed_deg_s is not None or pct_speed is not None:
            period = unit_speed / float(spec.speed_deg_s if spec.speed_deg_s is not None else pct_speed)
        else:
            period = DEFAULT_PERIOD_S["gait"]
        if spec.hold_s or spec.hold_flexion_s or spec.hold_extension_s:
            bad = next(f for f in ("hold_s", "hold_flexion_s", "hold_extension_s") if data.get(f))
            raise FieldError(bad, "The gait pattern has no pauses at the ends of a range: set the pauses to 0 s",
                             limit=0)
        if v2 and spec.warmup_cycles:
            raise FieldError("warmup_cycles", "The gait pattern has no warm-up cycles: set them to 0", limit=0)
        vis = np.stack([clin_g.min(axis=0), clin_g.max(axis=0)], axis=1)
        for i in range(3):
            if vis[i, 0] < lo_ok[i] - 1e-9 or vis[i, 1] > hi_ok[i] + 1e-9:
                below = vis[i, 0] < lo_ok[i]
                lim = lo_ok[i] if below else hi_ok[i]
                src = lo_src[i][0] if below else hi_src[i][0]
                reach = vis[i, 0] if below else vis[i, 1]
                fail("gait_scale", f"At scale {spec.gait_scale:g} the gait pattern takes "
                     f"{CLINICAL_LABELS[CLINICAL_NAMES[i]].lower()} to {reach:.1f}°, beyond {src} of {lim:g}°: "
                     "choose a smaller gait scale", limit=float(lim), source=src)
        if err:
            raise err
        start_clin = clin_g[0]
        motion = period
    else:
        rng = float(np.abs(high - low).max())
        hold_high = float(spec.hold_flexion_s) if v2 else float(spec.hold_s)
        hold_low = float(spec.hold_extension_s) if v2 else float(spec.hold_s)
        if spec.period_s is not None:
            move = float(spec.period_s) / 2.0 - (0.0 if v2 else float(spec.hold_s))
        elif spec.speed_deg_s is not None or pct_speed is not None:
            move = MJ_PEAK * rng / float(spec.speed_deg_s if spec.speed_deg_s is not None else pct_speed)
        else:
            move = DEFAULT_PERIOD_S["rom"] / 2.0 - (0.0 if v2 else float(spec.hold_s))
        pace = _Pace(move, hold_high, hold_low)
        period = pace.cycle
        motion = 2.0 * move
        if not v2 and move <= 0:
            raise FieldError("hold_s", f"The pause at each end ({spec.hold_s:g} s) must be shorter than half the "
                             f"cycle ({period / 2:g} s)",
                             limit=period / 2)
        start_clin = low
    lo_p, hi_p = PERIOD_RANGE_S
    if not (lo_p <= (motion if v2 else period) <= hi_p):
        what = "the motion of one cycle (out and back)" if v2 else "one cycle"
        raise FieldError(pace_field, f"At this pace {what} would take {(motion if v2 else period):.3g} s: it must "
                         f"take between {lo_p:g} and {hi_p:g} s", limit=[lo_p, hi_p])

    q_start = clinical_deg_to_joint(start_clin)
    if np.allclose(q_rest, q_start):
        lead = 0.0
    elif v2:
        dist = float(np.abs(start_clin - rest_clin).max())
        lead = max(2.0, motion / 2, MJ_PEAK * dist / (LEAD_IN_SPEED_SHARE * allowed))
    else:
        lead = max(2.0, period / 2)
    if spec.repetitions is not None:
        cycles = int(spec.repetitions)
    elif spec.duration_s is not None:
        cycles = max(1, int(math.floor((float(spec.duration_s) - (0.0 if v2 else lead)) / period)))
    else:
        raise FieldError("repetitions", "Give the number of repetitions or the duration")
    if v2 and kind != "gait":
        warmup_s = spec.warmup_cycles * period
    total = lead + warmup_s + cycles * period
    if total > settings.max_session_s:
        raise FieldError("duration_s" if spec.duration_s is not None else "repetitions",
                         f"The session would last {_minsec(total)}, above the longest session allowed "
                         f"({_minsec(settings.max_session_s)}): prescribe fewer repetitions or a shorter duration",
                         limit=settings.max_session_s)

    if kind == "gait":
        gait = Gait(period=period, scale=spec.gait_scale)
        if lead > 0:
            traj: Trajectory = LeadInThen(MinimumJerk(q_rest, q_start, lead), gait, total)
        else:
            traj = TimeShift(gait, 0.0)
            traj.duration = total
    elif v2:
        # the warm-up cycles come first, then the prescribed repetitions at the full range
        traj = RomCycle(clinical_deg_to_joint(low), clinical_deg_to_joint(high), period,
                        cycles=spec.warmup_cycles + cycles, warmup_cycles=spec.warmup_cycles, start=q_rest,
                        lead_in=lead, hold_high=pace.hold_high, hold_low=pace.hold_low)
    else:
        traj = RomCycle(clinical_deg_to_joint(low), clinical_deg_to_joint(high), period, cycles=cycles,
                        hold=float(spec.hold_s), warmup_cycles=spec.warmup_cycles, start=q_rest, lead_in=lead)
        # RomCycle only adds the lead-in when the start differs from the low pose.
        lead = 0.0 if np.allclose(q_rest, clinical_deg_to_joint(low)) else lead

    # ---- speed
    n = int(min(200_000, max(2000, total * 200)))
    tt = np.linspace(0.0, total, n)
    qq, qqd, _ = traj.evaluate(tt)
    peak = np.degrees(np.abs(qqd)).max(axis=0)
    clin = joint_to_clinical_deg(qq)
    visited = np.stack([np.minimum(clin.min(axis=0), rest_clin), np.maximum(clin.max(axis=0), rest_clin)], axis=1)
    if peak.max() > allowed + 1e-9:
        i = int(np.argmax(peak))
        src = "the prescription's own speed limit" if (spec.max_speed_deg_s is not None and
                                                        spec.max_speed_deg_s < settings.max_speed_deg_s) \
            else "the speed limit"
        remedy = "lower the peak speed" if pace_field != "period_s" else "lengthen the cycle time"
        raise FieldError(pace_field, f"The planned peak {CLINICAL_LABELS[CLINICAL_NAMES[i]].lower()} speed is "
                         f"{peak[i]:.1f} °/s, which exceeds {src} of {allowed:g} °/s: {remedy}",
                         limit=float(allowed), source=src)

    # ---- plant, controller, feasibility, stability
    scen = make_scenario(spec.plant, patient)
    # the device has power-off holding brakes at its joints whatever plant is simulated: they act after a
    # drive cut only (core.brakes), so the closed loop and its checks are the scenario's
    plant = replace(scen.plant, brakes=scen.plant.brakes or HoldingBrakes())
    dt = settings.dt_s
    control_rate = float(spec.control_rate_hz) if spec.control_rate_hz is not None else scen.control_rate
    if control_rate is not None:
        ratio = 1.0 / (control_rate * dt)
        if abs(ratio - round(ratio)) > 1e-6 * ratio or round(ratio) < 1:
            raise FieldError("control_rate_hz", f"The control period 1/{control_rate:g} s must be a whole number "
                             f"of integration steps of {dt * 1000:g} ms (e.g. {1 / dt:g}, {1 / (2 * dt):g} or "
                             f"{1 / (4 * dt):g} Hz)", limit=1 / dt)
    elif plant.encoder is not None:
        raise FieldError("control_rate_hz", f"The simulated {spec.plant} plant reads encoders: give a control rate")
    therapy = spec.mode != "passive"
    if therapy and control_rate is None:
        control_rate = MODE_CONTROL_RATE_HZ          # the therapy modes read a torque sensor: a sampled law
    _check_mode_fields(spec)
    feas = feasibility_report(plant, traj, min(total, lead + warmup_s + (spec.warmup_cycles + 2) * period))
    if feas.get("feasible") is False:
        raise FieldError("plant", f"The simulated {spec.plant} robot cannot carry this motion: {feas['message']}",
                         source="core.feasibility")
    from core.control import make_controller

    gains = spec.gains or None
    model = scen.nominal
    name = CONTROLLER_LABELS.get(spec.controller, spec.controller)

    def factory() -> Any:
        return make_controller(spec.controller, gains, model=model)

    try:
        ctrl = factory()
    except (TypeError, ValueError) as exc:
        raise FieldError("gains", f"These gains do not fit the {name} controller: {exc}") from None
    stability: dict[str, Any] = {"checked": False}
    mode_parts: dict[str, Any] = {}
    if therapy:
        held = [False] * 3 if kind == "gait" else [i not in given for i in range(3)]
        mode_parts = _mode_parts(spec, plant, traj, lead + warmup_s, period, control_rate, rest_clin, held,
                                 settings, check_stability)
        stability = mode_parts.pop("stability")
    elif check_stability:
        stability = stability_report(ctrl, plant, dt, control_rate, traj)
        if stability.get("stable") is False:
            rate = "in continuous time" if control_rate is None else f"at {control_rate:g} Hz"
            raise FieldError("gains" if spec.gains else "control_rate_hz",
                             f"The stability check rejects the {name} controller with these gains {rate}: "
                             f"{stability.get('message', '')}", source="core.stability")

    span = visited.copy()
    if spec.mode in PATIENT_MOVES:
        # where the patient moves the leg himself the plan is his cue, not the robot's path: he may go past
        # it, as far as his assessed limits (the ROM trip is then at those, within the assessment tolerance)
        free = ~np.array(held)
        span[free] = np.stack([np.minimum(visited[free, 0], prom[free, 0]),
                               np.maximum(visited[free, 1], prom[free, 1])], axis=1)
    try:
        rom = combine_rom(span, prom, HARDWARE_LIMITS_DEG, settings.rom_margin_deg,
                          settings.patient_tolerance_deg)
    except SafetyError as exc:  # pragma: no cover - ranges were validated above
        raise FieldError("exercise_type", str(exc)) from None
    e_max = np.full(3, np.radians(settings.max_tracking_error_deg))
    if spec.mode in PATIENT_MOVES:
        # the robot does not move these joints along the plan, the patient does, as far as he can: his
        # distance from the plan is the measure, not a fault (the ROM, speed and interaction limits guard)
        e_max[~np.array(held)] = np.inf
    limits = SafetyLimits.from_clinical(
        rom, qd_max=np.radians(allowed * VELOCITY_TRIP_FACTOR), tau_max=settings.max_torque_nm, e_max=e_max)
    holds = ((pace.hold_high, pace.hold_low) if kind != "gait" else (0.0, 0.0))
    derived = {
        "spec_version": spec.spec_version,
        "period_s": period, "motion_period_s": motion, "hold_flexion_s": holds[0], "hold_extension_s": holds[1],
        "cycles": cycles, "warmup_cycles": int(spec.warmup_cycles) if (v2 and kind != "gait") else 0,
        "warmup_s": warmup_s, "lead_in_s": lead, "exercise_start_s": lead + warmup_s, "duration_s": total,
        "start_pose_deg": [float(x) for x in rest_clin],
        "visited_deg": visited.round(3).tolist(), "peak_speed_deg_s": peak.round(3).tolist(),
        "speed_limit_deg_s": allowed, "control_rate_hz": control_rate, "dt_s": dt,
        "safety": limits.as_dict(), "stability": stability, "feasibility": feas,
        "scenario": {"name": scen.name, "description": scen.description},
        "mode": spec.mode,
        **({"therapy": mode_parts.pop("derived")} if therapy else {}),
    }
    return SessionPlan(trajectory=traj, duration=total, period=period, lead_in=lead, cycles=cycles, q0=q_rest,
                       plant=plant, make_controller=factory, controller_name=spec.controller,
                       control_rate=control_rate, dt=dt, limits=limits, visited_deg=visited, peak_speed_deg_s=peak,
                       derived=derived, warmup=warmup_s, assessed_deg=prom, mode=spec.mode, **mode_parts)


def _check_mode_fields(spec: PrescriptionCreate) -> None:
    """The therapy-mode fields that fit ``spec.mode`` (raises :class:`FieldError` naming each that does not)."""
    err: FieldError | None = None
    mode, label = spec.mode, MODE_LABELS[spec.mode]

    def fail(fieldname: str, msg: str, limit: Any = None) -> None:
        nonlocal err
        err = err.add(fieldname, msg, limit=limit) if err else FieldError(fieldname, msg, limit=limit)

    if mode == "passive":
        if spec.patient_strength_pct > 0:
            fail("patient_strength_pct", "In passive mode the robot moves the leg for the patient, who does not "
                 "take part: set the patient's effort to 0 %, or choose a mode in which the patient takes part",
                 limit=0)
    elif spec.gains:
        fail("gains", f"The gains belong to the passive motion's controller; {label.lower()} mode sets its own")
    if spec.guidance_pct is not None and mode not in GUIDED_MODES:
        fail("guidance_pct", f"{label} gives no guidance to set: guidance is for assist as needed and active "
             "assist")
    if spec.resistance_nm is not None and mode != "resistive":
        fail("resistance_nm", f"{label} has no resistance to set: the resistance is for resistive mode")
    if mode in PATIENT_MOVES and spec.patient_strength_pct <= 0:
        fail("patient_strength_pct", f"In {label.lower()} mode the robot does not move the leg along the plan: the "
             "simulated patient needs some effort (above 0 %)", limit=0)
    if spec.patient_fatigue and spec.patient_strength_pct <= 0:
        fail("patient_fatigue", "A passive leg (effort 0 %) cannot tire: give the simulated patient some effort or "
             "switch fatigue off")
    if err:
        raise err


def _mode_parts(spec: PrescriptionCreate, plant: Any, traj: Trajectory, first_rep: float, period: float,
                control_rate: float, rest_clin: np.ndarray, held: list[bool], settings: Settings,
                check: bool) -> dict[str, Any]:
    """The therapy mode's law factory, simulated patient and sensor for :class:`SessionPlan`, its coupled
    stability (``check``: refused naming the field and the remedy) and what the prescription shows of it.

    ``held``: the joints the exercise does not move, which the law holds at the plan in every mode
    (``core.control.impedance.Impedance``'s ``held``).

    The interaction-torque limit of joint i is max_t |G_leg,i(q_d(t))| + ``REHAB_INTERACTION_MARGIN_NM``:
    the robot may carry the leg's own weight (G_leg of ``core.plant.leg_segments``) along the plan, and
    the patient push that much more before a controlled stop.
    """
    from core.active_patient import ActivePatient, TorqueSensor
    from core.coupled_stability import check_coupled_stability
    from core.dynamics import LegDynamics
    from core.interaction import mode_controller
    from core.plant import leg_segments

    mode, label = spec.mode, MODE_LABELS[spec.mode]
    if plant.stiction is not None:
        raise FieldError("plant", f"The simulated {spec.plant} plant models stiction, which {label.lower()} does "
                         "not simulate: choose another plant")
    if plant.patient is None:
        raise FieldError("plant", f"{label} needs the patient's leg on the simulated plant: choose another plant")
    guidance = (100.0 if spec.guidance_pct is None else float(spec.guidance_pct)) / 100.0
    extra = {"target_nm": float(spec.resistance_nm)} if mode == "resistive" and spec.resistance_nm else {}

    def factory() -> Any:
        return mode_controller(mode, plant, guidance=guidance, repetition=(first_rep, period), held=held, **extra)

    n = int(min(20_000, max(500, traj.duration * 50)))
    qq = traj.evaluate(np.linspace(0.0, traj.duration, n))[0]
    leg = LegDynamics(leg_segments(plant.body, plant.patient))
    weight = np.abs(np.array([leg.gravity_vector(q) for q in qq])).max(axis=0)
    limit = weight + np.asarray(settings.interaction_margin_nm, dtype=float)
    patient = ActivePatient(strength_pct=float(spec.patient_strength_pct), fatigue=bool(spec.patient_fatigue))
    sensor = TorqueSensor(limit_nm=limit)
    ctrl = factory()
    stability: dict[str, Any] = {"checked": False}
    if check and patient.strength > 0:
        rep = check_coupled_stability(ctrl, plant, patient, control_rate=control_rate,
                                      q0=clinical_deg_to_joint(rest_clin), reference=traj, sensor=sensor)
        stability = {"checked": True, "stable": bool(rep), "growth_rate": float(rep.growth_rate),
                     "message": "" if rep else f"remedy: {rep.remedy}", "source": "core.coupled_stability"}
        if not rep:
            field_ = "guidance_pct" if mode in GUIDED_MODES else "patient_strength_pct"
            raise FieldError(field_, f"With the simulated patient at {spec.patient_strength_pct:g} % effort, the "
                             f"robot and the leg would oscillate together in {label.lower()} mode (the coupled check "
                             f"finds a growth of {rep.growth_rate:.2g} per second); remedy: {rep.remedy}",
                             source="core.coupled_stability")
    derived = {"mode": mode, "guidance_pct": guidance * 100.0 if mode in GUIDED_MODES else None,
               "resistance_nm": spec.resistance_nm if mode == "resistive" else None,
               "patient_strength_pct": float(spec.patient_strength_pct), "patient_fatigue": bool(spec.patient_fatigue),
               "interaction_limit_nm": {j: round(float(v), 2) for j, v in zip(JOINTS, limit)},
               "held_joints": [j for j, h in zip(JOINTS, held) if h], "law": ctrl.describe()}
    return {"make_mode": factory, "active_patient": patient, "sensor": sensor, "stability": stability,
            "derived": derived}


def stability_report(controller: Any, plant: Any, dt: float, control_rate: float | None,
                     reference: Trajectory | None = None) -> dict[str, Any]:
    """``core.stability.check_stability`` as a JSON-friendly dict."""
    try:
        rep = check_stability(controller, plant, dt=dt, control_rate=control_rate, reference=reference)
    except (TypeError, ValueError) as exc:
        return {"checked": True, "stable": False, "message": str(exc)}
    out: dict[str, Any] = {"checked": True, "stable": bool(rep.stable), "message": str(rep.message)}
    if math.isfinite(rep.spectral_radius):
        out["spectral_radius"] = float(rep.spectral_radius)
    return out


def feasibility_report(plant: Any, reference: Trajectory, duration: float) -> dict[str, Any]:
    """``core.feasibility.check_feasibility`` as a JSON-friendly dict."""
    rep = check_feasibility(plant, reference, duration)
    return {"checked": True, "feasible": bool(rep.feasible), "message": str(rep.message),
            "required_peak_nm": [round(float(x), 3) for x in rep.required_peak]}
