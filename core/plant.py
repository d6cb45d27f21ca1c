"""The simulated device: what is integrated, kept apart from what a controller believes.

A :class:`Plant` composes the rigid body (robot links plus, optionally, the
patient's leg segments), optional geared DC motors with a current-controlled
drive, joint friction, spasticity, external disturbance torques and the
encoder. ``Plant()`` is the paper's ideal rigid body.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from core import kernels
from core.brakes import HoldingBrakes
from core.params import FrictionParams, LegParams, LuGre, MotorParams, as_joint_vector

# Winter, D. A., *Biomechanics and Motor Control of Human Movement*, 4th ed.
# (Wiley, 2009), Table 4.1 (after Dempster 1955): segment mass / body mass,
# COM from the proximal end / segment length, radius of gyration about the
# COM / segment length. Segment lengths / body height from the same book's
# Fig. 4.1 (Drillis & Contini 1966).
ANTHROPOMETRY = {
    #          mass frac  com frac  gyration  length/H
    "thigh": (0.100, 0.433, 0.323, 0.245),
    "shank": (0.0465, 0.433, 0.302, 0.246),
    "foot": (0.0145, 0.50, 0.475, 0.152),
}
#: The ankle joint sits about 0.2 foot-lengths in front of the heel, so the
#: foot's COM (mid-foot) is ~0.3 foot-lengths from the ankle along the foot.
FOOT_COM_FROM_ANKLE = 0.30


@dataclass(frozen=True)
class Patient:
    """A patient's leg from body mass [kg] and height [m] (Winter 2009, Table 4.1)."""

    body_mass_kg: float = 75.0
    height_m: float = 1.75
    #: This person's segment masses (and inertias) relative to Winter's population fractions,
    #: per segment (thigh, shank, foot): 1 is the table; a population study draws them.
    segment_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.body_mass_kg) and 20.0 <= self.body_mass_kg <= 250.0):
            raise ValueError(f"body_mass_kg: must be between 20 and 250 kg, got {self.body_mass_kg}")
        if not (np.isfinite(self.height_m) and 1.0 <= self.height_m <= 2.3):
            raise ValueError(f"height_m: must be between 1.0 and 2.3 m, got {self.height_m}")
        scale = as_joint_vector(self.segment_scale, "segment_scale")
        if np.any(scale <= 0):
            raise ValueError(f"segment_scale: must be positive, got {scale.tolist()}")
        object.__setattr__(self, "segment_scale", tuple(float(v) for v in scale))

    def segments(self) -> dict[str, np.ndarray]:
        """Per segment (thigh, shank, foot): mass [kg], COM distance from the joint [m],
        centroidal inertia [kg m^2] and length [m], as arrays of shape (3,)."""
        mass, com, inertia, length = [], [], [], []
        for (name, (mf, cf, gf, lf)), k in zip(ANTHROPOMETRY.items(), self.segment_scale):
            L = lf * self.height_m
            m = mf * self.body_mass_kg * k
            a = (FOOT_COM_FROM_ANKLE if name == "foot" else cf) * L
            mass.append(m)
            com.append(a)
            inertia.append(m * (gf * L) ** 2)
            length.append(L)
        return {"mass": np.array(mass), "com": np.array(com), "inertia": np.array(inertia), "length": np.array(length)}


def attach_patient(robot: LegParams, patient: Patient) -> LegParams:
    """Robot links with the patient's segments strapped on (parallel-axis theorem).

    Each combined link has mass m_r + m_p, COM at the mass-weighted mean of the
    two COMs (clamped onto the robot link, where the straps hold the limb) and
    centroidal inertia I_r + m_r (a_r - a)^2 + I_p + m_p (a_p - a)^2.
    """
    seg = patient.segments()
    m_r, a_r, I_r = robot.masses, robot.com, robot.centroidal_inertia
    m_p = seg["mass"]
    a_p = np.minimum(seg["com"], robot.lengths)
    m = m_r + m_p
    a = (m_r * a_r + m_p * a_p) / m
    inertia = I_r + m_r * (a_r - a) ** 2 + seg["inertia"] + m_p * (a_p - a) ** 2
    return replace(robot, masses=m, com=a, inertia=inertia)


def leg_segments(robot: LegParams, patient: Patient) -> LegParams:
    """The patient's segments alone on the robot's links: the part :func:`attach_patient` adds.

    The rigid-body dynamics are linear in each link's mass, first moment m a and second moment
    about the joint I + m a^2, and :func:`attach_patient` adds exactly these, so
    M_attached = M_robot + M_leg, and likewise V and G, with this body as the leg (same link
    lengths, COMs clamped onto the links). The therapy modes split the torques with it.
    """
    seg = patient.segments()
    return LegParams(
        masses=seg["mass"],
        lengths=robot.lengths,
        com=np.minimum(seg["com"], robot.lengths),
        inertia=seg["inertia"],
        g=robot.g,
    )


@dataclass(frozen=True)
class Spasticity:
    """Velocity-dependent resistance above a stretch-reflex threshold (Lance 1980):

    tau_sp = -gain * max(|qd| - threshold, 0) * sign(qd)   [N m]
    """

    gain: float | Sequence[float] | np.ndarray = (2.0, 2.0, 0.5)
    threshold: float | Sequence[float] | np.ndarray = 0.3

    def __post_init__(self) -> None:
        for name in ("gain", "threshold"):
            arr = as_joint_vector(getattr(self, name), name)
            if np.any(arr < 0):
                raise ValueError(f"{name}: must be non-negative, got {arr.tolist()}")
            object.__setattr__(self, name, arr)


@dataclass(frozen=True)
class Encoder:
    """Joint encoder: quantisation ``resolution`` [rad] and Gaussian ``noise_std`` [rad].

    The default resolution is a 1000-line quadrature encoder (4000 counts) on the
    motor shaft behind the 19:1 gearbox: 2 pi / 76 000 rad. Velocity is estimated
    by a backward difference through a first-order filter of time constant
    ``velocity_filter`` [s].
    """

    resolution: float | Sequence[float] = 2 * np.pi / (4000 * 19)
    noise_std: float | Sequence[float] = 0.0
    velocity_filter: float = 0.002

    def __post_init__(self) -> None:
        for name in ("resolution", "noise_std"):
            arr = as_joint_vector(getattr(self, name), name)
            if np.any(arr < 0):
                raise ValueError(f"{name}: must be non-negative, got {arr.tolist()}")
            object.__setattr__(self, name, arr)
        if not (np.isfinite(self.velocity_filter) and self.velocity_filter >= 0):
            raise ValueError(f"velocity_filter: must be non-negative, got {self.velocity_filter}")


@dataclass(frozen=True)
class TorquePulse:
    """External torque ``magnitude`` [N m] on ``joint`` (0 hip, 1 knee, 2 ankle)
    from ``start`` for ``duration`` seconds (``inf`` for a step)."""

    joint: int
    magnitude: float
    start: float
    duration: float = 0.1

    def __post_init__(self) -> None:
        if self.joint not in (0, 1, 2):
            raise ValueError(f"joint: must be 0 (hip), 1 (knee) or 2 (ankle), got {self.joint}")
        if not np.isfinite(self.magnitude):
            raise ValueError("magnitude: must be finite")
        if not (np.isfinite(self.start) and self.duration > 0):
            raise ValueError(
                f"start/duration: need a finite start and positive duration, got {self.start}, {self.duration}"
            )

    def torque(self, t: np.ndarray) -> np.ndarray:
        """External torque on the three joints at times ``t``, shape (n, 3)."""
        out = np.zeros((t.size, 3))
        active = (t >= self.start) & (t < self.start + self.duration)
        out[active, self.joint] = self.magnitude
        return out


@dataclass(frozen=True)
class Plant:
    """The simulated robot. ``Plant()`` is the ideal rigid body of the paper.

    Parameters
    ----------
    body
        Robot links (Table 1 by default).
    patient
        The patient's leg, strapped to the links (:func:`attach_patient`).
    motor, friction, spasticity, encoder
        Optional actuator, friction, muscle-tone and sensor models.
    stiction
        :class:`~core.params.LuGre` makes ``friction`` stick-slip (its Fs, Fc, b and Stribeck
        velocity in the LuGre model) instead of the smoothed Stribeck law; needs ``friction``.
    disturbances
        External torques (:class:`TorquePulse`).
    brakes
        Power-off joint brakes (:class:`core.brakes.HoldingBrakes`): they act only after a drive cut
        (:func:`core.brakes.coast`), never in the closed loop.
    """

    body: LegParams = field(default_factory=LegParams)
    patient: Patient | None = None
    motor: MotorParams | None = None
    friction: FrictionParams | None = None
    spasticity: Spasticity | None = None
    encoder: Encoder | None = None
    disturbances: tuple[TorquePulse, ...] = ()
    stiction: LuGre | None = None
    brakes: HoldingBrakes | None = None

    def __post_init__(self) -> None:
        if self.stiction is not None and self.friction is None:
            raise ValueError(
                "stiction: the LuGre model uses the friction's Fs, Fc and b; give friction=FrictionParams() too"
            )

    @classmethod
    def realistic(
        cls,
        patient: Patient | None = None,
        *,
        spasticity: Spasticity | None = None,
        noise_std: float = 5e-5,
        disturbances: Sequence[TorquePulse] = (),
    ) -> "Plant":
        """Motors with drive limits, friction, encoder quantisation and noise, holding brakes (and a patient)."""
        return cls(
            patient=patient,
            motor=MotorParams(),
            friction=FrictionParams(),
            spasticity=spasticity,
            encoder=Encoder(noise_std=noise_std),
            disturbances=tuple(disturbances),
            brakes=HoldingBrakes(),
        )

    @property
    def rigid_body(self) -> LegParams:
        """The links actually integrated: robot (+ patient) (+ reflected rotor inertia)."""
        body = self.body if self.patient is None else attach_patient(self.body, self.patient)
        return body.with_rotor(self.motor) if self.motor is not None else body

    @property
    def is_ideal(self) -> bool:
        """True for the paper's setting: rigid body only, no sensor model."""
        return self.motor is None and self.friction is None and self.spasticity is None and self.encoder is None

    def pack(self) -> np.ndarray:
        """Flat vector read by :func:`core.kernels.plant_derivative` (layout ``P_*``)."""
        pp = np.zeros(kernels.PLANT_SIZE)
        pp[kernels.P_BODY : kernels.P_BODY + 16] = self.rigid_body.pack()
        if self.friction is not None:
            pp[kernels.P_HAS_FRICTION] = 1.0
            pp[kernels.P_FRICTION : kernels.P_FRICTION + 15] = self.friction.pack()
        if self.motor is not None:
            pp[kernels.P_HAS_MOTOR] = 1.0
            pp[kernels.P_MOTOR : kernels.P_MOTOR + 24] = self.motor.pack()
        if self.spasticity is not None:
            pp[kernels.P_SPASTIC : kernels.P_SPASTIC + 3] = self.spasticity.gain
            pp[kernels.P_SPASTIC + 3 : kernels.P_SPASTIC + 6] = self.spasticity.threshold
        if self.encoder is not None:
            pp[kernels.P_ENC_RES : kernels.P_ENC_RES + 3] = self.encoder.resolution
            pp[kernels.P_VEL_TAU] = self.encoder.velocity_filter
        if self.stiction is not None:
            pp[kernels.P_LUGRE : kernels.P_LUGRE + 6] = self.stiction.pack()
        return pp

    def flags(self) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """(motor, friction, spasticity, stiction) switches for the kernels: ``None`` when absent.

        The compiled loop is specialised on these (a ``None`` branch is compiled
        away), so the ideal plant pays nothing for the parts it does not model.
        """
        on = np.ones(1)
        return (
            on if self.motor is not None else None,
            on if self.friction is not None else None,
            on if self.spasticity is not None and np.any(np.asarray(self.spasticity.gain) > 0) else None,
            on if self.stiction is not None else None,
        )

    @property
    def n_friction_states(self) -> int:
        """Plant states beyond (q, qd, current): the LuGre bristle deflections, when modelled."""
        return 3 if self.stiction is not None else 0

    def disturbance_torque(self, t: np.ndarray) -> np.ndarray:
        """Sum of the external torques at times ``t``, shape (n, 3)."""
        t = np.asarray(t, dtype=float)
        out = np.zeros((t.size, 3))
        for d in self.disturbances:
            out += d.torque(t)
        return out

    def with_disturbances(self, *pulses: TorquePulse) -> "Plant":
        """A copy with extra disturbance torques."""
        return replace(self, disturbances=self.disturbances + tuple(pulses))
