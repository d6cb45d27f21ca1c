"""Stability of the coupled robot-patient loop of the therapy modes, over the patient's stiffness range.

:mod:`core.stability` linearises the compiled robot loop; with a patient who takes part the loop
also closes through him: his voluntary stiffness K_h and damping B_h act on the error he perceives
after his reaction delay d and through his activation bandwidth, and a stiff, late patient on a
compliant robot oscillates (as a person's own clonus does). This module linearises the coupled
system about poses of the plan (:func:`_plan_points`), independently of the simulation (the tests compare the two)::

    M(q0) δq̈ = τ_r + a - G'(q0) δq - D_f δq̇
    τ_r      = [c_g Ĝ_r' + g (Ĝ_l' - K) - λ K_res] δq + [-g B - λ B_res + D̂_f] v̂ - K_f τ_s - K_i z_f
    ż_f      = τ_s - z_f / τ_l                         (the force feedback's leaky integral)
    (τ_s + 1.5 T_s) τ̇_s = τ_int - τ_s,  τ_int = M_l δq̈ + G_l' δq - τ_patient
    τ_v v̂'   = δq̇ - v̂                                 (velocity estimate: filter + one sample)
    τ_b ȧ    = -a + w,  τ_patient = a - c δq̇          (activation; muscle viscosity, no delay)
    w        = e^{-s d} [(-s K_h + (1 - g) G_l') δq - s B_h δq̇ + z]   (delay: Padé approximant, order 3)
    ż        = -s K_I v_d² δq - z / τ_f               (tracking intention, :mod:`core.active_patient`)

(g a diagonal matrix: the law's guidance, and 1 at the joints it holds, where λ, K_f and K_i are 0:
``Impedance.held``)

(G' = ∂G/∂q of the plant, Ĝ' of the nominal models; D_f, D̂_f the friction's slope in the plant and
in the law's compensation, taken both at rest, where the smoothed static friction is steep, and at
speed, where only the viscous part is left; the drive is taken as an ideal torque source and the
patient's torque limit is not active, small signals, nor the clip of his tracking intention; the
sensor's reading τ_s, there only with force feedback K_f, is its first-order filter with the one-sample
read and hold as extra lag, and the sampled loop it closes through the rigid body, which a lag cannot
represent, is checked apart by :func:`sensor_loop_radius`. The intention adds b̂ q̇_d to his drive with
b̂' = s K_I e(t - d) q̇_d - b̂ / τ_f; its small-signal part, z = q̇_d δb̂, is frozen at the plan's
largest speed v_d per joint (the worst instant: the loop gain s K_I q̇_d² is largest there; zero at rest
and for a plan that holds a pose) and integrated before the delay instead of after it (the same transfer
function); G_l' is the leg's own gravity stiffness, which the patient's internal model cancels after his
delay). The patient's strength s runs over [strength / 4, strength] (he may try less than he can; a
patient trying nothing is a passive leg, whose fall in a mode without guidance is not an oscillation),
the guidance over the law's range (the assist-as-needed bounds, else its fixed value) and the load scale
over its bounds. A configuration is refused when some eigenvalue grows faster than
:data:`core.stability.MAX_GROWTH_RATE`; the refusal names a remedy found by trying the candidates in
turn (more robot damping, more guidance, less stiffness).

The patient's trial-to-trial memory (:mod:`core.motor_learning`) is updated only between
repetitions: within one it is a fixed torque over time, an input of the loop above, not part of it,
so it changes none of its eigenvalues. What it adds is the map from one repetition to the next,
checked by :func:`learning_radius` (iterative-learning-control convergence, Bristow et al. 2006): per
harmonic ω_m = 2π m / T of the repetition (m = 0 .. n/2, n phase samples), with P(jω) the closed
loop above from his feed-forward torque (entering his activation, not delayed) to the joint angle,
the map of the two memories [u^f; u^s] is Φ = [[A_f I - B_f Z P, -B_f Z P], [-B_s Z P, A_s I - B_s Z P]]
(Z = diag(Z_i(jω)) his model of his limb, :func:`core.motor_learning.limb_impedance`); it converges
(the repetition-to-repetition error settles) when the spectral radius
ρ(Φ) < 1 at every harmonic and grid point. Neglected: the phase samples' zero-phase smoothing (box
mean and linear interpolation, gain <= 1), the central difference his acceleration is taken by (it
reads sin(ωh)/(ωh) of the true jω) and the clip at his strength.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import control
import numpy as np

from core import kernels
from core.active_patient import ActivePatient, TorqueSensor
from core.control.assist_as_needed import AssistAsNeeded
from core.control.impedance import Impedance
from core.params import LegParams
from core.plant import Plant, leg_segments
from core.stability import MAX_GROWTH_RATE, UnstableConfiguration
from core.trajectory import Trajectory

PADE_ORDER = 3


@dataclass
class CoupledReport:
    """Worst growth rate [1/s] over the grid, where it occurred and the remedy when refused."""

    growth_rate: float
    strength: float
    guidance: float
    pose: np.ndarray
    stable: bool
    remedy: str = ""
    #: ρ(Φ) of the patient's trial-to-trial learning (:func:`learning_radius`); nan when he does not learn
    learning_radius: float = float("nan")
    #: the sampled force-feedback loop's spectral radius (:func:`sensor_loop_radius`); nan without force feedback
    sensor_radius: float = float("nan")

    def __bool__(self) -> bool:
        return self.stable


def _gravity_jacobian(pack: np.ndarray, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    J = np.zeros((3, 3))
    gp, gm = np.empty(3), np.empty(3)
    for k in range(3):
        dq = np.zeros(3)
        dq[k] = h
        kernels.gravity_vector(pack, q + dq, gp)
        kernels.gravity_vector(pack, q - dq, gm)
        J[:, k] = (gp - gm) / (2 * h)
    return J


def _pade(delay: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    if delay <= 0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1))
    num, den = control.pade(delay, PADE_ORDER)
    sys = control.tf2ss(control.tf(num, den))
    return np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C), np.asarray(sys.D)


def coupled_matrix(
    controller: Impedance,
    plant: Plant,
    patient: ActivePatient,
    *,
    strength: float,
    guidance: float,
    load: float,
    pose: np.ndarray,
    control_rate: float,
    moving: bool = False,
    plan_speed: Sequence[float] | float = 0.0,
    sensor: TorqueSensor | None = None,
) -> np.ndarray:
    """The state matrix of the linearised coupled loop (module docstring) at one point of the grid;
    ``plan_speed`` is v_d [rad/s], where the tracking intention's gain is frozen; ``sensor`` the torque
    sensor the law's force feedback reads (default :class:`~core.active_patient.TorqueSensor`)."""
    pp = plant.pack()
    body = pp[kernels.P_BODY : kernels.P_BODY + 16]
    M = np.empty((3, 3))
    kernels.mass_matrix(body, pose, M)
    c = controller.pack()
    Gp = _gravity_jacobian(body, pose)
    Gr = _gravity_jacobian(c[kernels.C_BODY : kernels.C_BODY + 16], pose)
    Gl = _gravity_jacobian(c[34:50], pose) if controller.guided_model is not None else np.zeros((3, 3))
    Gleg = _gravity_jacobian(controller.guided_model.pack(), pose) if controller.guided_model is not None else Gl
    K, B = controller.Kp, controller.Kd
    kres, bres, _ = controller.load_terms()
    gj = np.diag(controller.joint_guidance(guidance))  # 1 at the joints the law holds
    Kq = (Gr if controller.gravity_compensation else 0.0) + gj @ (Gl - K) - load * np.diag(kres)
    Df = np.zeros(3)
    Dhat = np.zeros(3)
    if plant.friction is not None:
        f = plant.friction
        Df = f.b + (0.0 if moving else f.Fs / f.smoothing)
        if controller.friction is not None:
            fh = controller.friction
            Dhat = fh.b + (0.0 if moving else fh.Fc / fh.smoothing)
    Kv = -gj @ B - load * np.diag(bres) + np.diag(Dhat)
    Ts = 1.0 / control_rate
    tau_v = (plant.encoder.velocity_filter if plant.encoder is not None else 0.0) + Ts
    tau_b = 1.0 / (2 * np.pi * patient.bandwidth_hz)
    Kh = strength * np.asarray(patient.stiffness)
    Bh = strength * np.asarray(patient.damping)
    Ki = strength * np.asarray(patient.effort_gain) * np.broadcast_to(np.asarray(plan_speed, dtype=float), (3,)) ** 2
    cc = np.asarray(patient.co_contraction)
    Ap, Bp, Cp, Dp = _pade(patient.delay_s)
    npd = Ap.shape[0]
    # a tracking-intention state only where it has a gain (else its bare forgetting mode -1/τ_f, which
    # nothing excites, would be reported as the slowest mode of the loop)
    zj = [i for i in range(3) if Ki[i] > 0]
    nz = len(zj)
    p0 = 12 + nz
    kf = np.asarray(controller.force_feedback, dtype=float)
    ki = np.asarray(controller.force_integral, dtype=float)
    ns = 3 if np.any(kf > 0) or np.any(ki > 0) else 0
    nfi = 3 if np.any(ki > 0) else 0
    s0 = p0 + 3 * npd
    n = s0 + ns + nfi
    A = np.zeros((n, n))
    Minv = np.linalg.inv(M)
    iq, iv, ie, ia = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
    A[iq, iv] = np.eye(3)
    A[iv, iq] = Minv @ (Kq - Gp)
    A[iv, iv] = -Minv @ np.diag(Df + cc)
    A[iv, ie] = Minv @ Kv
    A[iv, ia] = Minv  # (the viscosity c acts on δq̇ directly, in A[iv, iv])
    A[ie, iv] = np.eye(3) / tau_v
    A[ie, ie] = -np.eye(3) / tau_v
    for k, i in enumerate(zj):
        A[12 + k, i] = -Ki[i]
        A[12 + k, 12 + k] = -1.0 / patient.effort_forgetting_s
    Yq = -np.diag(Kh) + (np.eye(3) - gj) @ Gleg * (strength > 0)
    for i in range(3):
        # y_i = [Yq δq]_i - Bh_i δq̇_i + z_i; w_i = Cp x_i + Dp y_i; τ_b ȧ_i = -a_i + w_i
        y = np.zeros(n)
        y[0:3] = Yq[i]
        y[3 + i] = -Bh[i]
        if i in zj:
            y[12 + zj.index(i)] = 1.0
        row = 9 + i
        A[row, row] += -1.0 / tau_b
        A[row, :] += Dp[0, 0] * y / tau_b
        if npd:
            px = slice(p0 + i * npd, p0 + (i + 1) * npd)
            A[row, px] += Cp[0] / tau_b
            A[px, px] = Ap
            A[px, :] += np.outer(Bp[:, 0], y)
    if ns:
        # force feedback: τ_r -= k_f τ_s, with τ_s the sensor's reading of τ_int = M_l δq̈ + G_l' δq - (a - c δq̇)
        # through its bandwidth, read one control sample late and held (a lag τ_s + 1.5 T_s)
        sensor = sensor if sensor is not None else TorqueSensor()
        tau_s = (0.0 if np.isinf(sensor.bandwidth_hz) else 1.0 / (2 * np.pi * sensor.bandwidth_hz)) + 1.5 * Ts
        isn = slice(s0, s0 + 3)
        A[iv, isn] = -Minv @ np.diag(kf)
        if nfi:
            # its leaky integral z' = τ_s - z / τ_l acting through -k_i z (the clip is not active: small signals)
            iz = slice(s0 + 3, s0 + 6)
            A[iv, iz] = -Minv @ np.diag(ki)
            A[iz, isn] = np.eye(3)
            A[iz, iz] = -np.eye(3) / controller.force_leak_s
        T = _leg_mass(plant, pose) @ A[iv, :]
        T[:, iq] += _gravity_jacobian(_leg(plant).pack(), pose)
        T[:, ia] -= np.eye(3)
        T[:, iv] += np.diag(cc)
        A[isn, :] = T / tau_s
        A[isn, isn] -= np.eye(3) / tau_s
    return A


def sensor_loop_radius(
    controller: Impedance, plant: Plant, pose: np.ndarray, control_rate: float, sensor: TorqueSensor | None = None
) -> float:
    """Spectral radius of the sampled force-feedback loop (module docstring): the drive torque
    -k_f τ_s[k-1] - k_i z[k-1] reaches the cuffs at once through the rigid body (τ_int = M_l M^-1 τ_drive
    + ...), the sensor's first-order filter, updated once per control sample with a = T_s / (τ_s + T_s),
    reads it, and the integral steps on the reading (ρ_l = 1 - T_s / τ_l)::

        τ_s[k] = ((1 - a) I - a L K_f) τ_s[k-1] - a L K_i z[k-1] + (slow terms),   L = M_l M^-1
        z[k]   = T_s τ_s[k-1] + ρ_l z[k-1]

    stable when the radius of that map is below 1; nan when the law has no force feedback. Without the
    integral the map is the first line alone. With it, one eigenvalue per joint is the integral's slow
    decay, just below 1 (0.99 at k_i = 20 /s: a rate of -10 /s), so the radius then says whether the
    map is stable, not how fast the sensor's ringing dies out."""
    kf = np.asarray(controller.force_feedback, dtype=float)
    ki = np.asarray(controller.force_integral, dtype=float)
    if not (np.any(kf > 0) or np.any(ki > 0)):
        return float("nan")
    sensor = sensor if sensor is not None else TorqueSensor()
    Ts = 1.0 / control_rate
    tau_s = 0.0 if np.isinf(sensor.bandwidth_hz) else 1.0 / (2 * np.pi * sensor.bandwidth_hz)
    a = Ts / (tau_s + Ts)
    M = np.empty((3, 3))
    kernels.mass_matrix(plant.pack()[kernels.P_BODY : kernels.P_BODY + 16], pose, M)
    L = _leg_mass(plant, pose) @ np.linalg.inv(M)
    F = (1.0 - a) * np.eye(3) - a * L @ np.diag(kf)
    if np.any(ki > 0):
        F = np.block([[F, -a * L @ np.diag(ki)], [Ts * np.eye(3), (1.0 - Ts / controller.force_leak_s) * np.eye(3)]])
    return float(np.abs(np.linalg.eigvals(F)).max())


def _learning_inputs(A: np.ndarray, tau_b: float) -> tuple[np.ndarray, np.ndarray]:
    """(B_u, C) of :func:`learning_radius`: his feed-forward torque enters his activation (rows 9-11 of
    :func:`coupled_matrix`, through 1 / τ_b, no delay); the output is the joint angle δq."""
    B = np.zeros((A.shape[0], 3))
    B[9:12, :] = np.eye(3) / tau_b
    C = np.zeros((3, A.shape[0]))
    C[:, 0:3] = np.eye(3)
    return B, C


def learning_radius(
    A: np.ndarray, patient: ActivePatient, strength: float, period: float, inertia: np.ndarray
) -> tuple[float, float]:
    """(max ρ(Φ), the frequency [Hz] where it occurs) of the trial-to-trial map at the linearised loop
    ``A`` (:func:`coupled_matrix`) for a repetition of ``period`` s; ``inertia`` the diagonal of his leg's
    mass matrix at the pose (module docstring)."""
    from core.motor_learning import limb_impedance, n_bins

    tau_b = 1.0 / (2 * np.pi * patient.bandwidth_hz)
    Bu, C = _learning_inputs(A, tau_b)
    (af, as_), (bf, bs) = patient.learning_retention, patient.learning_rate
    Kh = strength * np.asarray(patient.stiffness)
    Bh = strength * np.asarray(patient.damping)
    eye = np.eye(A.shape[0])
    worst = (0.0, 0.0)
    for m in range(n_bins(period, patient.learning_bin_s) // 2 + 1):
        w = 2 * np.pi * m / period
        P = C @ np.linalg.solve(1j * w * eye - A, Bu)
        ZP = np.diag(limb_impedance(inertia, np.asarray(patient.co_contraction), Bh, Kh, w)) @ P
        Phi = np.block([[af * np.eye(3) - bf * ZP, -bf * ZP], [-bs * ZP, as_ * np.eye(3) - bs * ZP]])
        rho = float(np.abs(np.linalg.eigvals(Phi)).max())
        if rho > worst[0]:
            worst = (rho, w / (2 * np.pi))
    return worst


def _leg(plant: Plant) -> LegParams:
    """The patient's leg segments on the robot's links (:func:`core.plant.leg_segments`)."""
    if plant.patient is None:
        raise ValueError("plant: the coupled check needs the patient's leg on the robot (Plant.patient)")
    return leg_segments(plant.body, plant.patient)


def _leg_mass(plant: Plant, pose: np.ndarray) -> np.ndarray:
    """The patient's leg's own mass matrix at ``pose`` (:func:`core.plant.leg_segments`)."""
    M = np.empty((3, 3))
    kernels.mass_matrix(_leg(plant).pack(), pose, M)
    return M


def _leg_inertia(plant: Plant, pose: np.ndarray) -> np.ndarray:
    """The diagonal of the patient's leg's own mass matrix at ``pose`` (his internal model of it)."""
    return np.diag(_leg_mass(plant, pose)).copy()


def _grid(controller: Impedance, patient: ActivePatient) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    strengths = np.linspace(patient.strength / 4, patient.strength, 4) if patient.strength > 0 else np.zeros(1)
    on, _f, _k, gmin, gmax = controller._adaptation()
    guid = np.linspace(gmin, gmax, 3) if on > 0.5 else np.array([controller.guidance])
    eff = controller._effort()
    loads = np.array([eff[3], eff[4]]) if eff[0] > 0.5 else np.array([controller.load_scale])
    return strengths, guid, loads


#: Time step [s] at which the plan is scanned for the poses and the speed the check linearises at
PLAN_SCAN_S = 0.01
#: At most this many scan points (a plan longer than 2000 s is scanned more coarsely)
PLAN_SCAN_MAX = 200_001


def _plan_scan(reference: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """``(q_d, q̇_d)`` over the whole plan at :data:`PLAN_SCAN_S`: a fixed resolution, so that a plan of
    repeated cycles gives the same poses and speeds whatever its number of repetitions."""
    T = reference.duration if np.isfinite(reference.duration) else 2 * np.pi
    n = int(min(max(np.ceil(T / PLAN_SCAN_S), 1) + 1, PLAN_SCAN_MAX))
    q, qd, _ = reference.evaluate(np.linspace(0.0, T, n))
    return q, qd


def _plan_points(q0, reference: Trajectory | None) -> tuple[list[np.ndarray], np.ndarray]:
    """(the poses the check linearises at, the plan's largest |q̇_d| per joint [rad/s]) from one scan of
    the plan (:func:`_plan_scan`; zero speed without a plan). The poses: the rest pose and, along the
    plan, those at which each joint reaches its extremes and its peak speed (the first time it does): the
    range's ends, where the gravity stiffness and the leg's inertia take their extreme values, and the
    instant the tracking intention's gain is largest. Neither depends on the plan's length (repeating a
    cycle adds no pose)."""
    poses = [np.broadcast_to(np.asarray(q0, dtype=float), (3,)).copy()]
    if reference is None:
        return poses, np.zeros(3)
    q, qd = _plan_scan(reference)
    picks = set()
    for j in range(3):
        picks |= {int(np.argmin(q[:, j])), int(np.argmax(q[:, j])), int(np.argmax(np.abs(qd[:, j])))}
    for k in sorted(picks):
        if not any(np.allclose(q[k], p, atol=1e-6) for p in poses):
            poses.append(q[k].copy())
    return poses, np.abs(qd).max(axis=0)


def _worst(
    controller, plant, patient, control_rate, poses, speed, sensor=None
) -> tuple[float, float, float, np.ndarray, float]:
    """(worst growth rate, its strength, guidance and pose, the worst ρ of the trial-to-trial map or nan)."""
    strengths, guid, loads = _grid(controller, patient)
    worst = (-np.inf, 0.0, 0.0, poses[0])
    period = controller.repetition[1]
    learns = patient.learning and patient.strength > 0 and np.isfinite(period)
    rho = 0.0 if learns else float("nan")
    for pose in poses:
        for s in strengths:
            for g in guid:
                for lam in loads:
                    for moving in (False, True) if plant.friction is not None else (False,):
                        A = coupled_matrix(
                            controller,
                            plant,
                            patient,
                            strength=s,
                            guidance=g,
                            load=lam,
                            pose=pose,
                            control_rate=control_rate,
                            moving=moving,
                            plan_speed=speed,
                            sensor=sensor,
                        )
                        rate = float(np.linalg.eigvals(A).real.max())
                        if rate > worst[0]:
                            worst = (rate, float(s), float(g), pose)
                        if learns and s > 0:
                            rho = max(rho, learning_radius(A, patient, float(s), period, _leg_inertia(plant, pose))[0])
    return (*worst, rho)


def _remedies(controller: Impedance) -> list[tuple[str, Impedance]]:
    out = []
    for f in (2.0, 4.0):
        c = _copy(controller, Kd=controller.Kd * f)
        out.append((f"raise the robot's damping B x{f:g} (to {np.diag(c.Kd).round(1).tolist()} N m s/rad)", c))
    for g in (0.5, 1.0):
        if controller.guidance < g:
            c = _copy(controller, guidance=g)
            out.append((f"raise the guidance to at least {g * 100:.0f} % (the robot's damping then acts)", c))
    c = _copy(controller, Kp=controller.Kp / 2)
    out.append((f"lower the robot's stiffness K by half (to {np.diag(c.Kp).round(1).tolist()} N m/rad)", c))
    return out


def _copy(controller: Impedance, **attrs) -> Impedance:
    import copy

    c = copy.copy(controller)
    for k, v in attrs.items():
        setattr(c, k, v)
    if "guidance" in attrs and isinstance(c, AssistAsNeeded):
        c.guidance_min = max(c.guidance_min, attrs["guidance"])
        c.guidance_max = max(c.guidance_max, c.guidance_min)
    return c


def check_coupled_stability(
    controller: Impedance,
    plant: Plant,
    patient: ActivePatient,
    *,
    control_rate: float = 1000.0,
    q0: Sequence[float] | float = 0.0,
    reference: Trajectory | None = None,
    sensor: TorqueSensor | None = None,
) -> CoupledReport:
    """The worst growth rate of the coupled loop over the patient's stiffness range (module docstring);
    ``sensor`` the torque sensor a law with force feedback reads."""
    poses, speed = _plan_points(q0, reference)
    rate, s, g, pose, rho = _worst(controller, plant, patient, control_rate, poses, speed, sensor)
    rs = max((sensor_loop_radius(controller, plant, p, control_rate, sensor) for p in poses), default=float("nan"))
    stable = rate <= MAX_GROWTH_RATE and not rho >= 1.0 and not rs >= 1.0
    remedy = ""
    if (
        rs >= 1.0
        and np.any(controller.force_integral > 0)
        and max(
            sensor_loop_radius(_copy(controller, force_integral=np.zeros(3)), plant, p, control_rate, sensor)
            for p in poses
        )
        < 1.0
    ):
        remedy = (
            f"lower the force feedback's integral gain k_i (now {controller.force_integral.tolist()} /s; the "
            f"sampled sensor loop rings at {rs:.2f} per sample)"
        )
    elif rs >= 1.0:
        kf = np.asarray(controller.force_feedback, dtype=float)
        remedy = (
            f"lower the force feedback k_f below {np.round(kf / rs, 2).tolist()} (the sampled sensor loop "
            f"rings at {rs:.2f} per sample)"
        )
    elif rate <= MAX_GROWTH_RATE and rho >= 1.0:
        remedy = "lower the patient's learning rate (his repetition-to-repetition learning would not settle)"
    elif not stable:
        remedy = "lower the patient's effort or stiffness, or use a mode with guidance"
        for text, cand in _remedies(controller):
            if _worst(cand, plant, patient, control_rate, poses, speed, sensor)[0] <= MAX_GROWTH_RATE:
                remedy = text
                break
    return CoupledReport(
        growth_rate=rate,
        strength=s,
        guidance=g,
        pose=pose,
        stable=stable,
        remedy=remedy,
        learning_radius=rho,
        sensor_radius=rs,
    )


def refuse_coupled_unstable(controller: Impedance, plant: Plant, patient: ActivePatient, **kwargs) -> CoupledReport:
    """:func:`check_coupled_stability`, raising :class:`~core.stability.UnstableConfiguration` when it fails."""
    rep = check_coupled_stability(controller, plant, patient, **kwargs)
    if rep.sensor_radius >= 1.0:
        raise UnstableConfiguration(
            f"{controller.name}: the force feedback on the torque sensor would oscillate (radius "
            f"{rep.sensor_radius:.3g} >= 1 of the sampled loop); remedy: {rep.remedy}"
        )
    if not rep and rep.growth_rate <= MAX_GROWTH_RATE:
        raise UnstableConfiguration(
            f"{controller.name} with this patient: his repetition-to-repetition learning would not settle (spectral "
            f"radius {rep.learning_radius:.3g} >= 1 of the trial-to-trial map); remedy: {rep.remedy}"
        )
    if not rep:
        raise UnstableConfiguration(
            f"{controller.name} with this patient would oscillate: the coupled loop grows at {rep.growth_rate:.3g} 1/s "
            f"with the patient at {rep.strength * 100:.0f} % strength and {rep.guidance * 100:.0f} % guidance "
            f"(delay {patient.delay_s * 1000:.0f} ms); remedy: {rep.remedy}"
        )
    return rep
