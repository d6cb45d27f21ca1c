"""Will this controller / plant / step / control rate combination be stable?

The check linearises the *implemented* discrete map — one RK4 step in
continuous-time mode, or one control period (ZOH torque, RK4 sub-steps,
encoder read, velocity filter, adaptive update) in sampled mode — about an
operating point, by central finite differences of the compiled loop itself,
and computes the spectral radius ρ of its Jacobian. ρ > 1 means the
linearised closed loop diverges there: the explicit integrator is too coarse
for the loop's stiffness, or the sampling too slow for the gains. The verdict
uses the equivalent growth rate ln(ρ)/T (T the map's period) against
:data:`MAX_GROWTH_RATE`.

At a moving operating point (q, v) the map is linearised along the steady
motion q + v t: the reference moves with it, and a constant external torque
(:func:`_balancing_torque`) supplies what the motion needs beyond what the law
and the drive give there, so the state stays on the motion over the period and
the Jacobian is that of the moving loop, as :mod:`core.margins` linearises it.
Without it the law's output at zero error (CGPD's -Kd qd) moved the state off
the point within the period, through the smoothed friction's steep band, whose
damping then hid an unstable ankle (docs/science.md, section 6).

This is what refuses the paper's CGPD gains (Kd = 50) on the ankle
(I3 ≈ 0.009 kg m²) with a 1 ms step or a 1 kHz controller, and accepts them at
0.25 ms. Encoder quantisation and noise are left out of the linearisation
(quantisation has no derivative); everything else is included.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from core import kernels
from core.control import Controller
from core.feasibility import needed_torque
from core.plant import Encoder, Plant
from core.simulate import DEFAULT_DT, Limits, _ctrl_every, state_size
from core.trajectory import Step, Trajectory

#: Largest growth rate [1/s] of a linearised mode still called stable. Modes
#: this slow (e-folding time > 10 s) are physical drift — e.g. an uncompensated
#: patient limb at the edge of what the gains hold — that the supervisor's
#: tracking-error limit catches; numerical and sampling instabilities grow at
#: hundreds to thousands per second.
MAX_GROWTH_RATE = 0.1


@dataclass
class StabilityReport:
    """Result of :func:`check_stability`."""

    stable: bool
    spectral_radius: float  #: of the one-period map's Jacobian
    growth_rate: float  #: ln(radius) / period [1/s]; stable when <= MAX_GROWTH_RATE
    worst_pose: np.ndarray
    mode: str
    message: str
    radii: list[float] = field(default_factory=list)

    def __bool__(self) -> bool:
        return self.stable


class UnstableConfiguration(ValueError):
    """Raised by :func:`assert_stable` for a combination that would diverge."""


def _one_period(
    items: list[tuple[Controller, Plant]],
    dt: float,
    ce: int,
    Z: np.ndarray,
    rows: np.ndarray,
    ref: np.ndarray,
    dist: np.ndarray,
    rows_kernel: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Apply the discrete map once to every row z = [x, mem] of ``Z``, row r with the configuration
    ``items[rows[r]]`` (one call of the compiled loop over the rows), under the reference ``ref`` (the
    period's half-step grid) and the constant external joint torque ``dist`` (1, 3); ``rows_kernel`` runs
    them through :func:`core.kernels.integrate_rows` (a population), else row by row. Returns the new rows,
    and the joint torque the drive applied at the period's start (B, 3): the law's command, or with a motor
    its current's torque."""
    controller, plant = items[0]
    n_x = state_size(controller, plant)
    B = Z.shape[0]
    X = np.array(Z[:, :n_x], order="C")  # a copy: the loop advances it in place, and Z is the caller's
    MEM = np.zeros((B, kernels.MEM_SIZE))
    steps = ce if ce else 1
    if ce:
        MEM[:, 3:6] = Z[:, n_x : n_x + 3]  # previous encoder reading
        MEM[:, 6:9] = Z[:, n_x + 3 : n_x + 6]  # velocity estimate
        MEM[:, 9] = 1.0
    C = np.stack([c.pack() for c, _ in items])[rows]
    PP = np.stack([p.pack() for _, p in items])[rows]
    out_x = np.empty((B, 3, n_x))
    out_tau = np.empty((B, 3, 3))
    out_aux = np.empty((B, 3 if plant.motor is not None else 0, 6))
    status = np.zeros((B, 3), dtype=np.int64)
    args = (ref, dist, np.zeros((1, 3)), dt, steps, ce, steps, False, Limits().pack())
    if not rows_kernel:
        # One configuration (what simulate() checks): the compiled loop the run itself uses, row by row,
        # so a first simulate() on a fresh machine compiles nothing more for its check.
        for b in range(B):
            kernels.integrate(
                *controller.flags(),
                C[b],
                PP[b],
                *plant.flags(),
                X[b],
                MEM[b],
                *args,
                out_x[b],
                out_tau[b],
                out_aux[b],
                np.empty((0, 9)),
                status[b],
            )
    else:
        kernels.integrate_rows(
            *controller.flags(),
            C,
            PP,
            *plant.flags(),
            X,
            MEM,
            *args,
            out_x,
            out_tau,
            out_aux,
            np.empty((B, 0, 9)),
            status,
            np.zeros(B, dtype=np.int64),
        )
    applied = out_aux[:, 0, 0:3] if plant.motor is not None else out_tau[:, 0, :]
    return (np.concatenate([X, MEM[:, 3:9]], axis=1) if ce else X), applied


def _steady_reference(pose: np.ndarray, vel: np.ndarray, dt: float, ce: int) -> np.ndarray:
    """The reference along the steady motion q(t) = pose + vel t over one period of the map, on the
    half-step grid t = k dt / 2 the compiled loop samples (positions, velocities, zero accelerations)."""
    steps = ce if ce else 1
    t = 0.5 * dt * np.arange(2 * steps + 1)
    ref = np.zeros((2 * steps + 1, 9))
    ref[:, 0:3] = pose + np.outer(t, vel)
    ref[:, 3:6] = vel
    return ref


def _balancing_torque(
    item: tuple[Controller, Plant], dt: float, ce: int, z0: np.ndarray, ref: np.ndarray, vel: np.ndarray
) -> np.ndarray:
    """The constant external joint torque d [N m] under which the motion at ``vel`` along ``ref`` is one of
    the map's trajectories: started at z0, the map ends its period at the velocity ``vel`` again.

    At speed the law's output at zero error is not what the motion needs (CGPD's -Kd qd brakes it, friction
    and the patient's spasticity act on it), so without d the state would leave the operating point within
    the period: on the patient plant CGPD's ankle crossed the smoothed friction's steep band in one 1 ms
    period, and the Jacobian saw that band's damping instead of the motion's loop. The first guess is what
    the motion needs (:func:`core.feasibility.needed_torque`) minus what the drive applies at z0; Newton's
    method on the velocity after one period refines it (what the guess leaves out: the torque's change over
    the period, the patient's passive torques). Started so, an adaptive law's error stays at zero, and so
    does its adaptation."""
    plant = item[1]
    zero = np.zeros(1, dtype=np.int64)

    def run(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        out, applied = _one_period([item], dt, ce, z0[None, :], zero, ref, d[None, :])
        return out[0, 3:6] - vel, applied[0]

    applied = run(np.zeros(3))[1]
    d = needed_torque(plant, z0[0:3], vel, np.zeros(3))[0] - applied
    r, _ = run(d)
    h = 1e-2  # N m: above rounding, and small enough to leave an adaptive law's parameters where they are
    S = np.column_stack([(run(d + h * np.eye(3)[k])[0] - r) / h for k in range(3)])
    for _ in range(2):
        d = d - np.linalg.solve(S, r)
        r, _ = run(d)
    return d


def _start(controller: Controller, plant: Plant, ce: int, pose: np.ndarray, vel: np.ndarray) -> np.ndarray:
    """The operating point z0 = [x, mem] of one configuration."""
    n_x = state_size(controller, plant)
    z0 = np.zeros(n_x + (6 if ce else 0))
    z0[0:3] = pose
    z0[3:6] = vel
    z0[9 : 9 + controller.theta.size] = controller.theta
    if plant.stiction is not None:
        # The bristles at their steady deflection for this velocity (relaxed at rest): g(v) sgn(v) / sigma0.
        f = plant.friction
        assert f is not None  # Plant refuses stiction without friction (its __post_init__)
        g = f.Fc + (f.Fs - f.Fc) * np.exp(-((vel / f.stribeck_velocity) ** 2))
        z0[n_x - 3 : n_x] = g * np.sign(vel) / plant.stiction.sigma0
    if plant.motor is not None:
        # Start the currents at the static holding value so the drive is not saturated by the start.
        body = plant.rigid_body
        G = np.empty(3)
        kernels.gravity_vector(body.pack(), np.ascontiguousarray(pose), G)
        z0[6:9] = G / (plant.motor.Kg * plant.motor.Km)
    if ce:
        z0[n_x : n_x + 3] = pose
        z0[n_x + 3 : n_x + 6] = vel
    return z0


def _radii_at(
    items: list[tuple[Controller, Plant]], dt: float, ce: int, pose: np.ndarray, vel: np.ndarray
) -> list[float]:
    """Spectral radius of each configuration's one-period map at (pose, vel): central differences of
    every configuration in one batch call (the configurations must model the same parts). At speed the
    map is linearised along the steady motion pose + vel t, held by each configuration's balancing torque
    (:func:`_balancing_torque`), so its Jacobian is that of the motion's loop, as the margins'
    (:mod:`core.margins`) is."""
    Z0 = np.stack([_start(c, p, ce, pose, vel) for c, p in items])
    n_z = Z0.shape[1]
    ref = _steady_reference(pose, vel, dt, ce)
    moving = bool(np.any(vel))
    D = [_balancing_torque(it, dt, ce, z0, ref, vel) if moving else np.zeros(3) for it, z0 in zip(items, Z0)]
    # The motor-current states are constant without a motor: leave them out.
    active = [k for k in range(n_z) if items[0][1].motor is not None or not 6 <= k < 9]
    # Rows 2k and 2k + 1 of each configuration's block perturb component k up and down.
    H = 1e-6 * np.maximum(1.0, np.abs(Z0))
    Z = np.repeat(Z0, 2 * n_z, axis=0)
    k = np.arange(n_z)
    for i in range(len(items)):
        Z[i * 2 * n_z + 2 * k, k] += H[i]
        Z[i * 2 * n_z + 2 * k + 1, k] -= H[i]
    if not moving:  # one batch call: no configuration needs a torque of its own
        rows = np.repeat(np.arange(len(items)), 2 * n_z)
        out = _one_period(items, dt, ce, Z, rows, ref, np.zeros((1, 3)), rows_kernel=len(items) > 1)[0]
    else:  # a call per configuration (the loop's external torque is one for all its rows)
        block_rows = np.zeros(2 * n_z, dtype=np.int64)
        out = np.concatenate(
            [
                _one_period(
                    [it], dt, ce, Z[i * 2 * n_z : (i + 1) * 2 * n_z], block_rows, ref, D[i][None, :], len(items) > 1
                )[0]
                for i, it in enumerate(items)
            ]
        )
    radii = []
    for i in range(len(items)):
        block = out[i * 2 * n_z : (i + 1) * 2 * n_z]
        J = ((block[0::2] - block[1::2]) / (2 * H[i])[:, None]).T[np.ix_(active, active)]
        radii.append(float(np.max(np.abs(np.linalg.eigvals(J)))) if np.all(np.isfinite(J)) else float("inf"))
    return radii


def _linearisable(plant: Plant) -> Plant:
    """The plant without encoder quantisation and noise (no derivative; the velocity filter stays)."""
    if plant.encoder is None:
        return plant
    return replace(plant, encoder=Encoder(resolution=0.0, noise_std=0.0, velocity_filter=plant.encoder.velocity_filter))


def _operating_points(plant: Plant, poses, reference) -> list[tuple[np.ndarray, np.ndarray]]:
    """(q, qd) points to linearise about: the given poses at rest, or the rest pose
    and the reference's planned states; with friction, each again at a speed past
    the friction's smoothing band, where the steep slope of the smoothed static
    friction (which damps the loop at rest) is gone and only the viscous part is left."""
    if poses is None:
        reference = reference if reference is not None else Step([0.0, 0.0, 0.0])
        T = reference.duration if np.isfinite(reference.duration) else 2 * np.pi
        q, qd, _ = reference.evaluate(np.linspace(0.0, T, 5))
        points = [(np.zeros(3), np.zeros(3))] + [(q[k], qd[k]) for k in range(q.shape[0])]
    else:
        points = [(np.asarray(p, dtype=float), np.zeros(3)) for p in poses]
    if plant.friction is not None:
        v = 5.0 * np.asarray(plant.friction.smoothing)
        points += [(q, np.where(np.abs(w) < v, v, w)) for q, w in points]
    return points


#: Spectral radii already computed, by configuration (a pure function of the packed controller,
#: its adaptive state, the packed plant, the step, the rate and the operating points), so a
#: configuration simulated again (a benchmark, a notebook cell re-run) is not linearised again.
_RADII: OrderedDict[tuple, list[float]] = OrderedDict()
_RADII_SIZE = 512


def _radii(
    controller: Controller, plant: Plant, dt: float, ce: int, points: list[tuple[np.ndarray, np.ndarray]]
) -> list[float]:
    key = (
        controller.kind,
        controller.pack().tobytes(),
        np.asarray(controller.theta).tobytes(),
        plant.pack().tobytes(),
        tuple(f is None for f in plant.flags()),
        float(dt),
        ce,
        np.array(points).tobytes(),
    )
    radii = _RADII.get(key)
    if radii is None:
        radii = [_radii_at([(controller, plant)], dt, ce, q, v)[0] for q, v in points]
        _RADII[key] = radii
        if len(_RADII) > _RADII_SIZE:
            _RADII.popitem(last=False)
    else:
        _RADII.move_to_end(key)
    return list(radii)


def _report(
    controller: Controller, radii: list[float], points: list, dt: float, ce: int, control_rate: float | None
) -> StabilityReport:
    """The verdict and its message from the radii at the operating points."""
    poses = [q for q, _ in points]
    worst = int(np.argmax(radii))
    rho = radii[worst]
    period = dt * (ce if ce else 1)
    growth = np.log(rho) / period if np.isfinite(rho) and rho > 0 else float("inf")
    stable = bool(growth <= MAX_GROWTH_RATE)
    mode = "continuous" if ce == 0 else f"sampled at {control_rate:g} Hz"
    if stable:
        msg = f"stable: spectral radius {rho:.6f} ({mode}, dt = {dt * 1e3:g} ms)"
    elif ce == 0:
        msg = (
            f"unstable: the RK4 step dt = {dt * 1e3:g} ms is too large for {controller.name} with these gains "
            f"on this plant (spectral radius {rho:.6g} per step: growth {growth:.3g}/s > {MAX_GROWTH_RATE:g}/s "
            f"at pose {np.round(poses[worst], 3).tolist()} rad); use a smaller dt or lower derivative gains"
        )
    else:
        msg = (
            f"unstable: {controller.name} with these gains sampled at {control_rate:g} Hz diverges on this plant "
            f"(spectral radius {rho:.6g} per {period * 1e3:g} ms: growth {growth:.3g}/s > {MAX_GROWTH_RATE:g}/s at "
            f"pose {np.round(poses[worst], 3).tolist()} rad); raise the control rate or "
            f"{controller.sampled_remedy}"
        )
    return StabilityReport(
        stable=stable,
        spectral_radius=rho,
        growth_rate=float(growth),
        worst_pose=poses[worst],
        mode=mode,
        message=msg,
        radii=list(radii),
    )


def check_stability(
    controller: Controller,
    plant: Plant | None = None,
    *,
    dt: float = DEFAULT_DT,
    control_rate: float | None = None,
    poses: Sequence[Sequence[float] | np.ndarray] | None = None,
    reference: Trajectory | None = None,
) -> StabilityReport:
    """Linearised discrete closed-loop stability at a few operating poses.

    Parameters
    ----------
    poses
        Joint poses [rad] to linearise about at rest; default: q = 0 at rest and
        the reference's planned (q, qd) at five instants of its duration. With
        friction each point is also taken at a speed past the smoothing band.
    """
    plant = _linearisable(plant if plant is not None else Plant())
    ce = _ctrl_every(dt, control_rate)
    points = _operating_points(plant, poses, reference)
    return _report(controller, _radii(controller, plant, dt, ce, points), points, dt, ce, control_rate)


def check_stability_many(
    controllers: Sequence[Controller],
    plants: Sequence[Plant],
    *,
    dt: float = DEFAULT_DT,
    control_rate: float | None = None,
    reference: Trajectory | None = None,
) -> list[StabilityReport]:
    """:func:`check_stability` of each (controller, plant) pair, linearised together (one batch call per
    operating point: a population of patients is checked at the cost of a few single checks). The
    controllers must be of one class and the plants model the same parts with the same friction."""
    if len(controllers) != len(plants) or not controllers:
        raise ValueError("controllers/plants: need as many plants as controllers, at least one")
    plants = [_linearisable(p) for p in plants]
    if len({c.kind for c in controllers}) != 1 or len({tuple(f is None for f in p.flags()) for p in plants}) != 1:
        raise ValueError("controllers/plants: one controller class and plants that model the same parts")
    ce = _ctrl_every(dt, control_rate)
    points = _operating_points(plants[0], None, reference)
    if any(_operating_points(p, None, reference)[-1][1].tobytes() != points[-1][1].tobytes() for p in plants):
        raise ValueError("plants: the friction's smoothing (where the check linearises at speed) must be shared")
    items = list(zip(controllers, plants))
    radii = np.array([_radii_at(items, dt, ce, q, v) for q, v in points]).T  # (configurations, points)
    return [_report(c, list(r), points, dt, ce, control_rate) for c, r in zip(controllers, radii)]


def refuse_unstable(controller: Controller, plant: Plant | None = None, **kwargs) -> StabilityReport:
    """:func:`assert_stable` for :func:`core.simulate.simulate`: the refusal also says how to run it anyway."""
    report = check_stability(controller, plant, **kwargs)
    if not report.stable:
        raise UnstableConfiguration(f"{report.message} (simulate(..., check=False) runs it anyway)")
    return report


def assert_stable(controller: Controller, plant: Plant | None = None, **kwargs) -> StabilityReport:
    """:func:`check_stability`, raising :class:`UnstableConfiguration` when it fails."""
    report = check_stability(controller, plant, **kwargs)
    if not report.stable:
        raise UnstableConfiguration(report.message)
    return report
