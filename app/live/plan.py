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

from app.errors import FieldError, FieldErrors
from app.api.schemas import PrescriptionCreate
from app.settings import Settings
from app.vocabulary import CLINICAL_LABELS, CONTROLLER_LABELS, EXERCISE_LABELS, MODE_LABELS, MOTIONS
from core.brakes import HoldingBrakes
from core.clinical import (
    CLINICAL_NAMES,
    CLINICAL_NORMS_DEG,
    HARDWARE_LIMITS_DEG,
    JOINTS,
    clinical_deg_to_joint,
    joint_to_clinical_deg,
)
from core.feasibility import check_feasibility
from core.interaction import GUIDED_MODES, PATIENT_MOVES
from core.safety import VELOCITY_TRIP_FACTOR, SafetyError, SafetyLimits, combine_rom
from core.stability import check_stability
from core.trajectory import Gait, LeadInThen, MinimumJerk, RomCycle, TimeShift, Trajectory

JOINT_FIELDS = CLINICAL_NAMES
SINGLE = {"hip_rom": 0, "knee_rom": 1, "ankle_rom": 2}
DEFAULT_PERIOD_S = {"rom": 8.0, "gait": 6.0}
#: The meaning of a new prescription's fields (the module docstring).
SPEC_VERSION = 2
#: Minimum-jerk peak speed is 1.875 x (range / move time).
MJ_PEAK = 1.875
#: Time the leg is held at the final pose before a session completes [s].
SETTLE_S = 1.0
#: Version 2: the move from rest to the start of the range peaks at no more than this share of the speed limit.
LEAD_IN_SPEED_SHARE = 0.5
#: The shortest and longest motion of one cycle [s].
PERIOD_RANGE_S = (0.5, 600.0)
#: A therapy mode's control rate when neither the prescription nor the plant gives one [Hz].
MODE_CONTROL_RATE_HZ = 1000.0


def patient_rom_deg(patient: Any) -> np.ndarray:
    """A patient's assessed limits as (3, 2) clinical degrees."""
    return np.array(
        [[getattr(patient, f"{j}_min_deg"), getattr(patient, f"{j}_max_deg")] for j in JOINT_FIELDS], dtype=float
    )


def default_patient_limits() -> dict[str, float]:
    """Clinical norms as the default assessed limits."""
    out = {}
    for i, j in enumerate(JOINT_FIELDS):
        out[f"{j}_min_deg"] = float(CLINICAL_NORMS_DEG[i, 0])
        out[f"{j}_max_deg"] = float(CLINICAL_NORMS_DEG[i, 1])
    return out


def check_patient_limits(values: dict[str, float]) -> None:
    """Assessed limits must be ordered (min < max); raises :class:`FieldError`."""
    errors = FieldErrors()
    for j in JOINT_FIELDS:
        lo, hi = values[f"{j}_min_deg"], values[f"{j}_max_deg"]
        if not lo < hi:
            errors.add(
                f"{j}_max_deg",
                f"{CLINICAL_LABELS[j]}: the assessed maximum ({hi:g}°) must be above the assessed minimum ({lo:g}°)",
                limit=lo,
            )
    errors.raise_any()


@dataclass
class SessionPlan:
    """Everything a session run needs, built from a validated prescription."""

    trajectory: Trajectory
    duration: float  #: end of the planned motion [s]
    period: float  #: one cycle, pauses included [s]
    lead_in: float  #: time before the first cycle (warm-up or repetition) starts [s]
    cycles: int  #: the prescribed repetitions (warm-up cycles of version 2 excluded)
    q0: np.ndarray  #: start pose (rad)
    plant: Any
    make_controller: Callable[[], Any]
    controller_name: str
    control_rate: float | None  #: None = continuous-time control
    dt: float
    limits: SafetyLimits
    visited_deg: np.ndarray  #: (3, 2) range the plan visits
    peak_speed_deg_s: np.ndarray
    derived: dict[str, Any] = field(default_factory=dict)
    warmup: float = 0.0  #: time of the warm-up cycles before the repetitions (version 2) [s]
    #: the patient's assessed limits, (3, 2) clinical degrees: the summary flags any motion beyond them
    assessed_deg: np.ndarray | None = None
    mode: str = "passive"  #: the therapy mode (core.interaction.MODES)
    #: the therapy mode's law (``None`` in passive mode)
    make_mode: Callable[[], Any] | None = None
    active_patient: Any = None  #: core.active_patient.ActivePatient (a therapy mode)
    sensor: Any = None  #: core.active_patient.TorqueSensor with the interaction-torque limit

    @property
    def exercise_start(self) -> float:
        """When the first prescribed repetition starts [s of exercise time]."""
        return self.lead_in + self.warmup

    def make_sim(self, *, seed: int = 0, record_every: int | None = None) -> Any:
        """The live engine of this plan: ``core.simulate.LiveSimulation`` in passive mode,
        ``core.interaction.LiveInteraction`` (the same advance / coast interface) in a therapy mode."""
        if self.make_mode is None:
            from core.simulate import LiveSimulation

            return LiveSimulation(
                self.make_controller(),
                self.trajectory,
                plant=self.plant,
                dt=self.dt,
                control_rate=self.control_rate,
                q0=self.q0,
                seed=seed,
                record_every=record_every,
                limits=self.limits.to_kernel(),
            )
        from core.interaction import LiveInteraction

        return LiveInteraction(
            self.make_mode(),
            self.trajectory,
            replace(self.active_patient, seed=seed),
            plant=self.plant,
            sensor=self.sensor,
            dt=self.dt,
            control_rate=self.control_rate,
            q0=self.q0,
            seed=seed,
            record_every=record_every,
            limits=self.limits.to_kernel(),
        )

    def repetitions_done(self, t_traj: float) -> int:
        """Completed prescribed repetitions after ``t_traj`` seconds of exercise time."""
        start = self.lead_in + self.warmup
        if t_traj <= start:
            return 0
        return int(min(self.cycles, math.floor((t_traj - start) / self.period + 1e-9)))


def _allowed(patient_rom: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[list[str]], list[list[str]]]:
    """Tightest (lo, hi) per joint over patient, norms, hardware, and which source set it."""
    sources = [
        ("the patient's assessed limit", patient_rom),
        ("the clinical norm", CLINICAL_NORMS_DEG),
        ("the hardware limit", HARDWARE_LIMITS_DEG),
    ]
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
class _Box:
    """The clinical range a prescription may use (the patient's assessed limits ∩ the clinical norms ∩ the
    hardware stops), per joint, which of them sets each bound, and the rest pose [clinical deg]."""

    assessed: np.ndarray  #: (3, 2) the patient's assessed limits
    lo: np.ndarray
    hi: np.ndarray
    lo_src: list[list[str]]
    hi_src: list[list[str]]
    rest: np.ndarray  #: where a session starts: clinical zero, within the range

    @classmethod
    def of(cls, patient: Any) -> "_Box":
        assessed = patient_rom_deg(patient)
        lo, hi, lo_src, hi_src = _allowed(assessed)
        return cls(assessed, lo, hi, lo_src, hi_src, np.clip(np.zeros(3), lo, hi))


@dataclass
class _Ranges:
    """Each joint's range [clinical deg]: the prescribed one, or the rest pose for a joint that does not move."""

    low: np.ndarray
    high: np.ndarray
    given: list[int]  #: the joints whose range the prescription gives


@dataclass
class _Timing:
    """The pace of one cycle [s], and where the cycle starts [clinical deg]."""

    period: float  #: one cycle, pauses included
    motion: float  #: the motion of one cycle, out and back
    hold_high: float  #: the pause at the flexion end
    hold_low: float  #: the pause at the extension end
    start: np.ndarray
    pace_field: str  #: the field that gave the pace (named by a pace or speed error)


@dataclass
class _Length:
    """How long the session runs [s] and how many prescribed repetitions it holds."""

    lead: float  #: the move from the rest pose to the start of the first cycle
    cycles: int
    warmup: float  #: the warm-up cycles before the repetitions (version 2)
    total: float


@dataclass
class _Control:
    """The plant, the control rate and the passive motion's controller of a plan."""

    scenario: Any
    plant: Any
    dt: float
    control_rate: float | None
    make_controller: Callable[[], Any]
    controller: Any
    label: str  #: the controller's name in words
    feasibility: dict[str, Any]


def build_plan(
    spec: PrescriptionCreate, patient: Any, settings: Settings, *, check_stability: bool = True
) -> SessionPlan:
    """Validate ``spec`` for ``patient`` and build the core objects; raises :class:`FieldError`.

    The phases, in the order their errors are raised: the ranges and the fields that must go together (all
    their errors at once), the pace, the length, the planned speed, the plant and the controller (control
    rate, therapy-mode fields, feasibility, gains), the stability check; then the safety limits."""
    box = _Box.of(patient)
    _check_placeable(box)
    errors = FieldErrors()
    ranges = _ranges(spec, box, errors)
    _check_fields(spec, errors)
    errors.raise_any()

    kind, v2 = spec.exercise_type, spec.spec_version >= 2
    speed_limit = (
        settings.max_speed_deg_s
        if spec.max_speed_deg_s is None
        else min(settings.max_speed_deg_s, spec.max_speed_deg_s)
    )
    timing = _pace(spec, ranges, box, speed_limit)
    length = _length(spec, timing, box, speed_limit, settings)
    q_rest = clinical_deg_to_joint(box.rest)
    traj, lead = _trajectory(spec, ranges, timing, length, q_rest)
    period, warmup_s, total = timing.period, length.warmup, length.total
    peak, visited = _check_speed(spec, traj, total, box, speed_limit, timing.pace_field, settings)

    control = _control(spec, patient, settings, traj, min(total, lead + warmup_s + (spec.warmup_cycles + 2) * period))
    #: the joints the exercise does not move (a therapy mode's law holds them at the plan)
    held = [False] * 3 if kind == "gait" else [i not in ranges.given for i in range(3)]
    stability, mode_parts = _stability(
        spec, control, traj, lead + warmup_s, period, box, held, settings, check_stability
    )
    limits = _limits(spec, visited, box, held, speed_limit, settings)

    therapy = spec.mode != "passive"
    derived = {
        "spec_version": spec.spec_version,
        "period_s": period,
        "motion_period_s": timing.motion,
        "hold_flexion_s": timing.hold_high,
        "hold_extension_s": timing.hold_low,
        "cycles": length.cycles,
        "warmup_cycles": int(spec.warmup_cycles) if (v2 and kind != "gait") else 0,
        "warmup_s": warmup_s,
        "lead_in_s": lead,
        "exercise_start_s": lead + warmup_s,
        "duration_s": total,
        "start_pose_deg": [float(x) for x in box.rest],
        "visited_deg": visited.round(3).tolist(),
        "peak_speed_deg_s": peak.round(3).tolist(),
        "speed_limit_deg_s": speed_limit,
        "control_rate_hz": control.control_rate,
        "dt_s": control.dt,
        "safety": limits.as_dict(),
        "stability": stability,
        "feasibility": control.feasibility,
        "scenario": {"name": control.scenario.name, "description": control.scenario.description},
        "mode": spec.mode,
        **({"therapy": mode_parts.pop("derived")} if therapy else {}),
    }
    return SessionPlan(
        trajectory=traj,
        duration=total,
        period=period,
        lead_in=lead,
        cycles=length.cycles,
        q0=q_rest,
        plant=control.plant,
        make_controller=control.make_controller,
        controller_name=spec.controller,
        control_rate=control.control_rate,
        dt=control.dt,
        limits=limits,
        visited_deg=visited,
        peak_speed_deg_s=peak,
        derived=derived,
        warmup=warmup_s,
        assessed_deg=box.assessed,
        mode=spec.mode,
        **mode_parts,
    )


def _check_placeable(box: _Box) -> None:
    """Every joint needs a place to be, moved or held: a patient whose assessed range has no part within the
    clinical norm and the hardware stops cannot be placed there (the rest pose, clipped into an empty range,
    was outside it, and a hip exercise held the knee there)."""
    for i in np.flatnonzero(box.lo > box.hi):
        label = CLINICAL_LABELS[JOINT_FIELDS[i]].lower()
        a, b = box.assessed[i]
        lo = max(CLINICAL_NORMS_DEG[i, 0], HARDWARE_LIMITS_DEG[i, 0])
        hi = min(CLINICAL_NORMS_DEG[i, 1], HARDWARE_LIMITS_DEG[i, 1])
        raise FieldError(
            "patient_id",
            f"The patient's assessed {label} range ({a:g}° to {b:g}°) has no part within the clinical norm "
            f"and the hardware limits ({lo:g}° to {hi:g}°): the robot cannot hold the {label} there. Check "
            f"the patient's assessment",
            source="the patient's assessed limit",
        )


def _ranges(spec: PrescriptionCreate, box: _Box, errors: FieldErrors) -> _Ranges:
    """Which joints move, and their ranges: given, ordered and within ``box`` (errors into ``errors``)."""
    kind = spec.exercise_type
    moving = [SINGLE[kind]] if kind in SINGLE else ([0, 1, 2] if kind == "combined" else [])
    low = box.rest.copy()
    high = box.rest.copy()
    given: list[int] = []
    for i in moving:
        j = JOINT_FIELDS[i]
        label = CLINICAL_LABELS[j]
        a, b = getattr(spec, f"{j}_min_deg"), getattr(spec, f"{j}_max_deg")
        if a is None and b is None and kind == "combined":
            continue
        if a is None or b is None:
            errors.add(
                f"{j}_min_deg" if a is None else f"{j}_max_deg",
                f"{EXERCISE_LABELS[kind]} needs where the {label.lower()} range starts and where it ends",
            )
            continue
        given.append(i)
        if not a < b:
            errors.add(
                f"{j}_max_deg",
                f"{label}: the range must end above where it starts (from {a:g}° to {b:g}° given)",
                limit=a,
            )
            continue
        lo, hi = box.lo[i], box.hi[i]
        if a < lo:
            errors.add(
                f"{j}_min_deg",
                f"{label} from {a:g}° is below {' and '.join(box.lo_src[i])} of {lo:g}° "
                f"({JOINTS[i]} {MOTIONS[JOINTS[i]][0]}): start at {lo:g}° or more",
                limit=float(lo),
                source=box.lo_src[i][0],
            )
        if b > hi:
            errors.add(
                f"{j}_max_deg",
                f"{label} to {b:g}° is above {' and '.join(box.hi_src[i])} of {hi:g}°: end at {hi:g}° or less",
                limit=float(hi),
                source=box.hi_src[i][0],
            )
        low[i], high[i] = a, b
    if kind == "combined" and not given and not errors:
        errors.add("hip_flexion_min_deg", "The combined cycle needs at least one joint's range")
    return _Ranges(low, high, given)


def _pace_fields(spec: PrescriptionCreate) -> list[str]:
    """The pace fields the prescription gives (one at most is valid)."""
    return [f for f in ("period_s", "speed_deg_s", "speed_percent") if getattr(spec, f) is not None]


def _check_fields(spec: PrescriptionCreate, errors: FieldErrors) -> None:
    """The fields that exclude one another, or that the exercise or the format version does not take."""
    v2 = spec.spec_version >= 2
    if spec.exercise_type == "gait":
        for j in JOINT_FIELDS:
            for s in ("min", "max"):
                if getattr(spec, f"{j}_{s}_deg") is not None:
                    errors.add(
                        f"{j}_{s}_deg", "The gait pattern takes no joint ranges: set its size with the gait scale"
                    )
    paces = _pace_fields(spec)
    if len(paces) > 1:
        errors.add(paces[-1], "Give one pace only: the cycle time, the peak speed or the speed as % of the limit")
    if spec.repetitions is not None and spec.duration_s is not None:
        errors.add("duration_s", "Give either the number of repetitions or the duration, not both")
    if v2 and spec.hold_s:
        errors.add(
            "hold_s",
            "This prescription format sets a pause at each end, added to the cycle: use the pause "
            "at the flexion end and the pause at the extension end instead",
            limit=0,
        )
    if not v2:
        for f in ("hold_flexion_s", "hold_extension_s", "speed_percent"):
            if getattr(spec, f):
                errors.add(
                    f,
                    "Pauses at each end and the speed as % of the limit belong to the current "
                    "prescription format (version 2), not to version 1",
                    limit=0,
                )


def _pace(spec: PrescriptionCreate, ranges: _Ranges, box: _Box, speed_limit: float) -> _Timing:
    """One cycle's timing from the pace given (the cycle time, the peak speed, the speed as % of
    ``speed_limit``, or the default) and its bounds (``PERIOD_RANGE_S``)."""
    v2 = spec.spec_version >= 2
    pct_speed = None if spec.speed_percent is None else float(spec.speed_percent) / 100.0 * speed_limit
    paces = _pace_fields(spec)
    pace_field = paces[0] if paces else "period_s"
    if spec.exercise_type == "gait":
        timing = _gait_pace(spec, box, pct_speed, pace_field)
    else:
        timing = _rom_pace(spec, ranges, pct_speed, pace_field)
    lo_p, hi_p = PERIOD_RANGE_S
    one = timing.motion if v2 else timing.period
    if not (lo_p <= one <= hi_p):
        what = "the motion of one cycle (out and back)" if v2 else "one cycle"
        raise FieldError(
            pace_field,
            f"At this pace {what} would take {one:.3g} s: it must take between {lo_p:g} and {hi_p:g} s",
            limit=[lo_p, hi_p],
        )
    return timing


def _gait_pace(spec: PrescriptionCreate, box: _Box, pct_speed: float | None, pace_field: str) -> _Timing:
    """The gait pattern's cycle; the pattern at ``gait_scale`` must stay within ``box``."""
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
        bad = next(f for f in ("hold_s", "hold_flexion_s", "hold_extension_s") if getattr(spec, f))
        raise FieldError(bad, "The gait pattern has no pauses at the ends of a range: set the pauses to 0 s", limit=0)
    if spec.spec_version >= 2 and spec.warmup_cycles:
        raise FieldError("warmup_cycles", "The gait pattern has no warm-up cycles: set them to 0", limit=0)
    errors = FieldErrors()
    vis = np.stack([clin_g.min(axis=0), clin_g.max(axis=0)], axis=1)
    for i in range(3):
        if vis[i, 0] < box.lo[i] - 1e-9 or vis[i, 1] > box.hi[i] + 1e-9:
            below = vis[i, 0] < box.lo[i]
            lim = box.lo[i] if below else box.hi[i]
            src = box.lo_src[i][0] if below else box.hi_src[i][0]
            reach = vis[i, 0] if below else vis[i, 1]
            errors.add(
                "gait_scale",
                f"At scale {spec.gait_scale:g} the gait pattern takes "
                f"{CLINICAL_LABELS[CLINICAL_NAMES[i]].lower()} to {reach:.1f}°, beyond {src} of {lim:g}°: "
                "choose a smaller gait scale",
                limit=float(lim),
                source=src,
            )
    errors.raise_any()
    return _Timing(period=period, motion=period, hold_high=0.0, hold_low=0.0, start=clin_g[0], pace_field=pace_field)


def _rom_pace(spec: PrescriptionCreate, ranges: _Ranges, pct_speed: float | None, pace_field: str) -> _Timing:
    """A range-of-motion cycle: out and back in minimum-jerk moves, with the pauses at the ends (added to the
    cycle time in version 2, within it in version 1)."""
    v2 = spec.spec_version >= 2
    rng = float(np.abs(ranges.high - ranges.low).max())
    hold_high = float(spec.hold_flexion_s) if v2 else float(spec.hold_s)
    hold_low = float(spec.hold_extension_s) if v2 else float(spec.hold_s)
    if spec.period_s is not None:
        move = float(spec.period_s) / 2.0 - (0.0 if v2 else float(spec.hold_s))
    elif spec.speed_deg_s is not None or pct_speed is not None:
        move = MJ_PEAK * rng / float(spec.speed_deg_s if spec.speed_deg_s is not None else pct_speed)
    else:
        move = DEFAULT_PERIOD_S["rom"] / 2.0 - (0.0 if v2 else float(spec.hold_s))
    period = 2.0 * move + hold_high + hold_low
    if not v2 and move <= 0:
        raise FieldError(
            "hold_s",
            f"The pause at each end ({spec.hold_s:g} s) must be shorter than half the cycle ({period / 2:g} s)",
            limit=period / 2,
        )
    return _Timing(
        period=period,
        motion=2.0 * move,
        hold_high=hold_high,
        hold_low=hold_low,
        start=ranges.low,
        pace_field=pace_field,
    )


def _length(spec: PrescriptionCreate, timing: _Timing, box: _Box, speed_limit: float, settings: Settings) -> _Length:
    """The lead-in from rest, the repetitions (given, or as many as fit the duration), the warm-up, and the
    whole session's length (at most ``REHAB_MAX_SESSION_S``)."""
    v2 = spec.spec_version >= 2
    period = timing.period
    if np.allclose(clinical_deg_to_joint(box.rest), clinical_deg_to_joint(timing.start)):
        lead = 0.0
    elif v2:
        dist = float(np.abs(timing.start - box.rest).max())
        lead = max(2.0, timing.motion / 2, MJ_PEAK * dist / (LEAD_IN_SPEED_SHARE * speed_limit))
    else:
        lead = max(2.0, period / 2)
    if spec.repetitions is not None:
        cycles = int(spec.repetitions)
    elif spec.duration_s is not None:
        cycles = max(1, int(math.floor((float(spec.duration_s) - (0.0 if v2 else lead)) / period)))
    else:
        raise FieldError("repetitions", "Give the number of repetitions or the duration")
    warmup_s = spec.warmup_cycles * period if v2 and spec.exercise_type != "gait" else 0.0
    total = lead + warmup_s + cycles * period
    if total > settings.max_session_s:
        raise FieldError(
            "duration_s" if spec.duration_s is not None else "repetitions",
            f"The session would last {_minsec(total)}, above the longest session allowed "
            f"({_minsec(settings.max_session_s)}): prescribe fewer repetitions or a shorter duration",
            limit=settings.max_session_s,
        )
    return _Length(lead=lead, cycles=cycles, warmup=warmup_s, total=total)


def _trajectory(
    spec: PrescriptionCreate, ranges: _Ranges, timing: _Timing, length: _Length, q_rest: np.ndarray
) -> tuple[Trajectory, float]:
    """The reference and its lead-in [s] (a version-1 cycle that starts at rest has none)."""
    lead, total, period = length.lead, length.total, timing.period
    if spec.exercise_type == "gait":
        gait = Gait(period=period, scale=spec.gait_scale)
        if lead > 0:
            return LeadInThen(MinimumJerk(q_rest, clinical_deg_to_joint(timing.start), lead), gait, total), lead
        shifted = TimeShift(gait, 0.0)
        shifted.duration = total
        return shifted, lead
    low, high = clinical_deg_to_joint(ranges.low), clinical_deg_to_joint(ranges.high)
    if spec.spec_version >= 2:
        # the warm-up cycles come first, then the prescribed repetitions at the full range
        return RomCycle(
            low,
            high,
            period,
            cycles=spec.warmup_cycles + length.cycles,
            warmup_cycles=spec.warmup_cycles,
            start=q_rest,
            lead_in=lead,
            hold_high=timing.hold_high,
            hold_low=timing.hold_low,
        ), lead
    traj = RomCycle(
        low,
        high,
        period,
        cycles=length.cycles,
        hold=float(spec.hold_s),
        warmup_cycles=spec.warmup_cycles,
        start=q_rest,
        lead_in=lead,
    )
    # RomCycle only adds the lead-in when the start differs from the low pose.
    return traj, (0.0 if np.allclose(q_rest, low) else lead)


def _check_speed(
    spec: PrescriptionCreate,
    traj: Trajectory,
    total: float,
    box: _Box,
    speed_limit: float,
    pace_field: str,
    settings: Settings,
) -> tuple[np.ndarray, np.ndarray]:
    """The plan's peak joint speeds [deg/s] (at most ``speed_limit``) and the (3, 2) clinical range it
    visits, rest pose included."""
    n = int(min(200_000, max(2000, total * 200)))
    tt = np.linspace(0.0, total, n)
    qq, qqd, _ = traj.evaluate(tt)
    peak = np.degrees(np.abs(qqd)).max(axis=0)
    clin = joint_to_clinical_deg(qq)
    visited = np.stack([np.minimum(clin.min(axis=0), box.rest), np.maximum(clin.max(axis=0), box.rest)], axis=1)
    if peak.max() > speed_limit + 1e-9:
        i = int(np.argmax(peak))
        src = (
            "the prescription's own speed limit"
            if (spec.max_speed_deg_s is not None and spec.max_speed_deg_s < settings.max_speed_deg_s)
            else "the speed limit"
        )
        remedy = "lower the peak speed" if pace_field != "period_s" else "lengthen the cycle time"
        raise FieldError(
            pace_field,
            f"The planned peak {CLINICAL_LABELS[CLINICAL_NAMES[i]].lower()} speed is "
            f"{peak[i]:.1f} °/s, which exceeds {src} of {speed_limit:g} °/s: {remedy}",
            limit=float(speed_limit),
            source=src,
        )
    return peak, visited


def _control(
    spec: PrescriptionCreate, patient: Any, settings: Settings, traj: Trajectory, feasibility_s: float
) -> _Control:
    """The simulated plant (with the device's holding brakes), the control rate, the therapy-mode fields,
    the motion's feasibility over its first ``feasibility_s`` seconds and the passive motion's controller."""
    scen = make_scenario(spec.plant, patient)
    # the device has power-off holding brakes at its joints whatever plant is simulated: they act after a
    # drive cut only (core.brakes), so the closed loop and its checks are the scenario's
    plant = replace(scen.plant, brakes=scen.plant.brakes or HoldingBrakes())
    dt = settings.dt_s
    control_rate = _control_rate(spec, scen.control_rate, plant, dt)
    _check_mode_fields(spec)
    feas = feasibility_report(plant, traj, feasibility_s)
    if feas.get("feasible") is False:
        raise FieldError(
            "plant",
            f"The simulated {spec.plant} robot cannot carry this motion: {feas['message']}",
            source="core.feasibility",
        )
    gains = spec.gains or None
    name = CONTROLLER_LABELS.get(spec.controller, spec.controller)

    def factory() -> Any:
        return scen.controller(spec.controller, gains)

    try:
        ctrl = factory()
    except (TypeError, ValueError) as exc:
        raise FieldError("gains", f"These gains do not fit the {name} controller: {exc}") from None
    return _Control(
        scenario=scen,
        plant=plant,
        dt=dt,
        control_rate=control_rate,
        make_controller=factory,
        controller=ctrl,
        label=name,
        feasibility=feas,
    )


def _control_rate(spec: PrescriptionCreate, scenario_rate: float | None, plant: Any, dt: float) -> float | None:
    """The prescription's control rate, else the scenario's: a whole number of steps of ``dt``; a plant with
    encoders needs one; a therapy mode samples its law (``MODE_CONTROL_RATE_HZ``). ``None``: continuous time."""
    control_rate = float(spec.control_rate_hz) if spec.control_rate_hz is not None else scenario_rate
    if control_rate is not None:
        ratio = 1.0 / (control_rate * dt)
        if abs(ratio - round(ratio)) > 1e-6 * ratio or round(ratio) < 1:
            raise FieldError(
                "control_rate_hz",
                f"The control period 1/{control_rate:g} s must be a whole number "
                f"of integration steps of {dt * 1000:g} ms (e.g. {1 / dt:g}, {1 / (2 * dt):g} or "
                f"{1 / (4 * dt):g} Hz)",
                limit=1 / dt,
            )
    elif plant.encoder is not None:
        raise FieldError("control_rate_hz", f"The simulated {spec.plant} plant reads encoders: give a control rate")
    if spec.mode != "passive" and control_rate is None:
        control_rate = MODE_CONTROL_RATE_HZ  # the therapy modes read a torque sensor: a sampled law
    return control_rate


def _stability(
    spec: PrescriptionCreate,
    control: _Control,
    traj: Trajectory,
    first_rep: float,
    period: float,
    box: _Box,
    held: list[bool],
    settings: Settings,
    check: bool,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The stability check (``check``), and a therapy mode's parts for :class:`SessionPlan` (:func:`_mode_parts`;
    empty in passive mode): the passive controller's check rejects naming the gains or the control rate."""
    if spec.mode != "passive":
        mode_parts = _mode_parts(
            spec, control.plant, traj, first_rep, period, control.control_rate, box.rest, held, settings, check
        )
        return mode_parts.pop("stability"), mode_parts
    stability: dict[str, Any] = {"checked": False}
    if check:
        stability = stability_report(control.controller, control.plant, control.dt, control.control_rate, traj)
        if stability.get("stable") is False:
            rate = "in continuous time" if control.control_rate is None else f"at {control.control_rate:g} Hz"
            raise FieldError(
                "gains" if spec.gains else "control_rate_hz",
                f"The stability check rejects the {control.label} controller with these gains {rate}: "
                f"{stability.get('message', '')}",
                source="core.stability",
            )
    return stability, {}


def _limits(
    spec: PrescriptionCreate, visited: np.ndarray, box: _Box, held: list[bool], speed_limit: float, settings: Settings
) -> SafetyLimits:
    """The safety supervisor's limits: the range the plan visits with a margin, within the assessed limits and
    the hardware stops; the velocity trip above the speed limit; the torque and tracking-error limits."""
    span = visited.copy()
    if spec.mode in PATIENT_MOVES:
        # where the patient moves the leg himself the plan is his cue, not the robot's path: he may go past
        # it, as far as his assessed limits (the ROM trip is then at those, within the assessment tolerance)
        free = ~np.array(held)
        span[free] = np.stack(
            [np.minimum(visited[free, 0], box.assessed[free, 0]), np.maximum(visited[free, 1], box.assessed[free, 1])],
            axis=1,
        )
    try:
        rom = combine_rom(
            span, box.assessed, HARDWARE_LIMITS_DEG, settings.rom_margin_deg, settings.patient_tolerance_deg
        )
    except SafetyError as exc:  # pragma: no cover - ranges were validated above
        raise FieldError("exercise_type", str(exc)) from None
    e_max = np.full(3, np.radians(settings.max_tracking_error_deg))
    if spec.mode in PATIENT_MOVES:
        # the robot does not move these joints along the plan, the patient does, as far as he can: his
        # distance from the plan is the measure, not a fault (the ROM, speed and interaction limits guard)
        e_max[~np.array(held)] = np.inf
    return SafetyLimits.from_clinical(
        rom, qd_max=np.radians(speed_limit * VELOCITY_TRIP_FACTOR), tau_max=settings.max_torque_nm, e_max=e_max
    )


def _check_mode_fields(spec: PrescriptionCreate) -> None:
    """The therapy-mode fields that fit ``spec.mode`` (raises :class:`FieldError` naming each that does not)."""
    errors = FieldErrors()
    mode, label = spec.mode, MODE_LABELS[spec.mode]
    if mode == "passive":
        if spec.patient_strength_pct > 0:
            errors.add(
                "patient_strength_pct",
                "In passive mode the robot moves the leg for the patient, who does "
                "not take part: set the patient's effort to 0 %, or choose a mode in which the patient takes "
                "part",
                limit=0,
            )
    elif spec.gains:
        errors.add("gains", f"The gains belong to the passive motion's controller; {label.lower()} mode sets its own")
    if spec.guidance_pct is not None and mode not in GUIDED_MODES:
        errors.add(
            "guidance_pct", f"{label} gives no guidance to set: guidance is for assist as needed and active assist"
        )
    if spec.resistance_nm is not None and mode != "resistive":
        errors.add("resistance_nm", f"{label} has no resistance to set: the resistance is for resistive mode")
    if mode in PATIENT_MOVES and spec.patient_strength_pct <= 0:
        errors.add(
            "patient_strength_pct",
            f"In {label.lower()} mode the robot does not move the leg along the "
            "plan: the simulated patient needs some effort (above 0 %)",
            limit=0,
        )
    if spec.patient_fatigue and spec.patient_strength_pct <= 0:
        errors.add(
            "patient_fatigue",
            "A passive leg (effort 0 %) cannot tire: give the simulated patient some effort or switch fatigue off",
        )
    errors.raise_any()


def _mode_parts(
    spec: PrescriptionCreate,
    plant: Any,
    traj: Trajectory,
    first_rep: float,
    period: float,
    control_rate: float,
    rest_clin: np.ndarray,
    held: list[bool],
    settings: Settings,
    check: bool,
) -> dict[str, Any]:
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
        raise FieldError(
            "plant",
            f"The simulated {spec.plant} plant models stiction, which {label.lower()} does "
            "not simulate: choose another plant",
        )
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
        rep = check_coupled_stability(
            ctrl,
            plant,
            patient,
            control_rate=control_rate,
            q0=clinical_deg_to_joint(rest_clin),
            reference=traj,
            sensor=sensor,
        )
        stability = {
            "checked": True,
            "stable": bool(rep),
            "growth_rate": float(rep.growth_rate),
            "message": "" if rep else f"remedy: {rep.remedy}",
            "source": "core.coupled_stability",
        }
        if not rep:
            field_ = "guidance_pct" if mode in GUIDED_MODES else "patient_strength_pct"
            raise FieldError(
                field_,
                f"With the simulated patient at {spec.patient_strength_pct:g} % effort, the "
                f"robot and the leg would oscillate together in {label.lower()} mode (the coupled check "
                f"finds a growth of {rep.growth_rate:.2g} per second); remedy: {rep.remedy}",
                source="core.coupled_stability",
            )
    derived = {
        "mode": mode,
        "guidance_pct": guidance * 100.0 if mode in GUIDED_MODES else None,
        "resistance_nm": spec.resistance_nm if mode == "resistive" else None,
        "patient_strength_pct": float(spec.patient_strength_pct),
        "patient_fatigue": bool(spec.patient_fatigue),
        "interaction_limit_nm": {j: round(float(v), 2) for j, v in zip(JOINTS, limit)},
        "held_joints": [j for j, h in zip(JOINTS, held) if h],
        "law": ctrl.describe(),
    }
    return {
        "make_mode": factory,
        "active_patient": patient,
        "sensor": sensor,
        "stability": stability,
        "derived": derived,
    }


def stability_report(
    controller: Any, plant: Any, dt: float, control_rate: float | None, reference: Trajectory | None = None
) -> dict[str, Any]:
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
    return {
        "checked": True,
        "feasible": bool(rep.feasible),
        "message": str(rep.message),
        "required_peak_nm": [round(float(x), 3) for x in rep.required_peak],
    }
