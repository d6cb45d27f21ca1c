"""Can the actuators perform a planned motion at all? (torque-speed feasibility)

Along the reference, the torque the joints must deliver is the plant's inverse
dynamics plus friction and spasticity at the planned velocity,

    τ_req(t) = M(q_d) q̈_d + V(q_d, q̇_d) + G(q_d) + τ_friction(q̇_d) + τ_spastic(q̇_d),

computed on the plant's rigid body (robot + patient's leg + rotor inertia).
A geared DC motor can deliver at most

    τ_max(q̇) = Kg Km min(i_max, (v_max - Ke Kg |q̇|) / Rm)

(the current limit, or the supply voltage minus the back-EMF). A reference
whose τ_req exceeds τ_max anywhere cannot be tracked by any controller; the
service refuses such a prescription before it moves anyone's leg.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core import kernels
from core.clinical import JOINTS
from core.plant import Plant
from core.trajectory import Trajectory


@dataclass
class Feasibility:
    """Per-joint peak required torque, the available torque there, and the verdict."""

    feasible: bool
    required_peak: np.ndarray  #: max |τ_req| per joint [N m]
    utilisation: np.ndarray  #: max over time of |τ_req| / τ_max per joint (inf without margin)
    worst_time: np.ndarray  #: when the utilisation peaks, per joint [s]
    message: str


def required_torque(plant: Plant, reference: Trajectory, t: np.ndarray) -> np.ndarray:
    """τ_req(t) of the module docstring, shape (len(t), 3) [N m]."""
    return needed_torque(plant, *reference.evaluate(np.asarray(t, dtype=float)))


def needed_torque(plant: Plant, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """τ_req of the module docstring at the states (q, q̇, q̈), each (n, 3): the joint torque that makes the
    plant move so [N m], shape (n, 3)."""
    q, qd, qdd = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, qd, qdd))
    pp = plant.pack()
    body = np.ascontiguousarray(pp[kernels.P_BODY : kernels.P_BODY + 16])
    M, V, G = np.empty((3, 3)), np.empty(3), np.empty(3)
    out = np.empty((q.shape[0], 3))
    for k in range(q.shape[0]):
        kernels.body_terms(body, 0, q[k, 0], q[k, 1], q[k, 2], qd[k, 0], qd[k, 1], qd[k, 2], M, V, G)
        out[k] = M @ qdd[k] + V + G
    if plant.friction is not None:
        f = plant.friction
        r = qd / f.stribeck_velocity
        out += (f.Fc + (f.Fs - f.Fc) * np.exp(-r * r)) * np.tanh(qd / f.smoothing) + f.b * qd
    if plant.spasticity is not None:
        s = plant.spasticity
        out += s.gain * np.maximum(np.abs(qd) - s.threshold, 0.0) * np.sign(qd)
    return out


def available_torque(plant: Plant, qd: np.ndarray) -> np.ndarray:
    """τ_max(q̇) of the module docstring, shape like ``qd`` (inf without a motor model)."""
    qd = np.asarray(qd, dtype=float)
    if plant.motor is None:
        return np.full(qd.shape, np.inf)
    m = plant.motor
    current = np.minimum(m.i_max, np.maximum(m.v_max - m.Ke * m.Kg * np.abs(qd), 0.0) / m.Rm)
    return m.Kg * m.Km * current


def check_feasibility(
    plant: Plant, reference: Trajectory, duration: float, *, margin: float = 0.9, samples_per_second: float = 200.0
) -> Feasibility:
    """Is τ_req <= ``margin`` τ_max along the first ``duration`` seconds of ``reference``?"""
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration: must be positive, got {duration}")
    if not 0 < margin <= 1:
        raise ValueError(f"margin: must be in (0, 1], got {margin}")
    t = np.linspace(0.0, duration, max(2, int(duration * samples_per_second) + 1))
    req = required_torque(plant, reference, t)
    _, qd, _ = reference.evaluate(t)
    avail = available_torque(plant, qd)
    util = np.abs(req) / (margin * avail)
    worst = util.argmax(axis=0)
    peak_util = util.max(axis=0)
    feasible = bool(np.all(peak_util <= 1.0))
    names = JOINTS
    if feasible:
        msg = "feasible: " + ", ".join(f"{n} needs {np.abs(req[:, j]).max():.1f} N m" for j, n in enumerate(names))
    else:
        j = int(np.argmax(peak_util))
        k = worst[j]
        msg = (
            f"infeasible: the {names[j]} must deliver {abs(req[k, j]):.1f} N m at t = {t[k]:.2f} s but its drive "
            f"gives at most {avail[k, j]:.1f} N m at that speed ({margin:.0%} margin applied)"
        )
    return Feasibility(feasible, np.abs(req).max(axis=0), peak_util, t[worst], msg)
