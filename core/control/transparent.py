"""Transparent mode: zero guidance, the robot's own gravity and friction compensated, its inertia felt less.

The law of :class:`~core.control.impedance.Impedance` with g = 0 and no load::

    τ = Ĝ_r(q) + F̂_c tanh(q̇ / ε) + b̂ q̇ - k_f τ_sens      [M̂_r(q) q̈_d is not used: there is no plan to follow]

so the leg moves as if the robot were not there, up to what the robot fails to cancel: its inertia
(no acceleration measurement good enough to compensate it, docs/modes.md), the error of its friction
model and the drive's lag. The force feedback on the torque sensor's reading divides all of that, as
felt at the cuffs, by 1 + k_f (:mod:`core.control.impedance`), at the cost of k_f times the sensor's
noise on the drive. Used to assess the patient's active range of motion and strength: what the leg
does here is what the patient does (tests: the hip follows his own robot-free motion within 5 % of
its range, docs/modes.md).

k_f = :data:`FORCE_FEEDBACK` = 1.3: half (a 6 dB gain margin) of the gain at which the sampled sensor
loop rings unstable when the leg's inertia dominates the robot's (M_l M^-1 -> I), 1 + 2 τ_s / T_s = 2.59
for the 200 Hz sensor read at 1 kHz (:func:`core.coupled_stability.sensor_loop_radius`): a margin that
does not depend on the patient, whose heavier leg would only lower the critical gain towards that bound.

Reference: the transparency objective of physical human-robot interaction (e.g. N. Jarrassé,
J. Paik, V. Pasqui, G. Morel, "How can human motion prediction increase transparency?", IEEE ICRA
2008, 2134-2139); N. Hogan 1985 for the impedance form.
"""

from __future__ import annotations

from core.control.impedance import Impedance

#: The force-feedback gain k_f of transparent mode (module docstring).
FORCE_FEEDBACK = 1.3


class Transparent(Impedance):
    """Zero guidance, robot gravity (and, when given, friction) compensated, force feedback k_f on the sensor."""

    name = "Transparent"
    mode = "transparent"

    def __init__(self, **kwargs) -> None:
        kwargs["guidance"] = 0.0
        kwargs.setdefault("K", 0.0)
        kwargs.setdefault("B", 0.0)
        kwargs["inertia_compensation"] = False
        kwargs.setdefault("force_feedback", FORCE_FEEDBACK)
        super().__init__(**kwargs)
