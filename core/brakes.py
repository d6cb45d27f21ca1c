"""Power-off holding brakes at the joints, and the motion of the leg after a drive cut.

When the drive is cut (an emergency stop, a trip that allows no controlled stop, a watchdog) the motors
give no torque. Without brakes the leg then falls under gravity and whatever pushes it (a spasm, a torque
pulse) until a hardware stop. Rehabilitation and collaborative robots carry **spring-applied (power-off)
brakes** at their joints for this reason: a spring clamps the friction disc as soon as the coil loses its
current, after an **engagement delay** of some tens of milliseconds.

:class:`HoldingBrakes` models them per joint:

* until ``engage_delay_s`` after the cut the joint is free (motor torque zero);
* then the brake acts as an elasto-plastic (Dahl-type) friction element anchored where it engaged: a
  torsional spring ``stiffness`` (the brake, shaft and gearbox) with damping ratio ``damping_ratio``,
  saturated at the **holding torque** ``T_h``. A load above ``T_h`` makes the joint slip, the anchor
  following it, with the brake dissipating ``T_h`` times the slip velocity; a load below it holds the joint
  after a small elastic deflection (load / stiffness).

Typical values (used as the defaults):

* engagement 10–50 ms for spring-applied brakes of the size used in robot joints (manufacturers' data,
  e.g. mayr ROBA-stop-M and Kendrion spring-applied brakes: engagement times of 10–60 ms depending on
  size and air gap); 30 ms here;
* holding torque sized above the largest static load of the joint with margin. The paper's leg needs
  73 N m at the hip against gravity and the patient plant up to about 40 N m at the knee; a holding torque
  of 1.5–2 × that at the joint (behind the gearbox) is the usual sizing: hip 150, knee 100, ankle 40 N m;
* torsional stiffness of a harmonic-drive gear of that size about 1e4–5e4 N m/rad (Harmonic Drive CSF
  series, K3 range); 2e4 N m/rad here.

:func:`coast` integrates the whole plant (:func:`core.kernels.plant_derivative`: links, patient, rotor
inertia, friction, spasticity, external torques) with zero motor command and the brakes' torque as an
external torque, by RK4 at the simulation's step. The spring is stiff (its natural frequency with the
smallest joint inertia is about 1.4 kHz) but resolved by RK4 at 0.25 ms (omega * dt ~ 0.35, well inside
RK4's stability limit of 2.8).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit

from core import kernel_cache, kernels, vecmath

#: Default holding torques at the joints [N m] (hip, knee, ankle).
DEFAULT_HOLDING_TORQUE_NM = (150.0, 100.0, 40.0)


def _holding_default() -> np.ndarray:
    return np.array(DEFAULT_HOLDING_TORQUE_NM)


@dataclass(frozen=True)
class HoldingBrakes:
    """Spring-applied joint brakes: free for ``engage_delay_s`` after a drive cut, then holding up to
    ``holding_torque_nm`` per joint (see the module docstring for the model and the typical values)."""

    holding_torque_nm: np.ndarray = field(default_factory=_holding_default)
    engage_delay_s: float = 0.03
    stiffness_nm_rad: float = 2.0e4
    damping_ratio: float = 0.7

    def __post_init__(self) -> None:
        h = np.broadcast_to(np.asarray(self.holding_torque_nm, dtype=float), (3,)).copy()
        if not (np.all(np.isfinite(h)) and np.all(h >= 0)):
            raise ValueError(f"holding_torque_nm: must be finite and >= 0, got {h}")
        if not (np.isfinite(self.engage_delay_s) and self.engage_delay_s >= 0):
            raise ValueError(f"engage_delay_s: must be >= 0, got {self.engage_delay_s}")
        if not (np.isfinite(self.stiffness_nm_rad) and self.stiffness_nm_rad > 0):
            raise ValueError(f"stiffness_nm_rad: must be > 0, got {self.stiffness_nm_rad}")
        if not (np.isfinite(self.damping_ratio) and self.damping_ratio >= 0):
            raise ValueError(f"damping_ratio: must be >= 0, got {self.damping_ratio}")
        object.__setattr__(self, "holding_torque_nm", h)


@dataclass
class CoastResult:
    """The leg's motion after a drive cut: one row per record, times continuing the session's."""

    t: np.ndarray  #: (n,) [s]
    q: np.ndarray  #: (n, 3) joint angles [rad]
    qd: np.ndarray  #: (n, 3) [rad/s]
    brake_torque: np.ndarray  #: (n, 3) torque of the brakes on the joints [N m]
    engaged_at: float | None  #: when the brakes engaged [s] (None: no brakes)
    x: np.ndarray  #: the plant state at the end (q, qd, current; bristles)


@njit(cache=True)
def _brake_torque(
    q: np.ndarray, qd: np.ndarray, anchor: np.ndarray, hold: np.ndarray, k: float, c: np.ndarray, out: np.ndarray
) -> None:
    for j in range(3):
        tb = -(k * (q[j] - anchor[j]) + c[j] * qd[j])
        if tb > hold[j]:
            tb = hold[j]
        elif tb < -hold[j]:
            tb = -hold[j]
        out[j] = tb


@njit(cache=True)
def _coast(
    pp, motor, friction, spastic, stiction, x, n, dt, record_every, engage_step, hold, k, c, dist, out_x, out_tb
):
    """RK4 from ``x`` for ``n`` steps with zero motor command; brakes from step ``engage_step`` on.
    ``dist`` (2n + 1, 3): the external torque at every half step. Records every ``record_every`` steps."""
    m = x.size
    zero = np.zeros(3)
    k1, k2, k3, k4 = np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    xs = np.empty(m)
    aux = np.empty(6)
    anchor = x[0:3].copy()
    tb = np.zeros(3)
    ext = np.zeros(3)
    rec = 0
    for i in range(n):
        engaged = i >= engage_step
        if i == engage_step:
            anchor[:] = x[0:3]
        for stage in range(4):
            if stage == 0:
                xs[:] = x
                h = 2 * i
            elif stage == 1:
                xs[:] = x + 0.5 * dt * k1
                h = 2 * i + 1
            elif stage == 2:
                xs[:] = x + 0.5 * dt * k2
                h = 2 * i + 1
            else:
                xs[:] = x + dt * k3
                h = 2 * i + 2
            if engaged:
                _brake_torque(xs[0:3], xs[3:6], anchor, hold, k, c, tb)
            else:
                tb[:] = 0.0
            ext[0], ext[1], ext[2] = dist[h, 0] + tb[0], dist[h, 1] + tb[1], dist[h, 2] + tb[2]
            kk = k1 if stage == 0 else (k2 if stage == 1 else (k3 if stage == 2 else k4))
            kernels.plant_derivative(pp, motor, friction, spastic, stiction, xs, zero, ext, kk, aux)
        x += dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if engaged:
            # the element slips: its anchor follows the joint so that the spring carries the holding torque
            for j in range(3):
                s = k * (x[j] - anchor[j])
                if s > hold[j]:
                    anchor[j] = x[j] - hold[j] / k
                elif s < -hold[j]:
                    anchor[j] = x[j] + hold[j] / k
            _brake_torque(x[0:3], x[3:6], anchor, hold, k, c, tb)
        else:
            tb[:] = 0.0
        if (i + 1) % record_every == 0:
            out_x[rec, :] = x[0:6]
            out_tb[rec, :] = tb
            rec += 1
    return rec


def coast(
    plant: Any, x: np.ndarray, t0: float, seconds: float, dt: float, record_every: int = 1, cut_at: float | None = None
) -> CoastResult:
    """The leg's motion for ``seconds`` from the plant state ``x`` (q, qd, current, then the LuGre bristles
    when modelled) at time ``t0``, the drive cut at ``cut_at`` (default ``t0``): zero motor command, the
    plant's external torques go on, and its :class:`HoldingBrakes` (``plant.brakes``; none: the leg is free)
    engage ``engage_delay_s`` after the cut."""
    from core.dynamics import LegDynamics

    n = max(1, int(round(seconds / dt)))
    brakes: HoldingBrakes | None = getattr(plant, "brakes", None)
    cut_at = t0 if cut_at is None else cut_at
    x = np.array(x, dtype=float)
    t_half = t0 + 0.5 * dt * np.arange(2 * n + 1)
    dist = np.ascontiguousarray(plant.disturbance_torque(t_half))
    if brakes is not None:
        engage_step = max(0, int(np.ceil((cut_at + brakes.engage_delay_s - t0) / dt - 1e-9)))
        hold, k = brakes.holding_torque_nm, brakes.stiffness_nm_rad
        inertia = np.diag(LegDynamics(plant.rigid_body).mass_matrix(x[0:3]))
        c = 2.0 * brakes.damping_ratio * np.sqrt(k * inertia)
    else:
        engage_step, hold, k, c = n + 1, np.zeros(3), 1.0, np.zeros(3)
    rows = n // record_every
    out_x, out_tb = np.zeros((rows, 6)), np.zeros((rows, 3))
    motor, friction, spastic, stiction = plant.flags()
    rec = _coast(
        plant.pack(),
        motor,
        friction,
        spastic,
        stiction,
        x,
        n,
        dt,
        record_every,
        engage_step,
        hold,
        k,
        c,
        dist,
        out_x,
        out_tb,
    )
    t = t0 + dt * record_every * np.arange(1, rec + 1)
    engaged = None if brakes is None or engage_step >= n else t0 + engage_step * dt
    return CoastResult(t=t, q=out_x[:rec, 0:3], qd=out_x[:rec, 3:6], brake_torque=out_tb[:rec], engaged_at=engaged, x=x)


kernel_cache.depends_on(globals(), kernels, vecmath)
