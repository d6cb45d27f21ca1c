"""Safety supervisor of a passive-exercise session: pure logic, no I/O.

The supervisor decides *whether* the device must stop and *why*; the session
runner (``app.live.runner``) decides how to record it. Its pieces:

* :func:`combine_rom` - the software range-of-motion limits, the intersection
  of the prescription (widened by a tolerance band), the patient's assessed
  limits and the device's hardware stops, in clinical degrees.
* :class:`SafetyLimits` - joint-space limits (rad, rad/s, N m) on position,
  velocity, torque and tracking error; :meth:`SafetyLimits.to_kernel` turns
  them into the ``core.simulate.Limits`` the compiled loop checks at every
  control step.
* :class:`Supervisor` - checks recorded state (a second, vectorised line of
  defence after the kernel's own check), translates kernel trips, runs the
  watchdog, latches the emergency stop until an explicit :meth:`Supervisor.reset`,
  and gives the hold pose of a controlled stop.

Every trip is a :class:`Trip` with its cause, joint, time, value and limit,
which becomes a session event. Causes, in the order a sample is checked:
``non_finite``, ``position``, ``velocity``, ``torque``, ``tracking_error``;
plus ``watchdog`` (the control loop stopped keeping time) and
``emergency_stop`` (the operator).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from core.clinical import CLINICAL_NAMES, HARDWARE_LIMITS_DEG, JOINTS, clinical_limits_to_joint

NON_FINITE = "non_finite"
POSITION = "position"
VELOCITY = "velocity"
TORQUE = "torque"
TRACKING_ERROR = "tracking_error"
WATCHDOG = "watchdog"
EMERGENCY_STOP = "emergency_stop"
#: The therapy modes' torque sensor read more than its limit (``core.interaction``): the patient pushed
#: too hard against the robot, or the robot against him.
INTERACTION_TORQUE = "interaction_torque"

#: Every cause a trip can have.
CAUSES = (NON_FINITE, POSITION, VELOCITY, TORQUE, TRACKING_ERROR, WATCHDOG, EMERGENCY_STOP, INTERACTION_TORQUE)

#: Kernel trip codes (``core.kernels.TRIP_*``) -> cause names.
KERNEL_CODES = {1: NON_FINITE, 2: POSITION, 3: VELOCITY, 4: TORQUE, 5: TRACKING_ERROR}

#: Causes that a controlled stop can follow (the simulation is still sound);
#: after a non-finite state or an emergency stop the drive is cut at once.
CONTROLLED_STOP_CAUSES = (POSITION, VELOCITY, TORQUE, TRACKING_ERROR, WATCHDOG, INTERACTION_TORQUE)

#: Default tolerance band around the prescribed range [deg]: the leg may lag or
#: overshoot the plan by this much before the ROM limit trips.
DEFAULT_ROM_MARGIN_DEG = 5.0
#: A session's velocity trip sits this factor above its planning speed limit (the plan never asks for more than the
#: speed limit, so a trip means a motion nobody planned).
VELOCITY_TRIP_FACTOR = 1.25
#: Default tolerance on the patient's assessed limits [deg]: a goniometric
#: assessment is good to a few degrees, and an exercise that goes exactly to an
#: assessed limit must not trip on a fraction of a degree of overshoot.
DEFAULT_PATIENT_TOLERANCE_DEG = 2.0


class SafetyError(ValueError):
    """Limits that cannot be satisfied (e.g. an empty ROM intersection)."""


def _limits_array(value: Any, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3, 2):
        raise SafetyError(f"{name}: expected (min, max) for hip, knee, ankle, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise SafetyError(f"{name}: limits must be finite")
    if np.any(arr[:, 0] > arr[:, 1]):
        raise SafetyError(f"{name}: every min must be <= its max, got {arr.tolist()}")
    return arr


def combine_rom(
    prescription_deg: Any,
    patient_deg: Any,
    hardware_deg: Any = HARDWARE_LIMITS_DEG,
    margin_deg: float = DEFAULT_ROM_MARGIN_DEG,
    patient_tolerance_deg: float = DEFAULT_PATIENT_TOLERANCE_DEG,
) -> np.ndarray:
    """Software ROM limits in clinical degrees, shape (3, 2).

    ``(prescription widened by margin_deg) ∩ (patient widened by
    patient_tolerance_deg) ∩ hardware``. The prescription is the range the
    exercise visits (including its start pose); the margin lets the leg lag or
    overshoot slightly, never by more than the assessment tolerance beyond the
    patient's limits, and never beyond the hardware stops.

    Raises
    ------
    SafetyError
        If the intersection is empty for some joint.
    """
    pres = _limits_array(prescription_deg, "prescription")
    pat = _limits_array(patient_deg, "patient")
    hw = _limits_array(hardware_deg, "hardware")
    for name, v in (("margin_deg", margin_deg), ("patient_tolerance_deg", patient_tolerance_deg)):
        if not (math.isfinite(v) and v >= 0):
            raise SafetyError(f"{name}: must be finite and non-negative, got {v}")
    lo = np.maximum.reduce([pres[:, 0] - margin_deg, pat[:, 0] - patient_tolerance_deg, hw[:, 0]])
    hi = np.minimum.reduce([pres[:, 1] + margin_deg, pat[:, 1] + patient_tolerance_deg, hw[:, 1]])
    for i in range(3):
        if lo[i] > hi[i]:
            raise SafetyError(
                f"{CLINICAL_NAMES[i]}: empty range of motion: prescription {pres[i].tolist()}, "
                f"patient {pat[i].tolist()}, hardware {hw[i].tolist()}"
            )
    return np.stack([lo, hi], axis=1)


@dataclass(frozen=True)
class SafetyLimits:
    """Joint-space limits checked at every control step (``inf`` = unchecked).

    ``q_min``/``q_max`` [rad] in joint coordinates, ``qd_max`` [rad/s],
    ``tau_max`` [N m] (commanded torque), ``e_max`` [rad] (|q_d - q|).
    ``rom_deg`` keeps the clinical-degree ROM the position limits came from.
    """

    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    tau_max: np.ndarray
    e_max: np.ndarray
    rom_deg: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("q_min", "q_max", "qd_max", "tau_max", "e_max"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.ndim == 0:
                arr = np.full(3, float(arr))
            if arr.shape != (3,) or np.any(np.isnan(arr)):
                raise SafetyError(f"{name}: expected 3 numbers (hip, knee, ankle), got {arr.tolist()}")
            object.__setattr__(self, name, arr)
        if np.any(self.q_min > self.q_max):
            raise SafetyError("q_min: must be <= q_max for every joint")
        for name in ("qd_max", "tau_max", "e_max"):
            if np.any(getattr(self, name) <= 0):
                raise SafetyError(f"{name}: limits must be positive")

    @classmethod
    def from_clinical(
        cls, rom_deg: Any, *, qd_max: Any = np.inf, tau_max: Any = np.inf, e_max: Any = np.inf
    ) -> "SafetyLimits":
        """Limits from a clinical-degree ROM (3, 2) and SI velocity/torque/error limits."""
        rom = _limits_array(rom_deg, "rom_deg")
        qlim = clinical_limits_to_joint(rom)
        return cls(qlim[:, 0], qlim[:, 1], qd_max, tau_max, e_max, rom_deg=rom)

    @classmethod
    def unlimited(cls) -> "SafetyLimits":
        """No checks but the non-finite guard."""
        inf = np.full(3, np.inf)
        return cls(-inf, inf, inf, inf, inf)

    def relaxed(self, factor: float = 2.0) -> "SafetyLimits":
        """The same limits with velocity, torque and error widened by ``factor``.

        Used during a controlled stop, which must be allowed to brake harder
        than the exercise ran while position and the non-finite guard still hold.
        """
        return SafetyLimits(
            self.q_min,
            self.q_max,
            self.qd_max * factor,
            self.tau_max * factor,
            self.e_max * factor,
            rom_deg=self.rom_deg,
        )

    def to_kernel(self) -> Any:
        """``core.simulate.Limits`` for the compiled per-step check."""
        from core.simulate import Limits  # imported lazily: safety itself needs no simulator

        return Limits(
            q_min=self.q_min.copy(),
            q_max=self.q_max.copy(),
            qd_max=self.qd_max.copy(),
            tau_max=self.tau_max.copy(),
            e_max=self.e_max.copy(),
        )

    def as_dict(self) -> dict[str, list[float | None] | list[list[float]]]:
        """JSON-friendly form (``None`` for unchecked; ``rom_deg`` as (min, max) pairs)."""

        def clean(a: np.ndarray) -> list[float | None]:
            return [float(x) if np.isfinite(x) else None for x in a]

        out: dict[str, list[float | None] | list[list[float]]] = {
            k: clean(getattr(self, k)) for k in ("q_min", "q_max", "qd_max", "tau_max", "e_max")
        }
        if self.rom_deg is not None:
            out["rom_deg"] = [[float(a), float(b)] for a, b in self.rom_deg]
        return out


@dataclass(frozen=True)
class Trip:
    """One safety trip: why, where, when, what value against which limit."""

    cause: str
    t: float
    joint: int | None = None
    value: float | None = None
    limit: float | None = None
    detail: str = ""

    @property
    def joint_name(self) -> str | None:
        """``"hip"``, ``"knee"``, ``"ankle"`` or ``None``."""
        return JOINTS[self.joint] if self.joint is not None and 0 <= self.joint < 3 else None

    @property
    def message(self) -> str:
        """Human-readable description for the session log."""
        where = f" at the {self.joint_name}" if self.joint_name else ""
        what = ""
        if self.value is not None and self.limit is not None:
            what = f": {self.value:.4g} beyond limit {self.limit:.4g}"
        elif self.value is not None:
            what = f": {self.value:.4g}"
        extra = f" ({self.detail})" if self.detail else ""
        return f"{self.cause.replace('_', ' ')} trip{where} at t={self.t:.3f} s{what}{extra}"

    def as_event(self) -> dict[str, Any]:
        """Payload stored as the session event."""

        def fin(x: float | None) -> float | None:
            return float(x) if x is not None and math.isfinite(x) else None

        return {
            "cause": self.cause,
            "t": float(self.t),
            "joint": self.joint_name,
            "value": fin(self.value),
            "limit": fin(self.limit),
            "message": self.message,
        }


@dataclass
class Supervisor:
    """Per-session safety state machine.

    ``limits`` are the active limits; ``watchdog_s`` the longest the control
    loop may go without a heartbeat (wall-clock seconds) or fall behind the
    wall clock. After the first trip the supervisor stays tripped; an
    emergency stop is additionally *latched*: :meth:`reset` must be called
    explicitly, and nothing restarts on its own.
    """

    limits: SafetyLimits
    watchdog_s: float = 0.5
    tripped: Trip | None = None
    latched: bool = False
    history: list[Trip] = field(default_factory=list)

    # ------------------------------------------------------------------ checks
    def check(self, t: Any, q: Any, qd: Any, tau: Any, error: Any) -> Trip | None:
        """First limit violation in a block of samples, or ``None``.

        Arrays ``t`` (n,), ``q``/``qd``/``tau``/``error`` (n, 3); checked in
        time order, within a sample in the kernel's order (non-finite first,
        then per joint position, velocity, torque, tracking error).
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if t.size == 0:
            return None
        arrs = [np.asarray(a, dtype=float).reshape(t.size, 3) for a in (q, qd, tau, error)]
        q, qd, tau, err = arrs
        L = self.limits
        bad_nf = ~(np.isfinite(q) & np.isfinite(qd) & np.isfinite(tau)).all(axis=1)
        with np.errstate(invalid="ignore"):
            pos = (q < L.q_min) | (q > L.q_max)
            vel = np.abs(qd) > L.qd_max
            trq = np.abs(tau) > L.tau_max
            trk = np.abs(err) > L.e_max
        any_joint = pos | vel | trq | trk
        bad = bad_nf | any_joint.any(axis=1)
        if not bad.any():
            return None
        k = int(np.argmax(bad))
        if bad_nf[k]:
            row = ~(np.isfinite(q[k]) & np.isfinite(qd[k]) & np.isfinite(tau[k]))
            j = int(np.argmax(row))
            return Trip(NON_FINITE, float(t[k]), j, None, None, "non-finite state or torque")
        j = int(np.argmax(any_joint[k]))
        if pos[k, j]:
            lim = L.q_min[j] if q[k, j] < L.q_min[j] else L.q_max[j]
            return Trip(POSITION, float(t[k]), j, float(q[k, j]), float(lim), "joint angle [rad]")
        if vel[k, j]:
            return Trip(VELOCITY, float(t[k]), j, float(qd[k, j]), float(L.qd_max[j]), "joint velocity [rad/s]")
        if trq[k, j]:
            return Trip(TORQUE, float(t[k]), j, float(tau[k, j]), float(L.tau_max[j]), "commanded torque [N m]")
        return Trip(
            TRACKING_ERROR,
            float(t[k]),
            j,
            float(err[k, j]),
            float(L.e_max[j]),
            "tracking error [rad]: patient resisting or spasm",
        )

    def from_kernel(self, trip: Any, state: dict[str, np.ndarray] | None = None) -> Trip:
        """Translate a kernel trip (``cause``/``joint``/``t``/``value`` attributes) into a :class:`Trip`."""
        cause = getattr(trip, "cause", None)
        if isinstance(cause, (int, np.integer)):
            cause = KERNEL_CODES.get(int(cause), NON_FINITE)
        cause = str(cause).lower().replace("-", "_").replace(" ", "_") if cause is not None else NON_FINITE
        aliases = {
            "nonfinite": NON_FINITE,
            "non_finite": NON_FINITE,
            "nan": NON_FINITE,
            "tracking": TRACKING_ERROR,
            "error": TRACKING_ERROR,
            "tracking_error": TRACKING_ERROR,
            "position": POSITION,
            "velocity": VELOCITY,
            "torque": TORQUE,
            "position_limit": POSITION,
            "velocity_limit": VELOCITY,
            "torque_limit": TORQUE,
            "tracking_error_limit": TRACKING_ERROR,
        }
        cause = aliases.get(cause, cause if cause in CAUSES else NON_FINITE)
        joint = getattr(trip, "joint", None)
        joint = int(joint) if joint is not None and int(joint) >= 0 else None
        value = getattr(trip, "value", None)
        value = float(value) if value is not None else None
        limit = getattr(trip, "limit", None)
        if limit is None and joint is not None:
            L = self.limits
            if cause == POSITION and value is not None:
                limit = L.q_min[joint] if value < L.q_min[joint] else L.q_max[joint]
            elif cause == VELOCITY:
                limit = L.qd_max[joint]
            elif cause == TORQUE:
                limit = L.tau_max[joint]
            elif cause == TRACKING_ERROR:
                limit = L.e_max[joint]
        limit = float(limit) if limit is not None else None
        if value is not None and not math.isfinite(value):
            value = None
        return Trip(cause, float(getattr(trip, "t", 0.0)), joint, value, limit, "detected in the control loop")

    def watchdog(self, t: float, wall_lag_s: float, since_heartbeat_s: float) -> Trip | None:
        """Watchdog: trips when the loop has been silent or behind the wall clock too long."""
        if since_heartbeat_s > self.watchdog_s:
            return Trip(
                WATCHDOG,
                float(t),
                None,
                float(since_heartbeat_s),
                float(self.watchdog_s),
                "control loop stalled [s since last heartbeat]",
            )
        if wall_lag_s > self.watchdog_s:
            return Trip(
                WATCHDOG,
                float(t),
                None,
                float(wall_lag_s),
                float(self.watchdog_s),
                "simulation behind the wall clock [s]",
            )
        return None

    # ------------------------------------------------------------------ state
    def trip(self, trip: Trip) -> Trip:
        """Record a trip (the first one wins the ``tripped`` slot; all go to ``history``)."""
        self.history.append(trip)
        if self.tripped is None:
            self.tripped = trip
        return trip

    def emergency_stop(self, t: float, reason: str = "operator") -> Trip:
        """Latch the emergency stop: the drive is cut, only :meth:`reset` clears the latch."""
        self.latched = True
        return self.trip(Trip(EMERGENCY_STOP, float(t), None, None, None, reason))

    def reset(self) -> None:
        """Clear a latched emergency stop (explicit operator action).

        Raises
        ------
        RuntimeError
            If nothing is latched.
        """
        if not self.latched:
            raise RuntimeError("no emergency stop is latched")
        self.latched = False

    @property
    def ok(self) -> bool:
        """True while the device may move."""
        return self.tripped is None and not self.latched

    def allows_controlled_stop(self, trip: Trip) -> bool:
        """Whether the drive may brake under control after ``trip`` (else it is cut at once)."""
        return trip.cause in CONTROLLED_STOP_CAUSES

    def hold_pose(self, q: npt.ArrayLike) -> np.ndarray:
        """Target of a controlled stop: the current pose clamped into the position limits.

        Non-finite entries fall back to the middle of the joint's range.
        """
        q = np.asarray(q, dtype=float).reshape(3)
        lo, hi = self.limits.q_min, self.limits.q_max
        mid = np.where(np.isfinite(lo) & np.isfinite(hi), 0.5 * (lo + hi), 0.0)
        q = np.where(np.isfinite(q), q, mid)
        return np.clip(q, lo, hi)
