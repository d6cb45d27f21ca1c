"""Impedance control around the planned trajectory (Hogan 1985), the base of the therapy modes.

The law (one for all four modes; the modes differ in what is switched on and what adapts)::

    τ = Ĝ_r(q) + [M̂_r(q) q̈_d] + [F̂(q̇)]                         robot transparency
      + g (Ĝ_l(q) + M̂_l(q) q̈_d + K e + B ė)                      guidance, g in [0, 1]
      - λ (K_res (q - q_0) + B_res q̇)                             resistive load
      - k_f τ_sens - k_i z,  z' = τ_sens - z / τ_l               force feedback (0 unless given)

with e = q_d - q, ė = q̇_d - q̇ (the measured state), Ĝ_r, M̂_r the nominal *robot* links
(``model``; with the reflected rotor inertia when the drive is modelled), Ĝ_l, M̂_l the nominal
*leg* (``guided_model``, :func:`core.plant.leg_segments`), F̂ the nominal friction
F̂_c tanh(q̇/ε) + b̂ q̇. The first line makes the robot transparent (it carries and moves itself);
the second is Hogan's impedance, a spring K and damper B pulling the limb towards the plan, with the
leg's weight and inertia carried, all scaled by the guidance g; the third is a load that opposes the
patient's motion (λ scales it, a damper always takes energy out of the leg). The last is force
feedback on the joint torque sensor's reading τ_sens of the interaction torque (the torque the robot
applies to the leg): with the robot's links M_r q̈ = τ - τ_int - ..., the law τ = ... - k_f τ_int gives
τ_int = -M_r q̈ / (1 + k_f) + ..., the robot's inertia (and any residual of its model) felt divided by
1 + k_f, at the cost of k_f times the sensor's noise and bias on the drive (D. A. Lawrence, "Stability and
transparency in bilateral teleoperation", IEEE Trans Robot Autom 9 (1993) 624-637; the sensor's lag
limits k_f, J. E. Colgate, N. Hogan, "Robust control of dynamically interacting systems", Int J Control
48 (1988) 65-88: :mod:`core.coupled_stability` models it). It reads the sensor at the previous control
instant, so :meth:`Impedance.torque` (no sensor) leaves it out. Its integral part k_i z (z the sensor's
reading integrated with a leak τ_l, sampled as z[k] = (1 - T_s/τ_l) z[k-1] + T_s τ_sens[k-1], its torque
clipped at ``force_integral_limit``, the anti-windup) makes the gain 1 + k_f + k_i / (jω + 1/τ_l) large at
the slow frequencies of an exercise, where the proportional part is bounded by the sensor's lag: the
zero-force PI control of exoskeletons' transparent modes (e.g. J. F. Veneman et al., "Design and
evaluation of the LOPES exoskeleton robot for interactive gait rehabilitation", IEEE TNSRE 15 (2007)
379-386; the integral force control of R. Volpe, P. Khosla, "A theoretical and experimental investigation
of explicit force control strategies for manipulators", IEEE TAC 38 (1993) 1634-1650). The leak bounds its
gain at rest (k_f + k_i τ_l), so a sensor bias b is felt as b (k_f + k_i τ_l) / (1 + k_f + k_i τ_l), not
integrated without end.

With g = 1 and no patient the law is CGPD/IDPD-like tracking on the full nominal model (robot plus
leg), so a passive leg under 100 % guidance tracks like the passive mode; with g = 0 the patient
moves the leg alone. The per-mode behaviour (what adapts ``g`` or ``λ``) lives in the subclasses:
:class:`~core.control.assist_as_needed.AssistAsNeeded`, :class:`~core.control.resistive.Resistive`,
:class:`~core.control.transparent.Transparent`. They run in the compiled loop of
:mod:`core.hri_kernels` (:func:`core.interaction.simulate_interaction`), not in :func:`core.simulate.simulate`
(whose loop has no patient).

Reference: N. Hogan, "Impedance control: an approach to manipulation, Parts I-III", ASME J Dyn Syst
Meas Control 107 (1985) 1-24.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from core import kernels
from core.clinical import JOINTS
from core.control.base import Controller
from core.params import FrictionParams, LegParams, as_joint_vector

IMPEDANCE_KIND = 3
#: Offsets of the packed law beyond the shared head (K at C_KP, B at C_KD, robot model at C_BODY).
H_LEG, H_OPT, H_FRIC, H_KRES, H_BRES, H_ANCHOR = 34, 50, 53, 62, 65, 68
H_AAN, H_EFF, H_REP, H_GUIDE0, H_LOAD0, H_FF = 71, 76, 81, 83, 84, 85
H_FI, H_FL, H_FCAP, H_HELD = 88, 91, 92, 95
H_SIZE = 98


def _diag(value, name: str) -> np.ndarray:
    """A non-negative diagonal gain (scalar or 3 values) as a 3x3 matrix."""
    arr = as_joint_vector(value, name)
    if np.any(arr < 0):
        raise ValueError(f"{name}: every value must be non-negative, got {arr.tolist()}")
    return np.diag(arr)


def _fraction(value: float, name: str) -> float:
    if not (np.isfinite(value) and 0.0 <= value <= 1.0):
        raise ValueError(f"{name}: must be between 0 and 1, got {value}")
    return float(value)


class Impedance(Controller):
    """Impedance control with a fixed guidance (the ``active_assist`` mode).

    Parameters
    ----------
    K, B
        Joint stiffness [N m/rad] and damping [N m s/rad] towards the plan (diagonal, >= 0).
    guidance
        g in [0, 1]: the share of the tracking torque (the leg's weight and inertia and K, B) given.
    model, guided_model
        Nominal robot links (always compensated) and nominal leg (compensated in proportion to g).
    gravity_compensation, inertia_compensation
        Compensate the robot's gravity / inertia (Ĝ_r, M̂_r q̈_d).
    friction
        Nominal friction to compensate (``None`` = none).
    repetition
        (first start [s], period [s]) of the repetitions, for the laws that adapt per repetition.
    force_feedback
        k_f >= 0 per joint, the gain on the torque sensor's reading (module docstring; 0 = none).
    force_integral, force_leak_s, force_integral_limit
        k_i >= 0 [1/s] per joint, the integral gain on the reading (0 = none), the leak τ_l [s] of its
        integral and the bound [N m] per joint of its torque (module docstring).
    held
        The joints the exercise does not move (True per joint; none by default): the robot holds them at
        the plan with full guidance, whatever the mode's guidance, load or force feedback do at the
        others. A hip exercise in transparent mode leaves the hip to the patient and keeps his knee and
        ankle where the plan has them (a knee and an ankle left free under a moving thigh swing to their
        limits: the patient's own ankle stiffness, 0.4 N m/rad at 80 % strength, cannot hold the foot
        against the thigh's acceleration).
    """

    kind = IMPEDANCE_KIND
    name = "Impedance"
    interaction = True
    mode = "active_assist"
    sampled_remedy = "raise the damping B or lower the stiffness K"

    def __init__(
        self,
        K: float | Sequence[float] = (400.0, 300.0, 40.0),
        B: float | Sequence[float] = (20.0, 15.0, 2.0),
        guidance: float = 1.0,
        model: LegParams | None = None,
        guided_model: LegParams | None = None,
        gravity_compensation: bool = True,
        inertia_compensation: bool = False,
        friction: FrictionParams | None = None,
        repetition: tuple[float, float] = (0.0, np.inf),
        force_feedback: float | Sequence[float] = 0.0,
        force_integral: float | Sequence[float] = 0.0,
        force_leak_s: float = 1.0,
        force_integral_limit: float | Sequence[float] = (10.0, 8.0, 2.0),
        held: Sequence[bool] | None = None,
    ) -> None:
        self.Kp = _diag(K, "K")
        self.held = np.zeros(3, dtype=bool) if held is None else np.asarray(held, dtype=bool).reshape(3).copy()
        if self.held.all():
            raise ValueError("held: at least one joint must be left to the exercise, got all three held")
        free = ~self.held
        self.force_feedback = np.diag(_diag(force_feedback, "force_feedback")) * free
        self.force_integral = np.diag(_diag(force_integral, "force_integral")) * free
        self.force_integral_limit = np.diag(_diag(force_integral_limit, "force_integral_limit")).copy()
        if not (np.isfinite(force_leak_s) and force_leak_s > 0):
            raise ValueError(f"force_leak_s: must be a positive time [s], got {force_leak_s}")
        self.force_leak_s = float(force_leak_s)
        self.Kd = _diag(B, "B")
        self.guidance = _fraction(guidance, "guidance")
        self.guided_model = guided_model
        self.gravity_compensation = bool(gravity_compensation)
        self.inertia_compensation = bool(inertia_compensation)
        self.friction = friction
        t0, period = (float(v) for v in repetition)
        if not (np.isfinite(t0) and t0 >= 0 and period > 0):
            raise ValueError(f"repetition: needs a start >= 0 s and a positive period, got {repetition}")
        self.repetition = (t0, period)
        self.load_scale = 1.0
        super().__init__(model)

    # --- the parts subclasses change ------------------------------------
    def _resistance(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K_res, B_res, q_0): no load here."""
        return np.zeros(3), np.zeros(3), np.zeros(3)

    def _adaptation(self) -> np.ndarray:
        """[on, f, k_e, g_min, g_max] of the guidance law (off here)."""
        return np.array([0.0, 1.0, 0.0, 0.0, 1.0])

    def _effort(self) -> np.ndarray:
        """[on, target, exponent, λ_min, λ_max] of the load law (off here)."""
        return np.array([0.0, 0.0, 0.5, 1.0, 1.0])

    def load_terms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K_res, B_res, q_0) of the load as the law applies it: none at the held joints."""
        kres, bres, q0 = self._resistance()
        free = ~self.held
        return np.asarray(kres, dtype=float) * free, np.asarray(bres, dtype=float) * free, np.asarray(q0, dtype=float)

    def joint_guidance(self, guidance: float) -> np.ndarray:
        """The guidance each joint gets when the law's guidance is ``guidance``: 1 at the held joints."""
        return np.where(self.held, 1.0, float(guidance))

    # --- packing ----------------------------------------------------------
    def pack(self) -> np.ndarray:
        """Flat vector read by :func:`core.hri_kernels.hri_law` (layout ``H_*``)."""
        c = np.zeros(H_SIZE)
        c[kernels.C_KP : kernels.C_KP + 9] = self.Kp.ravel()
        c[kernels.C_KD : kernels.C_KD + 9] = self.Kd.ravel()
        c[kernels.C_BODY : kernels.C_BODY + 16] = self.model.pack()
        if self.guided_model is not None:
            c[H_LEG : H_LEG + 16] = self.guided_model.pack()
        else:  # a massless "leg": no leg compensation (body_constants of zeros are zeros)
            c[H_LEG + 3 : H_LEG + 6] = 1.0
        c[H_OPT : H_OPT + 3] = [
            float(self.gravity_compensation),
            float(self.inertia_compensation),
            float(self.friction is not None),
        ]
        if self.friction is not None:
            f = self.friction
            c[H_FRIC : H_FRIC + 9] = np.concatenate([f.Fc, f.b, f.smoothing])
        else:
            c[H_FRIC + 6 : H_FRIC + 9] = 1.0
        kres, bres, q0 = self.load_terms()
        c[H_KRES : H_KRES + 3], c[H_BRES : H_BRES + 3], c[H_ANCHOR : H_ANCHOR + 3] = kres, bres, q0
        c[H_AAN : H_AAN + 5] = self._adaptation()
        c[H_EFF : H_EFF + 5] = self._effort()
        c[H_REP : H_REP + 2] = self.repetition
        c[H_GUIDE0] = self.guidance
        c[H_LOAD0] = self.load_scale
        c[H_FF : H_FF + 3] = self.force_feedback
        c[H_FI : H_FI + 3] = self.force_integral
        c[H_FL] = self.force_leak_s
        c[H_FCAP : H_FCAP + 3] = self.force_integral_limit
        c[H_HELD : H_HELD + 3] = self.held
        return c

    def flags(self):
        raise TypeError(
            f"{type(self).__name__}: a therapy-mode law runs in core.interaction.simulate_interaction "
            f"(the loop with the patient), not in core.simulate"
        )

    # --- evaluation --------------------------------------------------------
    def torque(self, q, qd, q_ref, qd_ref, qdd_ref) -> np.ndarray:
        """Joint torque [N m] at the measured state, at the current guidance and load scale."""
        from core import hri_kernels

        args = [np.ascontiguousarray(v, dtype=float) for v in (q, qd, q_ref, qd_ref, qdd_ref)]
        for name, v in zip(("q", "qd", "q_ref", "qd_ref", "qdd_ref"), args):
            if v.shape != (3,):
                raise ValueError(f"{name}: expected shape (3,), got {v.shape}")
        tau = np.empty(3)
        hri_kernels.law_array(
            self.pack(), np.concatenate(args[0:2]), np.concatenate(args[2:5]), self.guidance, self.load_scale, tau
        )
        return tau

    def torque_and_adaptation(self, q, qd, q_ref, qd_ref, qdd_ref) -> tuple[np.ndarray, np.ndarray]:
        return self.torque(q, qd, q_ref, qd_ref, qdd_ref), np.zeros(0)

    def describe(self) -> str:
        ff, fi = self.force_feedback, self.force_integral
        tail = f", force feedback k_f={ff.tolist()}" if np.any(ff) else ""
        tail += f", k_i={fi.tolist()} /s (leak {self.force_leak_s:g} s)" if np.any(fi) else ""
        tail += f", held {[j for j, h in zip(JOINTS, self.held) if h]}" if self.held.any() else ""
        return f"K={np.diag(self.Kp).tolist()}, B={np.diag(self.Kd).tolist()}, guidance={self.guidance}{tail}"

    def gains(self) -> dict:
        return {
            "K": np.diag(self.Kp).tolist(),
            "B": np.diag(self.Kd).tolist(),
            "guidance": self.guidance,
            "force_feedback": self.force_feedback.tolist(),
            "force_integral": self.force_integral.tolist(),
            "held": self.held.tolist(),
        }
