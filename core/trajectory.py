"""Exercise trajectories: each gives q_d, qd_d, qdd_d consistently (rad, rad/s, rad/s^2).

Every trajectory is a small immutable object with ``evaluate(t)`` returning three
arrays of shape ``(len(t), 3)``; derivatives are analytic, not differenced.
``duration`` is the natural length of the exercise (``inf`` for periodic ones).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Sequence

import numpy as np
from scipy.interpolate import CubicSpline

from core import kernels
from core.clinical import JOINTS, clinical_to_joint
from core.params import as_joint_vector

Array = np.ndarray


class Trajectory:
    """Base class: subclasses implement :meth:`evaluate`."""

    duration: float = float("inf")

    def evaluate(self, t: Array | float) -> tuple[Array, Array, Array]:
        """Return ``(q_d, qd_d, qdd_d)``, each of shape ``(n, 3)`` for ``n`` times."""
        raise NotImplementedError  # abstract

    def __call__(self, t: float) -> tuple[Array, Array, Array]:
        q, qd, qdd = self.evaluate(np.array([t], dtype=float))
        return q[0], qd[0], qdd[0]

    def sample(self, t: Array | float) -> Array:
        """``[q_d, qd_d, qdd_d]`` side by side, shape ``(n, 9)``: the simulator's reference grid."""
        q, qd, qdd = self.evaluate(t)
        out = np.empty((q.shape[0], 9))
        out[:, 0:3], out[:, 3:6], out[:, 6:9] = q, qd, qdd
        return out


def _times(t: Array | float) -> Array:
    return np.atleast_1d(np.asarray(t, dtype=float))


def _check_scalar(
    value: float, name: str, *, finite: bool = True, positive: bool = False, non_negative: bool = False
) -> float:
    """``value`` as a float, or ValueError naming ``name`` (NaN is never accepted; inf only if not ``finite``)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {value!r}") from None
    if np.isnan(v) or (finite and not np.isfinite(v)):
        raise ValueError(f"{name}: must be finite, got {v}")
    if positive and not v > 0:
        raise ValueError(f"{name}: must be positive, got {v}")
    if non_negative and not v >= 0:
        raise ValueError(f"{name}: must be non-negative, got {v}")
    return v


def _check_duration(value: float) -> None:
    """A trajectory's natural length: non-negative, ``inf`` for an endless one, never NaN."""
    _check_scalar(value, "duration", finite=False, non_negative=True)


@dataclass(frozen=True)
class Step(Trajectory):
    """Constant set-point ``target`` from ``t0`` on (``initial`` before), as in Fig. 4a."""

    target: Sequence[float] | Array = (1.0, 0.0, 0.0)
    t0: float = 0.0
    initial: Sequence[float] | Array = (0.0, 0.0, 0.0)
    duration: float = float("inf")

    def __post_init__(self) -> None:
        as_joint_vector(self.target, "target")
        as_joint_vector(self.initial, "initial")
        _check_scalar(self.t0, "t0")
        _check_duration(self.duration)

    def evaluate(self, t: Array | float) -> tuple[Array, Array, Array]:
        t = _times(t)
        target = as_joint_vector(self.target, "target")
        initial = as_joint_vector(self.initial, "initial")
        q = np.where((t >= self.t0)[:, None], target, initial)
        z = np.zeros_like(q)
        return q, z, z.copy()


@dataclass(frozen=True)
class Sine(Trajectory):
    """``q_d = offset + amplitude sin(omega t + phase)`` per joint.

    Defaults are Simulink's Sine Wave block (amplitude 1, 1 rad/s, phase 0) on
    the hip only: the paper does not state its sinusoid (Figs. 4b, 6b, 9).
    """

    amplitude: Sequence[float] | Array = (1.0, 0.0, 0.0)
    omega: float | Sequence[float] = 1.0
    offset: Sequence[float] | Array = (0.0, 0.0, 0.0)
    phase: float | Sequence[float] = 0.0
    duration: float = float("inf")

    def __post_init__(self) -> None:
        for name in ("amplitude", "omega", "offset", "phase"):
            as_joint_vector(getattr(self, name), name)
        _check_duration(self.duration)

    def evaluate(self, t: Array | float) -> tuple[Array, Array, Array]:
        out = self.sample(t)
        return out[:, 0:3], out[:, 3:6], out[:, 6:9]

    def sample(self, t: Array | float) -> Array:
        """``[q_d, qd_d, qdd_d]``, shape ``(n, 9)``, written in place (the simulator's hot path:
        one sine and one cosine per instant when the joints share ``omega`` and ``phase``)."""
        t = _times(t)
        A = as_joint_vector(self.amplitude, "amplitude")
        w = as_joint_vector(self.omega, "omega")
        ph = as_joint_vector(self.phase, "phase")
        shared = bool(np.all(w == w[0]) and np.all(ph == ph[0]))
        out = np.empty((t.size, 9))
        kernels.sine_rows(t, A, w, ph, as_joint_vector(self.offset, "offset"), shared, out)
        return out


def _min_jerk(s: Array) -> tuple[Array, Array, Array]:
    """Minimum-jerk blend 10s^3 - 15s^4 + 6s^5 and its first two derivatives in s."""
    s = np.clip(s, 0.0, 1.0)
    return (s**3 * (10 - 15 * s + 6 * s**2), 30 * s**2 * (1 - s) ** 2, 60 * s * (1 - s) * (1 - 2 * s))


@dataclass(frozen=True)
class Waypoints(Trajectory):
    """Rest-to-rest minimum-jerk segments through ``positions`` (k, 3) at ``times`` (k,).

    Velocity and acceleration are zero at every knot, so the pieces join with
    continuous position, velocity and acceleration. Holds are repeated knots.
    Before the first knot and after the last the position is held.
    """

    times: Array = field(default_factory=lambda: np.array([0.0, 1.0]))
    positions: Array = field(default_factory=lambda: np.zeros((2, 3)))

    def __post_init__(self) -> None:
        t = np.asarray(self.times, dtype=float)
        p = np.asarray(self.positions, dtype=float)
        if t.ndim != 1 or p.shape != (t.size, 3) or t.size < 1:
            raise ValueError(f"positions: expected shape ({t.size}, 3) matching times, got {p.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise ValueError("times/positions: values must be finite")
        if np.any(np.diff(t) < 0):
            raise ValueError("times: must be non-decreasing")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "positions", p)

    @property
    def duration(self) -> float:  # type: ignore[override]
        return float(self.times[-1])

    def evaluate(self, t: Array | float) -> tuple[Array, Array, Array]:
        t = _times(t)
        kt, kp = self.times, self.positions
        q = np.empty((t.size, 3))
        qd = np.zeros((t.size, 3))
        qdd = np.zeros((t.size, 3))
        idx = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, max(kt.size - 2, 0))
        if kt.size == 1:
            q[:] = kp[0]
            return q, qd, qdd
        t0, t1 = kt[idx], kt[idx + 1]
        T = t1 - t0
        moving = T > 0
        Ts = np.where(moving, T, 1.0)
        s = np.where(moving, (t - t0) / Ts, 1.0)
        f, df, ddf = _min_jerk(s)
        dq = kp[idx + 1] - kp[idx]
        q[:] = kp[idx] + f[:, None] * dq
        inside = (moving & (t > t0) & (t < t1))[:, None]
        qd[:] = np.where(inside, df[:, None] * dq / Ts[:, None], 0.0)
        qdd[:] = np.where(inside, ddf[:, None] * dq / Ts[:, None] ** 2, 0.0)
        return q, qd, qdd


def MinimumJerk(start: Sequence[float], end: Sequence[float], duration: float, t0: float = 0.0) -> Waypoints:
    """Point-to-point minimum-jerk move (Flash & Hogan 1985) from ``start`` to ``end``."""
    duration = _check_scalar(duration, "duration", positive=True)
    t0 = _check_scalar(t0, "t0")
    a, b = as_joint_vector(start, "start"), as_joint_vector(end, "end")
    if t0 > 0:
        return Waypoints(np.array([0.0, t0, t0 + duration]), np.stack([a, a, b]))
    return Waypoints(np.array([t0, t0 + duration]), np.stack([a, b]))


def RomCycle(
    low: Sequence[float] | np.ndarray,
    high: Sequence[float] | np.ndarray,
    period: float,
    *,
    cycles: int,
    hold: float = 0.0,
    warmup_cycles: int = 0,
    start: Sequence[float] | np.ndarray | None = None,
    lead_in: float | None = None,
    hold_high: float | None = None,
    hold_low: float | None = None,
) -> Waypoints:
    """Range-of-motion cycles between joint poses ``low`` and ``high`` (rad).

    Each cycle: minimum-jerk move low -> high, hold ``hold_high`` s, move back,
    hold ``hold_low`` s (both ``hold`` unless given); ``period`` [s] includes
    both holds. During the first ``warmup_cycles`` of the ``cycles`` the
    excursion grows linearly, cycle k reaching ``(k + 1) / (warmup_cycles + 1)``
    of the range. A minimum-jerk lead-in of ``lead_in`` s (default half a
    period) brings the leg from ``start`` (default ``low``) to ``low`` first.
    """
    low_v, high_v = as_joint_vector(low, "low"), as_joint_vector(high, "high")
    period = _check_scalar(period, "period", positive=True)
    hold = _check_scalar(hold, "hold")
    hold_high = hold if hold_high is None else _check_scalar(hold_high, "hold_high", non_negative=True)
    hold_low = hold if hold_low is None else _check_scalar(hold_low, "hold_low", non_negative=True)
    if isinstance(cycles, bool) or not isinstance(cycles, (int, np.integer)):
        raise ValueError(f"cycles: must be a whole number, got {cycles!r}")
    if isinstance(warmup_cycles, bool) or not isinstance(warmup_cycles, (int, np.integer)):
        raise ValueError(f"warmup_cycles: must be a whole number, got {warmup_cycles!r}")
    if lead_in is not None:
        lead_in = _check_scalar(lead_in, "lead_in", non_negative=True)
    if hold < 0 or hold_high + hold_low >= period:
        raise ValueError(
            f"hold: must be in [0, period/2), got {hold} for period {period}"
            if hold_high == hold_low == hold
            else f"hold_high, hold_low: together must be shorter than the period, got {hold_high} + "
            f"{hold_low} for period {period}"
        )
    if cycles < 1:
        raise ValueError(f"cycles: must be at least 1, got {cycles}")
    if warmup_cycles < 0:
        raise ValueError(f"warmup_cycles: must be non-negative, got {warmup_cycles}")
    move = (period - hold_high - hold_low) / 2
    start_v = low_v if start is None else as_joint_vector(start, "start")
    lead = period / 2 if lead_in is None else float(lead_in)
    times, poses = [0.0], [start_v]
    t = 0.0
    if lead > 0 and not np.allclose(start_v, low_v):
        t += lead
        times.append(t)
        poses.append(low_v)
    for k in range(cycles):
        frac = min(1.0, (k + 1) / (warmup_cycles + 1))
        peak = low_v + frac * (high_v - low_v)
        for target, pause in ((peak, hold_high), (low_v, hold_low)):
            t += move
            times.append(t)
            poses.append(target)
            if pause > 0:
                t += pause
                times.append(t)
                poses.append(target)
    return Waypoints(np.array(times), np.stack(poses))


#: Normative sagittal-plane joint angles over one gait cycle (percent, clinical degrees):
#: hip flexion, knee flexion, ankle dorsiflexion. Key points read off the
#: normative adult curves in D. A. Winter, *Biomechanics and Motor Control of
#: Human Movement*, 4th ed., Wiley 2009 (Ch. 4, natural cadence), and J. Perry,
#: J. M. Burnfield, *Gait Analysis*, 2nd ed., 2010; interpolated by a periodic
#: cubic spline. These are approximations for a passive exercise pattern, not
#: measured data.
GAIT_KEYPOINTS = {
    "hip": ([0, 10, 30, 50, 60, 70, 85], [30, 28, 10, -10, -5, 10, 32]),
    "knee": ([0, 15, 40, 60, 73, 85], [5, 18, 5, 40, 62, 40]),
    "ankle": ([0, 7, 30, 48, 62, 75, 90], [0, -6, 6, 10, -18, -5, 0]),
}


@dataclass(frozen=True)
class Gait(Trajectory):
    """Gait-like periodic pattern from :data:`GAIT_KEYPOINTS`, in joint coordinates.

    ``scale`` shrinks the normative excursions about their mean (0 < scale <= 1),
    ``period`` is one gait cycle [s] (slower than walking for passive exercise).
    """

    period: float = 4.0
    scale: float = 1.0
    duration: float = float("inf")

    def __post_init__(self) -> None:
        _check_scalar(self.period, "period", positive=True)
        _check_duration(self.duration)
        if not 0 < self.scale <= 1:
            raise ValueError(f"scale: must be in (0, 1], got {self.scale}")

    @cached_property
    def _splines(self) -> list[CubicSpline]:
        """The three periodic splines (built once per object; evaluate() runs every runner tick)."""
        out = []
        for name in JOINTS:
            pct, deg = GAIT_KEYPOINTS[name]
            x = np.append(np.asarray(pct, float), 100.0) / 100.0 * self.period
            y = np.append(np.asarray(deg, float), deg[0])
            y = y.mean() + self.scale * (y - y.mean()) if self.scale != 1 else y
            out.append(CubicSpline(x, np.radians(y), bc_type="periodic"))
        return out

    def evaluate(self, t: Array | float) -> tuple[Array, Array, Array]:
        t = _times(t)
        tm = np.mod(t, self.period)
        clin = np.stack([s(tm) for s in self._splines], axis=1)
        dclin = np.stack([s(tm, 1) for s in self._splines], axis=1)
        ddclin = np.stack([s(tm, 2) for s in self._splines], axis=1)
        sign = np.array([1.0, -1.0, 1.0])  # knee flexion = -theta2
        return clinical_to_joint(clin), dclin * sign, ddclin * sign


class TimeShift(Trajectory):
    """``reference`` delayed by ``offset`` seconds: q_d(t) = reference(t - offset) (a resumed pause, a move
    started at a later time)."""

    def __init__(self, reference: Trajectory, offset: float) -> None:
        self.reference = reference
        self.offset = float(offset)

    def evaluate(self, t: Array | float) -> tuple[Array, Array, Array]:
        return self.reference.evaluate(_times(t) - self.offset)


class Hold(Trajectory):
    """Hold ``pose`` (rad) with zero velocity and acceleration (pause, controlled stop)."""

    def __init__(self, pose: Sequence[float] | Array) -> None:
        self.pose = np.asarray(pose, dtype=float).reshape(3)

    def evaluate(self, t: Array | float) -> tuple[Array, Array, Array]:
        n = _times(t).size
        q = np.broadcast_to(self.pose, (n, 3)).copy()
        return q, np.zeros((n, 3)), np.zeros((n, 3))


class LeadInThen(Trajectory):
    """``lead`` (a finite move) then ``main`` delayed by ``lead.duration``; ``total`` is the duration."""

    def __init__(self, lead: Trajectory, main: Trajectory, total: float) -> None:
        self.lead, self.main, self.switch = lead, main, float(lead.duration)
        self.duration = float(total)

    def evaluate(self, t: Array | float) -> tuple[Array, Array, Array]:
        t = _times(t)
        a = self.lead.evaluate(t)
        b = self.main.evaluate(t - self.switch)
        m = (t >= self.switch)[:, None]
        return tuple(np.where(m, y, x) for x, y in zip(a, b))  # type: ignore[return-value]
