"""Transparent mode: zero guidance, the robot's own gravity and friction compensated, its inertia felt less.

The law of :class:`~core.control.impedance.Impedance` with g = 0 and no load::

    τ = Ĝ_r(q) + F̂_c tanh(q̇ / ε) + b̂ q̇ - k_f τ_sens - k_i z,   z' = τ_sens - z / τ_l
                                                        [M̂_r(q) q̈_d is not used: there is no plan to follow]

so the leg moves as if the robot were not there, up to what the robot fails to cancel: its inertia
(no acceleration measurement good enough to compensate it, docs/modes.md), the error of its friction
model and the drive's lag. The force feedback on the torque sensor's reading divides all of that, as
felt at the cuffs, by 1 + k_f + k_i / (jω + 1/τ_l) (:mod:`core.control.impedance`), at the cost of k_f
times the sensor's noise on the drive. Used to assess the patient's active range of motion and
strength: what the leg does here is what the patient does (tests: the robot's own departure from his
robot-free motion is below what its sensor's noise does to the motion, docs/modes.md).

k_f = :data:`FORCE_FEEDBACK` = 1.3: half (a 6 dB gain margin) of the gain at which the sampled sensor
loop rings unstable when the leg's inertia dominates the robot's (M_l M^-1 -> I), 1 + 2 τ_s / T_s = 2.59
for the 200 Hz sensor read at 1 kHz (:func:`core.coupled_stability.sensor_loop_radius`): a margin that
does not depend on the patient, whose heavier leg would only lower the critical gain towards that bound.

k_i = :data:`FORCE_INTEGRAL` = 200 /s with the leak τ_l = :data:`FORCE_LEAK_S` = 1 s: the integral takes
over from the proportional part below k_i / (1 + k_f) = 87 rad/s (14 Hz), a decade above the exercise's
fundamental (0.1-0.5 Hz for 2-10 s cycles) and its first harmonics, where it raises the gain 100-fold;
the leak's corner (0.16 Hz) bounds the gain at rest to k_f + k_i τ_l = 201 (a sensor bias is felt as
99.5 % of itself, not integrated without end). The sampled loop rings unstable near k_i = 2 700 /s
(:func:`core.coupled_stability.sensor_loop_radius`, agreeing with the simulation, tested): a margin of
13 (22 dB). Measured on hip 0-50° at 80 % strength (docs/modes.md): of k_i = 20 ... 1 350 /s it is the
smallest at which what the robot itself leaves in the motion (the departure from his own motion with a
noise-free sensor) is below what the sensor's noise does to it, RMS, on every joint; the coupled loop's
slowest mode decays at -0.115 /s there (-0.093 with the proportional part alone; k_i = 20, whose corner
falls among the leg's and the patient's slow modes, slows it to -0.04). Its torque is clipped at
``force_integral_limit`` (10 / 8 / 2 N m, the anti-windup: a stuck or biased sensor cannot make the drive
push without bound; a 20 N m bias is felt at the static balance the tests predict).

Reference: the transparency objective of physical human-robot interaction (e.g. N. Jarrassé,
J. Paik, V. Pasqui, G. Morel, "How can human motion prediction increase transparency?", IEEE ICRA
2008, 2134-2139); N. Hogan 1985 for the impedance form.
"""

from __future__ import annotations

from core.control.impedance import Impedance

#: The force-feedback gain k_f of transparent mode (module docstring).
FORCE_FEEDBACK = 1.3
#: Its integral gain k_i [1/s] and the integral's leak τ_l [s] (module docstring).
FORCE_INTEGRAL = 200.0
FORCE_LEAK_S = 1.0


class Transparent(Impedance):
    """Zero guidance, robot gravity (and, when given, friction) compensated, PI force feedback on the sensor."""

    name = "Transparent"
    mode = "transparent"

    def __init__(self, **kwargs) -> None:
        kwargs["guidance"] = 0.0  # (K and B act only at the joints it holds, ``held``)
        kwargs["inertia_compensation"] = False
        kwargs.setdefault("force_feedback", FORCE_FEEDBACK)
        kwargs.setdefault("force_integral", FORCE_INTEGRAL)
        kwargs.setdefault("force_leak_s", FORCE_LEAK_S)
        super().__init__(**kwargs)
