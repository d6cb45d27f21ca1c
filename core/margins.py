"""Gain and phase margins and the sensitivity peak of each joint's loop (frequency domain).

:mod:`core.stability` answers *whether* the implemented closed loop grows; this
module says *how far* it is from growing, the way a control engineer reads a
loop: per joint, the loop is broken at that joint's torque input with the
other two loops closed ("loop at a time"), and python-control computes the
gain margin GM, the phase margin PM and the sensitivity peak
Ms = max |1 / (1 + L)| of that loop gain L.

The linear model is assembled from the implementation's own pieces, with
python-control doing the discretisation (an independent engine):

* the plant, linearised by central differences of the compiled
  :func:`core.kernels.plant_derivative` (rigid body, drive and current loop,
  friction, spasticity, LuGre bristles) at the operating point, with the
  commanded torque as input;
* sampled control (``control_rate``): that plant under zero-order hold, exact
  (``control.c2d(..., "zoh")``); the encoder read at the sampling instant and
  the velocity estimate of :func:`core.kernels.integrate` — a first-order
  filtered backward difference, v_k = v_(k-1) + a ((y_k - y_(k-1)) / T - v_(k-1)),
  a = T / (tau + T) — and the law linearised by central differences of
  :meth:`core.control.Controller.torque_and_adaptation` (for the adaptive fuzzy
  law its consequents too, updated by forward Euler as in the loop);
* continuous control (``control_rate=None``, the paper's setting): the same in
  continuous time, the law acting on the true state (the RK4 step's own limit is
  :mod:`core.stability`'s business, not a property of the loop).

Encoder quantisation and noise are left out (as in :mod:`core.stability`). GM is
a factor (``inf`` when the phase never crosses -180°); ``gm_db`` is 20 log10 GM.
At the stability boundary the two modules agree: a gain factor of GM on one
joint's loop brings :func:`core.stability.check_stability`'s spectral radius to
1 (tested).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import cast

import control
import numpy as np

from core import kernels
from core.clinical import JOINTS
from core.control import Controller
from core.plant import Plant
from core.simulate import DEFAULT_DT, _ctrl_every
from core.stability import MAX_GROWTH_RATE, _linearisable, _operating_points
from core.trajectory import Trajectory

#: Frequency grid: points, and the top of it in continuous time [rad/s] (well past every loop's crossover).
N_FREQ = 1500
W_MAX = 1e5


@dataclass
class JointMargins:
    """One joint's loop: gain margin (factor), phase margin [deg], sensitivity peak, crossovers [rad/s]."""

    gm: float
    pm: float
    ms: float
    w_gm: float
    w_pm: float
    gm_down: float = 0.0  #: gain-reduction margin (< 1; 0 if none): a loop with integral action
    #: (the adaptive law) goes unstable if its gain falls below it
    stable: bool = True  #: the linearised closed loop (all joints) at this point does not grow

    @property
    def gm_db(self) -> float:
        """20 log10 GM [dB] (inf without a phase crossover)."""
        return (
            float(20 * np.log10(self.gm))
            if self.gm > 0 and np.isfinite(self.gm)
            else (float("inf") if self.gm == np.inf else float("nan"))
        )


@dataclass
class LoopMargins:
    """Per-joint margins, the worst over the operating points (least GM and PM, largest Ms)."""

    joints: list[JointMargins]
    mode: str
    points: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    radii: list[float] = field(default_factory=list)  #: closed-loop spectral radius at each point

    def as_dict(self) -> dict:
        """JSON-friendly {joint: {gm_db, pm_deg, ms}} (inf/NaN become None)."""

        def num(v: float):
            return float(v) if np.isfinite(v) else None

        return {n: {"gm_db": num(j.gm_db), "pm_deg": num(j.pm), "ms": num(j.ms)} for n, j in zip(JOINTS, self.joints)}


def _plant_jacobians(plant: Plant, x0: np.ndarray, u0: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Central-difference (A, B) of the plant's derivative at (x0, u0), restricted to its active states
    (q, qd; motor currents with a motor; bristles with stiction)."""
    pp, flags = plant.pack(), plant.flags()
    n = x0.size

    def f(x, u):
        dx, aux = np.zeros(n), np.zeros(6)
        kernels.plant_derivative(pp, *flags, np.ascontiguousarray(x), np.ascontiguousarray(u), np.zeros(3), dx, aux)
        return dx

    active = [k for k in range(n) if plant.motor is not None or not 6 <= k < 9]
    A = np.empty((n, n))
    for k in range(n):
        h = 1e-6 * max(1.0, abs(x0[k]))
        xp, xm = x0.copy(), x0.copy()
        xp[k] += h
        xm[k] -= h
        A[:, k] = (f(xp, u0) - f(xm, u0)) / (2 * h)
    B = np.empty((n, 3))
    for k in range(3):
        h = 1e-6 * max(1.0, abs(u0[k]))
        up, um = u0.copy(), u0.copy()
        up[k] += h
        um[k] -= h
        B[:, k] = (f(x0, up) - f(x0, um)) / (2 * h)
    return A[np.ix_(active, active)], B[active], active


def _law_jacobians(controller: Controller, q: np.ndarray, v: np.ndarray, ref: tuple) -> tuple[np.ndarray, ...]:
    """d(tau, dtheta)/d(q, v, theta) of the law at measured (q, v) and the adaptive state theta."""
    theta0 = controller.theta.copy()
    m = theta0.size
    z0 = np.concatenate([q, v, theta0])
    rows = 3 + m
    J = np.empty((rows, z0.size))
    try:
        for k in range(z0.size):
            h = 1e-6 * max(1.0, abs(z0[k]))
            out = []
            for sgn in (1.0, -1.0):
                z = z0.copy()
                z[k] += sgn * h
                controller.theta = z[6:]
                tau, dth = controller.torque_and_adaptation(z[0:3], z[3:6], *ref)
                out.append(np.concatenate([tau, dth]))
            J[:, k] = (out[0] - out[1]) / (2 * h)
    finally:
        controller.theta = theta0
    # tau by (q, v, theta), dtheta by (q, v, theta)
    return J[:3, 0:3], J[:3, 3:6], J[:3, 6:], J[3:, 0:3], J[3:, 3:6], J[3:, 6:]


def _controller_system(
    controller: Controller, plant: Plant, q: np.ndarray, v: np.ndarray, ref: tuple, Ts: float | None
) -> control.StateSpace:
    """The controller side of the loop, input: measured angles y (3), output: torque (3)."""
    Ky, Kv, Kt, Gy, Gv, Gt = _law_jacobians(controller, q, v, ref)
    m = Kt.shape[1]
    if Ts is None:
        # Continuous: the law sees (q, qd) of the plant directly; its input is the plant's (q, qd).
        if m == 0:
            return control.ss(np.zeros((0, 0)), np.zeros((0, 6)), np.zeros((3, 0)), np.hstack([Ky, Kv]))
        return control.ss(Gt, np.hstack([Gy, Gv]), Kt, np.hstack([Ky, Kv]))
    tau = plant.encoder.velocity_filter if plant.encoder is not None else 0.0
    a = Ts / (tau + Ts)
    I3, Z3 = np.eye(3), np.zeros((3, 3))
    # States [y_prev, v_prev, theta]; v_k = (1 - a) v_prev + (a / Ts)(y_k - y_prev).
    Vs = np.hstack([-(a / Ts) * I3, (1 - a) * I3, np.zeros((3, m))])  # v_k from the state
    Vy = (a / Ts) * I3  # v_k from the input
    Cs = Kv @ Vs + np.hstack([Z3, Z3, Kt])
    Ds = Ky + Kv @ Vy
    A = np.vstack(
        [
            np.hstack([Z3, Z3, np.zeros((3, m))]),
            Vs,
            np.hstack([Ts * (Gv @ Vs[:, :6]), np.eye(m) + Ts * (Gt + Gv @ Vs[:, 6:])]),
        ]
    )
    B = np.vstack([I3, Vy, Ts * (Gy + Gv @ Vy)])
    return control.ss(A, B, Cs, Ds, Ts)


def _joint_loops(
    controller: Controller, plant: Plant, Ts: float | None, pose: np.ndarray, vel: np.ndarray, ref: tuple
) -> tuple[list[JointMargins], float]:
    """The three joints' margins at one operating point, and the closed loop's spectral radius per
    control period (continuous: e^(max Re pole) per second)."""
    n_x = 9 + plant.n_friction_states
    x0 = np.zeros(n_x)
    x0[0:3], x0[3:6] = pose, vel
    u0 = controller.torque(pose, vel, *ref)
    if plant.motor is not None:
        x0[6:9] = np.clip(u0 / (plant.motor.Kg * plant.motor.Km), -np.asarray(plant.motor.i_max), plant.motor.i_max)
    if plant.stiction is not None:
        f = plant.friction
        assert f is not None  # Plant refuses stiction without friction (its __post_init__)
        g = f.Fc + (f.Fs - f.Fc) * np.exp(-((vel / f.stribeck_velocity) ** 2))
        x0[n_x - 3 :] = g * np.sign(vel) / plant.stiction.sigma0
    A, B, active = _plant_jacobians(plant, x0, u0)
    nq = len(active)
    if Ts is None:
        P = control.ss(A, B, np.eye(nq)[:6], np.zeros((6, 3)))  # outputs (q, qd)
    else:
        P = control.c2d(control.ss(A, B, np.eye(nq)[:3], np.zeros((3, 3))), Ts, "zoh")  # outputs q
    K = _controller_system(controller, plant, pose, vel, ref, Ts)
    H = control.series(P, K)  # plant input torque -> the controller's torque
    # One MIMO frequency response, then loop at a time per frequency: with loops o closed (u_o = the
    # controller's u_o), the controller's u_i = [H_ii + H_io (I - H_oo)^-1 H_oi] u_i = -L_i u_i.
    # Margins from the response on a dense grid (python-control's polynomial route is ill-conditioned
    # at these orders and misplaces crossovers), up to the Nyquist frequency when sampled.
    w = np.logspace(-1, np.log10(0.999 * np.pi / Ts if Ts else W_MAX), N_FREQ)
    Hw = np.moveaxis(np.asarray(H.frequency_response(w).complex), -1, 0)  # (n_freq, 3, 3)
    poles = control.feedback(H, np.eye(3), sign=1).poles()
    grow = np.log(np.abs(poles)) / Ts if Ts else poles.real
    radius = float(np.abs(poles).max()) if Ts else float(np.exp(poles.real.max()))
    stable = bool(np.all(grow <= MAX_GROWTH_RATE))
    out = []
    for i in range(3):
        o = [k for k in range(3) if k != i]
        Hoo = Hw[:, o][:, :, o]
        closed = Hw[:, i, i] + np.einsum(
            "fa,fa->f", Hw[:, i, o], np.linalg.solve(np.eye(2) - Hoo, Hw[:, o, i][..., None])[..., 0]
        )
        Lw = -closed
        L = control.frd(Lw, w)
        # |S| -> 1 as the (strictly proper) loop gain dies out above the grid, so Ms >= 1.
        ms = max(1.0, float(np.max(1.0 / np.abs(1.0 + Lw))))
        if not stable:
            # The closed loop already grows: python-control's nearest margins (GM < 1 or PM < 0 say by how much).
            gm, pm, _, w_gm, w_pm, _ = control.stability_margins(L)
            out.append(
                JointMargins(gm=float(gm), pm=float(pm), ms=ms, w_gm=float(w_gm), w_pm=float(w_pm), stable=False)
            )
            continue
        gms, pms, _, wpcs, wgcs, _ = (
            np.atleast_1d(np.asarray(v, float)) for v in control.stability_margins(L, returnall=True)
        )
        up, down = gms > 1.0, gms < 1.0
        gm = float(gms[up].min()) if up.any() else float("inf")
        w_gm = float(wpcs[up][np.argmin(gms[up])]) if up.any() else float("nan")
        gm_down = float(gms[down].max()) if down.any() else 0.0
        k = int(np.argmin(pms)) if pms.size else -1
        pm = float(pms[k]) if k >= 0 else float("inf")
        w_pm = float(wgcs[k]) if k >= 0 else float("nan")
        out.append(JointMargins(gm=gm, pm=pm, ms=ms, w_gm=w_gm, w_pm=w_pm, gm_down=gm_down))
    return out, radius


def loop_margins(
    controller: Controller,
    plant: Plant | None = None,
    *,
    dt: float = DEFAULT_DT,
    control_rate: float | None = None,
    reference: Trajectory | None = None,
    poses: list | None = None,
) -> LoopMargins:
    """Per-joint GM, PM and Ms, the worst over the operating points of :func:`core.stability.check_stability`
    (the rest pose and the reference's planned states; with friction also at speed)."""
    plant = plant if plant is not None else Plant()
    ce = _ctrl_every(dt, control_rate)
    Ts = None if ce == 0 else dt * ce
    plant = _linearisable(plant)
    points = _operating_points(plant, poses, reference)
    worst = None
    radii = []
    for pose, vel in points:
        ref = (pose, vel, np.zeros(3))
        js, radius = _joint_loops(controller, plant, Ts, np.asarray(pose, float), np.asarray(vel, float), ref)
        radii.append(radius)
        if worst is None:
            worst = js
        else:
            worst = [
                JointMargins(
                    min(a.gm, b.gm),
                    min(a.pm, b.pm),
                    max(a.ms, b.ms),
                    a.w_gm if a.gm <= b.gm else b.w_gm,
                    a.w_pm if a.pm <= b.pm else b.w_pm,
                    max(a.gm_down, b.gm_down),
                    a.stable and b.stable,
                )
                for a, b in zip(worst, js)
            ]
    mode = "continuous" if Ts is None else f"sampled at {control_rate:g} Hz"
    # Every operating point sets worst; only an empty ``poses`` (no points) leaves it None, passed on as before.
    return LoopMargins(cast("list[JointMargins]", worst), mode, points, radii)
