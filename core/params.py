"""Physical parameters of the leg, the actuators and the friction (Table 1).

All quantities are SI. Each parameter set is an immutable dataclass that
validates itself on construction and can be packed into the flat ``float64``
vector the compiled kernels (:mod:`core.kernels`) read.

Conventions (``docs/design.md``): link *i* has mass ``m_i``, length ``L_i``, centre
of mass at ``a_i`` from its joint along the link, and centroidal inertia
``m_i L_i**2 / 12`` (slender rod, the default) or 0 (point masses).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal, Sequence

import numpy as np

G_EARTH = 9.81

#: Table 1 of the paper, per joint (hip, knee, ankle).
TABLE1 = {
    "m": (3.2, 3.1, 0.25),
    "L": (0.4, 0.48, 0.33),
    "a": (0.2, 0.24, 0.165),
    "Fs": (0.9, 0.9, 0.9),
    "Fc": (0.8, 0.8, 0.8),
    "b": (1.2, 1.2, 1.2),
    "Km": (0.08, 0.08, 0.08),
    "Ke": (0.287, 0.287, 0.287),
    "Lm": (0.0026, 0.0026, 0.0026),
    "Rm": (1.2, 1.2, 1.2),
    "Im": (0.000025, 0.000025, 0.000025),
    "Kg": (19.0, 19.0, 19.0),
}

#: Layout of the packed body vector used by the kernels.
BODY_SIZE = 16  # m(3) L(3) a(3) I(3) g rotor(3)


def as_joint_vector(value: float | Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    """Return ``value`` as a finite float array of shape (3,), broadcasting a scalar.

    Raises
    ------
    ValueError
        If the value has the wrong shape or is not finite; the message names ``name``.
    """
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(3, float(arr))
    if arr.shape != (3,):
        raise ValueError(f"{name}: expected 3 values (hip, knee, ankle), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: values must be finite, got {arr.tolist()}")
    return arr.copy()


def _positive(arr: np.ndarray, name: str, allow_zero: bool = False) -> None:
    bad = arr < 0 if allow_zero else arr <= 0
    if np.any(bad):
        rel = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name}: every value must be {rel}, got {arr.tolist()}")


@dataclass(frozen=True)
class LegParams:
    """Rigid-body parameters of the three links (Table 1 defaults).

    Parameters
    ----------
    masses, lengths, com
        Per-link mass ``m_i`` [kg], length ``L_i`` [m] and centre-of-mass distance
        ``a_i`` from the joint [m]; ``0 <= a_i <= L_i``.
    inertia
        ``"rod"`` (centroidal ``m L**2/12``), ``"point"`` (0), or three explicit
        centroidal inertias [kg m^2] (used when a patient's segments are added).
    g
        Gravitational acceleration [m/s^2]; gravity points along -y.
    rotor_inertia
        Inertia added to each diagonal entry of M [kg m^2]; the reflected motor
        rotor inertia ``Kg**2 * Im`` when the actuator is modelled, else 0.
    """

    masses: np.ndarray = field(default_factory=lambda: np.array(TABLE1["m"]))
    lengths: np.ndarray = field(default_factory=lambda: np.array(TABLE1["L"]))
    com: np.ndarray = field(default_factory=lambda: np.array(TABLE1["a"]))
    inertia: Literal["rod", "point"] | Sequence[float] | np.ndarray = "rod"
    g: float = G_EARTH
    rotor_inertia: float | Sequence[float] | np.ndarray = 0.0

    def __post_init__(self) -> None:
        m = as_joint_vector(self.masses, "masses")
        L = as_joint_vector(self.lengths, "lengths")
        a = as_joint_vector(self.com, "com")
        _positive(m, "masses")
        _positive(L, "lengths")
        if np.any(a < 0) or np.any(a > L):
            raise ValueError(
                f"com: each centre of mass must lie on its link (0 <= a_i <= L_i), got a={a.tolist()}, L={L.tolist()}"
            )
        if isinstance(self.inertia, str):
            if self.inertia not in ("rod", "point"):
                raise ValueError(f"inertia: expected 'rod', 'point' or 3 values, got {self.inertia!r}")
        else:
            inertia = as_joint_vector(self.inertia, "inertia")
            _positive(inertia, "inertia", allow_zero=True)
            object.__setattr__(self, "inertia", inertia)
        if not np.isfinite(self.g) or self.g < 0:
            raise ValueError(f"g: must be finite and non-negative, got {self.g}")
        rotor = as_joint_vector(self.rotor_inertia, "rotor_inertia")
        _positive(rotor, "rotor_inertia", allow_zero=True)
        object.__setattr__(self, "masses", m)
        object.__setattr__(self, "lengths", L)
        object.__setattr__(self, "com", a)
        object.__setattr__(self, "g", float(self.g))
        object.__setattr__(self, "rotor_inertia", rotor)

    @property
    def centroidal_inertia(self) -> np.ndarray:
        """Centroidal inertia of each link about its COM [kg m^2]."""
        if isinstance(self.inertia, str):
            if self.inertia == "rod":
                return self.masses * self.lengths**2 / 12.0
            return np.zeros(3)
        return np.asarray(self.inertia, dtype=float)

    def with_rotor(self, motor: "MotorParams") -> "LegParams":
        """The same links with the motors' reflected rotor inertia ``Kg**2 Im`` added."""
        return replace(self, rotor_inertia=motor.reflected_inertia)

    def scaled(self, factor: float | Sequence[float]) -> "LegParams":
        """Masses and inertias scaled by ``factor`` (a model-mismatch helper)."""
        f = as_joint_vector(factor, "factor")
        _positive(f, "factor")
        return replace(self, masses=self.masses * f, inertia=self.centroidal_inertia * f)

    def pack(self) -> np.ndarray:
        """Flat vector ``[m, L, a, I, g, rotor]`` read by :mod:`core.kernels`."""
        return np.concatenate(
            [self.masses, self.lengths, self.com, self.centroidal_inertia, [self.g], self.rotor_inertia]
        )


#: One motor constant for torque and back-EMF [N m/A = V s/rad]. Table 1 gives Km = 0.08 N m/A but
#: Ke = 0.287 V s/rad; in SI they are the same constant (energy conservation: the power drawn by the
#: back-EMF, Ke w i, is the mechanical power Km i w), so Table 1's pair is physically inconsistent
#: (at 1 rad/s and 10 A on the joint, 54.5 W would go into the back-EMF and 15.2 W come out). The paper's
#: other numbers argue for Km: with Rm = 1.2 ohm and Im = 2.5e-5 kg m^2, Km = Ke = 0.08 gives the
#: mechanical time constant Rm Im / (Km Ke) = 4.7 ms, longer than the electrical Lm / Rm = 2.2 ms as
#: in DC motors of this size; 0.287 would give 0.36 ms, six times shorter than the electrical one, i.e.
#: a torque density (Km / sqrt(Rm) = 0.26 N m / sqrt(W)) far beyond a 25 g cm^2 rotor. Km = 0.08 also
#: keeps the drive's torque limit (Kg Km i_max = 45.6 N m) that the rest of the project quotes. What it
#: changes: the back-EMF at the joint, Ke Kg = 1.52 instead of 5.45 V s/rad (the 48 V supply's no-load
#: joint speed 31.6 instead of 8.8 rad/s), hence the torque-speed limit of :mod:`core.feasibility`, the
#: electrical energy of :func:`core.metrics.evaluate` and the drive's back-EMF feed-forward.
#: :meth:`MotorParams.paper_table1` keeps the paper's pair.
MOTOR_CONSTANT = TABLE1["Km"]


@dataclass(frozen=True)
class MotorParams:
    """Geared DC motor per joint (Table 1) and its drive limits.

    Electrical dynamics ``Lm di/dt = u - Rm i - Ke Kg qd``; joint torque
    ``Kg Km i``. By default ``Ke = Km`` (:data:`MOTOR_CONSTANT`, energy-consistent:
    u i = Km Kg qd i + Rm i^2 + d(Lm i^2 / 2)/dt); :meth:`paper_table1` is
    Table 1's inconsistent pair. The supply voltage and current limits are not in the paper:
    ``v_max = 48 V`` and ``i_max = 30 A`` are typical of a 48 V servo drive for a
    motor of this size and are stated assumptions. The drive runs a current
    loop (proportional gain ``current_gain`` [V/A] plus back-EMF and IR
    feed-forward), so controllers command torque as in the paper; with 6 V/A
    its time constant is Lm / (Rm + 6) = 0.36 ms (about 440 Hz bandwidth, a
    servo-drive current loop), which RK4 at 0.25 ms integrates to 2e-4 relative
    accuracy (tested).
    """

    Km: np.ndarray = field(default_factory=lambda: np.array(TABLE1["Km"]))
    Ke: np.ndarray = field(default_factory=lambda: np.array(MOTOR_CONSTANT))
    Lm: np.ndarray = field(default_factory=lambda: np.array(TABLE1["Lm"]))
    Rm: np.ndarray = field(default_factory=lambda: np.array(TABLE1["Rm"]))
    Im: np.ndarray = field(default_factory=lambda: np.array(TABLE1["Im"]))
    Kg: np.ndarray = field(default_factory=lambda: np.array(TABLE1["Kg"]))
    v_max: float | Sequence[float] = 48.0
    i_max: float | Sequence[float] = 30.0
    current_gain: float | Sequence[float] = 6.0

    def __post_init__(self) -> None:
        for name in ("Km", "Ke", "Lm", "Rm", "Im", "Kg", "v_max", "i_max", "current_gain"):
            arr = as_joint_vector(getattr(self, name), name)
            _positive(arr, name)
            object.__setattr__(self, name, arr)

    @classmethod
    def paper_table1(cls, **overrides) -> "MotorParams":
        """Table 1 as printed: Km = 0.08 N m/A with Ke = 0.287 V s/rad (not energy-consistent;
        see :data:`MOTOR_CONSTANT`)."""
        return cls(**{"Ke": np.array(TABLE1["Ke"]), **overrides})

    @property
    def back_emf_excess(self) -> np.ndarray:
        """``Ke - Km`` [V s/rad]: zero for a physical motor; the power the back-EMF draws beyond the
        mechanical output is ``(Ke - Km) Kg qd i``."""
        return self.Ke - self.Km

    @property
    def reflected_inertia(self) -> np.ndarray:
        """Rotor inertia seen at the joint, ``Kg**2 Im`` [kg m^2]."""
        return self.Kg**2 * self.Im

    @property
    def torque_limit(self) -> np.ndarray:
        """Largest joint torque the current limit allows, ``Kg Km i_max`` [N m]."""
        return self.Kg * self.Km * self.i_max

    @property
    def electrical_time_constant(self) -> np.ndarray:
        """``Lm / Rm`` [s] (2.17 ms for Table 1)."""
        return self.Lm / self.Rm

    def pack(self) -> np.ndarray:
        """Flat vector ``[Km, Ke, Lm, Rm, Kg, v_max, i_max, current_gain]`` (8 x 3)."""
        return np.concatenate([self.Km, self.Ke, self.Lm, self.Rm, self.Kg, self.v_max, self.i_max, self.current_gain])


@dataclass(frozen=True)
class FrictionParams:
    """Joint friction: static ``Fs``, Coulomb ``Fc``, viscous ``b`` (Table 1), Stribeck.

    ``tau_f(v) = (Fc + (Fs - Fc) exp(-(v/v_s)**2)) tanh(v/eps) + b v``

    The sign function is smoothed by ``tanh(v/eps)`` so that a fixed-step
    integrator can pass through zero velocity; ``eps`` bounds the stiffness
    this adds (slope ``Fs/eps`` at v = 0), which the stability check accounts for.
    """

    Fs: np.ndarray = field(default_factory=lambda: np.array(TABLE1["Fs"]))
    Fc: np.ndarray = field(default_factory=lambda: np.array(TABLE1["Fc"]))
    b: np.ndarray = field(default_factory=lambda: np.array(TABLE1["b"]))
    stribeck_velocity: float | Sequence[float] = 0.1
    smoothing: float | Sequence[float] = 0.05

    def __post_init__(self) -> None:
        for name in ("Fs", "Fc", "b"):
            arr = as_joint_vector(getattr(self, name), name)
            _positive(arr, name, allow_zero=True)
            object.__setattr__(self, name, arr)
        for name in ("stribeck_velocity", "smoothing"):
            arr = as_joint_vector(getattr(self, name), name)
            _positive(arr, name)
            object.__setattr__(self, name, arr)
        if np.any(self.Fs < self.Fc):
            raise ValueError(
                f"Fs: static friction must be >= Coulomb friction Fc, got Fs={self.Fs.tolist()}, Fc={self.Fc.tolist()}"
            )

    def pack(self) -> np.ndarray:
        """Flat vector ``[Fs, Fc, b, v_s, eps]`` (5 x 3)."""
        return np.concatenate([self.Fs, self.Fc, self.b, self.stribeck_velocity, self.smoothing])


@dataclass(frozen=True)
class LuGre:
    """Stick-slip friction (the LuGre model, Canudas de Wit, Olsson, Astrom & Lischinsky, IEEE TAC 40(3),
    1995) on Table 1's Fs, Fc and b (and the Stribeck velocity of :class:`FrictionParams`):

        dz/dt = v - sigma0 |v| z / g(v),   g(v) = Fc + (Fs - Fc) exp(-(v / v_s)^2)
        tau_f = sigma0 z + sigma1 dz/dt + b v

    z is the mean deflection of elastic "bristles" between the surfaces. In steady sliding
    tau_f = g(v) sgn(v) + b v, the Stribeck curve the smoothed model uses; at rest the bristles
    take up to Fs with only a presliding deflection z = tau / sigma0 (<= Fs / sigma0), so a joint
    sticks, which the smoothed ``tanh`` law (zero friction at v = 0) cannot do.

    ``sigma0`` [N m/rad] is the bristle stiffness: 1500 N m/rad gives a presliding deflection of at
    most 0.6 mrad (0.03 deg) at the joint and keeps the sliding-regime rate sigma0 |v| / g, which
    explicit RK4 must resolve (sigma0 |v| dt / Fc < 2.785), stable up to |v| = 5.9 rad/s at
    dt = 0.25 ms. The stability check linearises it about the planned motion; a transient much faster
    than planned (CGPD with Kp = 1800 on a 0.3 rad step reaches ~60 rad/s in 1 ms) leaves that range,
    and :func:`core.simulate.simulate` then warns that the run diverged. ``sigma1`` [N m s/rad] damps the bristles;
    0.5 N m s/rad, small beside the controllers' derivative gains. Neither is in the paper:
    stated assumptions of the size the LuGre literature gives for geared joints.
    """

    sigma0: float | Sequence[float] = 1500.0
    sigma1: float | Sequence[float] = 0.5

    def __post_init__(self) -> None:
        s0 = as_joint_vector(self.sigma0, "sigma0")
        _positive(s0, "sigma0")
        s1 = as_joint_vector(self.sigma1, "sigma1")
        _positive(s1, "sigma1", allow_zero=True)
        object.__setattr__(self, "sigma0", s0)
        object.__setattr__(self, "sigma1", s1)

    def pack(self) -> np.ndarray:
        """Flat vector ``[sigma0, sigma1]`` (2 x 3)."""
        return np.concatenate([self.sigma0, self.sigma1])
