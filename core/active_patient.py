"""A simulated patient who takes part: voluntary joint torques, beside the passive leg and spasticity.

This is a model for *testing control*, not a clinical claim: it produces the kind of torque a
patient adds (too little, late, noisy, tiring, sometimes the wrong way) so that the therapy modes
(:mod:`core.control.impedance` and the others) can be exercised and compared. It is not fitted to
any patient group.

The intention is to follow the plan. Per joint i, at every control instant (held in between)::

    f_i  = (1 - g) [Ĝ_leg(q(t - d)) + M̂_leg q̈_d]_i                      (what the robot leaves him)
    ḃ_i  = s K_I,i e_i(t - d) q̇_d,i(t) - b_i / τ_f,  b_i clipped to ±T_i   (tracking intention)
    u_i  = f_i + s (K_h,i e_i(t - d) + B_h,i ė_i(t - d)) + b_i q̇_d,i(t)    (pattern "follow")
           [+ u_ff,i(φ(t))]                                                (trial-to-trial memory, opt-in)
    u_i  = f_i - T_i tanh(q̇_d,i(t) / 0.05 rad/s)                         (pattern "against")
    u_i <- clip(u_i (1 + ν v_i(t)), ±T_i),   T_i = s T_max,i F_i         (variability, strength, fatigue)
    τ_b ȧ_i = u_i - a_i                                                    (bandwidth)
    τ_patient,i = clip(a_i - c_i q̇_i, ±T_i)                                (muscle viscosity)

* ``f``: the patient carries his own leg where he feels it (his internal model of its weight at the
  pose perceived after the delay) and moves it along the plan (he knows the exercise), but only the
  share 1 - g that the robot's guidance g leaves him (he feels the support through the cuffs). This is
  a modelling choice, a simple form of the "slacking" seen under guidance (Emken et al. 2007, below:
  the nervous system trades error for effort, so assistance is taken up): the two feed-forward shares
  add to the leg's need, and a patient too weak for his share falls behind the plan. ``e = q_d - q``
  is perceived after the reaction delay ``d`` (a ring buffer of control samples).
* ``b``: the tracking intention, **off by default** (``effort_gain`` = 0; opt in with
  :data:`NORMATIVE_EFFORT_GAIN`). His internal model of a viscous load [N m s/rad]: an error that
  correlates with the plan's speed (a damper he does not anticipate) makes him add b q̇_d to his drive,
  learnt by the error-correlation (LMS / MIT-rule) update above and forgotten with time constant τ_f,
  within his strength (the clip is the anti-windup). The viscous-field internal model of
  R. Shadmehr, F. A. Mussa-Ivaldi, "Adaptive representation of dynamics during learning of a motor
  task", J Neurosci 14 (1994) 3208-3224, learnt from the error as in the trial-to-trial model
  x_{k+1} = f x_k + g e_k of J. L. Emken, D. J. Reinkensmeyer, "Robot-enhanced motor learning:
  accelerating internal model formation during locomotion by transient dynamic amplification", IEEE
  TNSRE 13 (2005) 33-39 (f < 1 is the effort term of Emken et al. 2007, below), here in continuous
  time. It acts on the same delayed error and through the same activation lag as the rest of his
  drive. Measured (docs/modes.md, "Known limits"): at the gain the coupled check accepts it raises his
  work under the resistive damper only a little (154 → 160 J), not the 1.2x the test asks, so it is
  not on by default.
* ``u_ff``: his trial-to-trial memory, **off by default** (``learning``): a feed-forward torque over the
  repetition's phase φ learnt from one repetition to the next (:mod:`core.motor_learning`, after Emken &
  Reinkensmeyer 2005 and Smith et al. 2006), outside his delayed feedback. Measured (docs/modes.md): once
  adapted it raises his work under the resistive damper to 1.22x his free work at the same ROM.
* start: his activation a starts at his share of his leg's weight at the start pose, (1 - g) Ĝ_leg(q0)
  (he sits in the robot at rest holding his leg, the steady state of the law above;
  :class:`core.interaction.LiveInteraction`).
* ``s`` = ``strength_pct`` / 100 scales both the available torque and the voluntary stiffness
  K_h, B_h (a weak patient both can do less and reacts less).
* ``T_max``: normative maximal isometric joint torques of healthy adults, :data:`NORMATIVE_MAX_TORQUE`.
* ``v_i``: an Ornstein-Uhlenbeck process (unit stationary variance, correlation time
  ``variability_time``), seeded; ν = ``variability``.
* fatigue: dF_i/dt = -F_i max(τ_patient,i q̇_i, 0) / E_i + (1 - F_i) / τ_rec, F_i >= F_min —
  strength decays with the positive work done (E_i [J] = the work that costs 63 % of it with no
  rest) and recovers at rest with time constant τ_rec (a two-compartment fatigue model in the
  spirit of Xia & Frey Law 2008, J Biomech 41:3046, reduced to one state per joint).
* viscosity: the active muscles' own viscosity c_i resists motion both ways at once (no reflex
  delay); co-contraction of antagonists raises it. Without it the delayed voluntary loop alone
  cannot hold a leg against gravity (:mod:`core.coupled_stability` shows it), as without intrinsic
  muscle properties a person could not.

References
----------
Normative torques: K. S. Anderson, D. E. Anderson, M. L. Madigan, M. A. Nussbaum, "Maximum voluntary
joint torque as a function of joint angle and angular velocity: model development and application to
the lower limb", J Biomech 40 (2007) 3105-3113; J. L. Emken, R. Benitez, A. Sideris, J. E. Bobrow,
D. J. Reinkensmeyer, "Motor adaptation as a greedy optimization of error and effort", J Neurophysiol 97
(2007) 3997-4006; and J. Harbo, J. Hansen, H. Andersen, "Reference values
for isometric muscle strength...", Eur J Appl Physiol 112 (2012) 267-275. The values below are rounded
peak isometric torques of healthy adults, taking the *weaker* direction of each joint (hip flexion,
knee flexion, ankle dorsiflexion) so that one symmetric limit is never optimistic. They are of the
order these sources report, not a quotation of one table: check the source before any quantitative use.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np

from core.params import LegParams, as_joint_vector

#: Normative maximal voluntary joint torques [N m] (hip, knee, ankle), weaker direction, rounded
#: (Anderson et al. 2007; Harbo et al. 2012; see the module docstring).
NORMATIVE_MAX_TORQUE = (120.0, 110.0, 40.0)
#: Voluntary tracking stiffness and damping of a full-strength patient [N m/rad], [N m s/rad]. Assumed:
#: chosen so that a healthy patient alone (no robot, transparent mode) moves his own leg stably with the
#: default delay, bandwidth and viscosity (:mod:`core.coupled_stability` accepts it), which a person can.
NORMATIVE_STIFFNESS = (50.0, 15.0, 0.5)
NORMATIVE_DAMPING = (5.0, 1.5, 0.05)
#: Learning gain K_I of the tracking intention of a full-strength patient [N m s/rad per (rad · rad/s · s)].
#: Assumed: the largest at the hip, in steps of 10, that the coupled check (:mod:`core.coupled_stability`,
#: frozen at the plan's peak speed, at the plan's extreme poses) accepts in transparent mode for hip 0-50°
#: in 6 s cycles at 80 % strength (growth 0.091 /s at 50° flexion and 20 % strength, limit 0.1; 90 is
#: refused at 0.113 /s), knee and ankle in the same proportion. Not the default (``ActivePatient.effort_gain`` = 0).
NORMATIVE_EFFORT_GAIN = (80.0, 24.0, 0.4)
#: Forgetting time τ_f of the tracking intention [s] (the internal model he drops when the load is gone).
EFFORT_FORGETTING_S = 5.0
#: The trial-to-trial motor memory (:mod:`core.motor_learning`): retention A and learning rate B per
#: repetition of its fast and slow process, dimensionless (the error is turned into torque by his model
#: of his own limb, :func:`core.motor_learning.limb_impedance`). Smith, Ghazizadeh & Shadmehr 2006 (PLoS
#: Biol 4:e179), their two-state model's fit to force-field adaptation: A_f 0.59, B_f 0.21, A_s 0.992,
#: B_s 0.02; fitted to healthy adults' reaching, not to a patient's leg exercise.
LEARNING_RETENTION = (0.59, 0.992)
LEARNING_RATE = (0.21, 0.02)
#: Width of one phase sample of that memory [s]: 0.1 s, a 10 Hz memory whose Nyquist frequency (5 Hz) is
#: his activation bandwidth (finer detail he could not produce).
LEARNING_BIN_S = 0.1
#: Intrinsic muscle viscosity of an active patient [N m s/rad] (assumed; with it the patient alone is stable).
NORMATIVE_VISCOSITY = (5.0, 2.0, 0.1)
PATTERNS = ("follow", "against")
#: Layout of the packed patient vector read by :mod:`core.hri_kernels`.
PA_ON, PA_CAP, PA_KH, PA_BH, PA_ND, PA_TBW, PA_VAR, PA_TVAR = 0, 1, 4, 7, 10, 11, 12, 13
PA_FAT, PA_EFAT, PA_TREC, PA_FMIN, PA_PATTERN, PA_CC, PA_BODY = 14, 15, 18, 19, 20, 21, 24
PA_SNOISE, PA_SBIAS, PA_STAU, PA_ILIM, PA_ATAU, PA_KI, PA_TI = 40, 43, 46, 47, 50, 51, 54
PA_LRN, PA_LBIN, PA_LAF, PA_LBF, PA_LAS, PA_LBS = 55, 56, 57, 58, 59, 60
PA_SIZE = 61


def _non_negative(value, name: str) -> np.ndarray:
    arr = as_joint_vector(value, name)
    if np.any(arr < 0):
        raise ValueError(f"{name}: every value must be non-negative, got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class ActivePatient:
    """The voluntary side of the simulated patient (see the module docstring for the law).

    Parameters
    ----------
    strength_pct
        0-100, percentage of :data:`NORMATIVE_MAX_TORQUE`; 0 is a passive leg.
    delay_s, bandwidth_hz
        Reaction delay of the perceived error [s]; activation bandwidth [Hz] (τ_b = 1 / (2π f)).
    variability, variability_time_s
        Relative torque variability ν (0 none) and its correlation time [s].
    fatigue, fatigue_work_j, recovery_s, fatigue_floor
        Fatigue on/off, E_i [J] per joint, τ_rec [s], the lowest fraction of strength F_min.
    pattern
        ``"follow"`` the plan or push ``"against"`` it.
    learning, learning_retention, learning_rate, learning_bin_s
        The trial-to-trial feed-forward over the repetition's phase (:mod:`core.motor_learning`): on/off,
        (A_f, A_s), (B_f, B_s) and the phase sample [s] (defaults :data:`LEARNING_RETENTION`,
        :data:`LEARNING_RATE`, :data:`LEARNING_BIN_S`).
    effort_gain, effort_forgetting_s
        K_I of the tracking intention at full strength (scaled by s; 0, the default, switches it off;
        :data:`NORMATIVE_EFFORT_GAIN` the assumed value) and its forgetting time τ_f [s].
    co_contraction
        Muscle viscosity c_i [N m s/rad] (intrinsic; raise it for co-contraction).
    seed
        The variability's random stream (reproducible).
    """

    strength_pct: float = 0.0
    delay_s: float = 0.06
    bandwidth_hz: float = 5.0
    variability: float = 0.0
    variability_time_s: float = 0.5
    fatigue: bool = False
    fatigue_work_j: float | Sequence[float] = (1500.0, 1000.0, 300.0)
    recovery_s: float = 120.0
    fatigue_floor: float = 0.2
    pattern: Literal["follow", "against"] = "follow"
    co_contraction: float | Sequence[float] = NORMATIVE_VISCOSITY
    max_torque: float | Sequence[float] = NORMATIVE_MAX_TORQUE
    stiffness: float | Sequence[float] = NORMATIVE_STIFFNESS
    damping: float | Sequence[float] = NORMATIVE_DAMPING
    effort_gain: float | Sequence[float] = 0.0
    effort_forgetting_s: float = EFFORT_FORGETTING_S
    learning: bool = False
    learning_retention: tuple[float, float] = LEARNING_RETENTION
    learning_rate: tuple[float, float] = LEARNING_RATE
    learning_bin_s: float = LEARNING_BIN_S
    seed: int = 0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.strength_pct) and 0.0 <= self.strength_pct <= 100.0):
            raise ValueError(f"strength_pct: must be between 0 and 100, got {self.strength_pct}")
        if not (np.isfinite(self.delay_s) and 0.0 <= self.delay_s <= 0.5):
            raise ValueError(f"delay_s: must be between 0 and 0.5 s, got {self.delay_s}")
        if not (np.isfinite(self.bandwidth_hz) and 0.1 <= self.bandwidth_hz <= 50.0):
            raise ValueError(f"bandwidth_hz: must be between 0.1 and 50 Hz, got {self.bandwidth_hz}")
        if not (np.isfinite(self.variability) and 0.0 <= self.variability <= 1.0):
            raise ValueError(f"variability: must be between 0 and 1, got {self.variability}")
        if not (np.isfinite(self.variability_time_s) and self.variability_time_s > 0):
            raise ValueError(f"variability_time_s: must be positive, got {self.variability_time_s}")
        if not (np.isfinite(self.recovery_s) and self.recovery_s > 0):
            raise ValueError(f"recovery_s: must be positive, got {self.recovery_s}")
        if not (0.0 <= self.fatigue_floor <= 1.0):
            raise ValueError(f"fatigue_floor: must be between 0 and 1, got {self.fatigue_floor}")
        if self.pattern not in PATTERNS:
            raise ValueError(f"pattern: expected one of {list(PATTERNS)}, got {self.pattern!r}")
        work = as_joint_vector(self.fatigue_work_j, "fatigue_work_j")
        if np.any(work <= 0):
            raise ValueError(f"fatigue_work_j: must be positive, got {work.tolist()}")
        object.__setattr__(self, "fatigue_work_j", work)
        if not (np.isfinite(self.effort_forgetting_s) and self.effort_forgetting_s > 0):
            raise ValueError(f"effort_forgetting_s: must be positive, got {self.effort_forgetting_s}")
        # retention A <= 1 (a memory that grows by itself is not forgetting); rate B < 2 (beyond, even a
        # perfect model of his limb over-corrects: |A - B| > 1 at the repetition's mean)
        for name, top in (("learning_retention", 1.0), ("learning_rate", 2.0)):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 2 or not all(np.isfinite(x) and 0.0 <= x <= top for x in v):
                raise ValueError(f"{name}: two values (fast, slow) between 0 and {top:g}, got {getattr(self, name)}")
            object.__setattr__(self, name, v)
        if not (np.isfinite(self.learning_bin_s) and 0.001 <= self.learning_bin_s <= 1.0):
            raise ValueError(f"learning_bin_s: must be between 0.001 and 1 s, got {self.learning_bin_s}")
        for name in ("co_contraction", "max_torque", "stiffness", "damping", "effort_gain"):
            object.__setattr__(self, name, _non_negative(getattr(self, name), name))

    @property
    def strength(self) -> float:
        """s = strength_pct / 100."""
        return self.strength_pct / 100.0

    @property
    def capacity(self) -> np.ndarray:
        """The torque this patient can produce fresh, s T_max [N m]."""
        return self.strength * np.asarray(self.max_torque)

    def delay_samples(self, control_period: float) -> int:
        """The reaction delay in control samples."""
        return int(round(self.delay_s / control_period))

    def pack(self, leg: LegParams, sensor: "TorqueSensor", control_period: float) -> np.ndarray:
        """Flat vector read by :func:`core.hri_kernels.integrate_hri` (layout ``PA_*``); ``leg`` is the
        patient's own leg segments (his internal model, and the body the interaction torque acts on)."""
        p = np.zeros(PA_SIZE)
        s = self.strength
        p[PA_ON] = 1.0 if s > 0 else 0.0
        p[PA_CAP : PA_CAP + 3] = self.capacity
        p[PA_KH : PA_KH + 3] = s * np.asarray(self.stiffness)
        p[PA_BH : PA_BH + 3] = s * np.asarray(self.damping)
        p[PA_KI : PA_KI + 3] = s * np.asarray(self.effort_gain)
        p[PA_TI] = self.effort_forgetting_s
        p[PA_LRN] = 1.0 if (self.learning and s > 0) else 0.0
        p[PA_LBIN] = self.learning_bin_s
        p[PA_LAF], p[PA_LAS] = self.learning_retention
        p[PA_LBF], p[PA_LBS] = self.learning_rate
        p[PA_ND] = self.delay_samples(control_period)
        p[PA_TBW] = 1.0 / (2 * np.pi * self.bandwidth_hz)
        p[PA_VAR] = self.variability
        p[PA_TVAR] = self.variability_time_s
        p[PA_FAT] = 1.0 if self.fatigue else 0.0
        p[PA_EFAT : PA_EFAT + 3] = self.fatigue_work_j
        p[PA_TREC] = self.recovery_s
        p[PA_FMIN] = self.fatigue_floor
        p[PA_PATTERN] = PATTERNS.index(self.pattern)
        p[PA_CC : PA_CC + 3] = self.co_contraction
        p[PA_BODY : PA_BODY + 16] = leg.pack()
        sensor.pack_into(p)
        return p


@dataclass(frozen=True)
class TorqueSensor:
    """A joint torque sensor between the drive and the cuff: it reads the interaction torque
    τ_int (what the robot applies to the leg) with a constant ``bias`` [N m], white Gaussian
    ``noise_std`` [N m] per control sample and a first-order ``bandwidth_hz`` (``inf`` = none).

    ``limit_nm`` is the supervisor's interaction-torque limit on the *reading*: beyond it the
    compiled loop trips (cause ``interaction_torque``) and the session makes a controlled stop.
    The reading is what the controllers and the supervisor use (the resistive mode's target
    effort, the limit); the model-based estimate of :mod:`core.interaction` is recorded beside it
    for comparison (docs/modes.md).
    """

    noise_std: float | Sequence[float] = 0.2
    bias: float | Sequence[float] = 0.0
    bandwidth_hz: float = 200.0
    limit_nm: float | Sequence[float] = np.inf
    #: Time constant of the acceleration estimate the model-based estimate differentiates [s].
    accel_filter_s: float = 0.01

    def __post_init__(self) -> None:
        object.__setattr__(self, "noise_std", _non_negative(self.noise_std, "noise_std"))
        object.__setattr__(self, "bias", as_joint_vector(self.bias, "bias"))
        lim = np.broadcast_to(np.asarray(self.limit_nm, dtype=float), (3,)).copy()
        if np.any(np.isnan(lim)) or np.any(lim <= 0):
            raise ValueError(f"limit_nm: must be positive, got {lim.tolist()}")
        object.__setattr__(self, "limit_nm", lim)
        if not (self.bandwidth_hz > 0):
            raise ValueError(f"bandwidth_hz: must be positive, got {self.bandwidth_hz}")
        if not (np.isfinite(self.accel_filter_s) and self.accel_filter_s >= 0):
            raise ValueError(f"accel_filter_s: must be non-negative, got {self.accel_filter_s}")

    def pack_into(self, p: np.ndarray) -> None:
        p[PA_SNOISE : PA_SNOISE + 3] = self.noise_std
        p[PA_SBIAS : PA_SBIAS + 3] = self.bias
        p[PA_STAU] = 0.0 if np.isinf(self.bandwidth_hz) else 1.0 / (2 * np.pi * self.bandwidth_hz)
        p[PA_ILIM : PA_ILIM + 3] = self.limit_nm
        p[PA_ATAU] = self.accel_filter_s
