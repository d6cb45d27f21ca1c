"""Assist-as-needed: impedance guidance adapted per repetition from the tracking error.

The error-based law with a forgetting factor of Emken & Reinkensmeyer, applied to the guidance
level g of :class:`~core.control.impedance.Impedance` (the share of the tracking torque the robot
gives) instead of to a force profile::

    g_{k+1} = clip(f g_k + k_e ê_k,  g_min, g_max)

where ê_k is the tracking error of repetition k, the largest over the joints of its RMS
(√(mean e_i²) [rad]), f < 1 the forgetting factor and k_e [1/rad] the error gain. With small
errors the forgetting term wins and the robot steps back (g → k_e ê / (1 - f)); when the patient
cannot follow, the error grows and so does the guidance. It is the robot-side half of Emken's model
of motor adaptation (F_{i+1} = f F_i + g x_i, the human's learning by the same rule). The update
runs in the compiled loop at each repetition boundary (first start + k period).

Defaults f = 0.7, k_e = 10 /rad: the guidance settles where k_e ê / (1 - f) = g, so a repetition
tracked within 0.005 rad RMS drives it towards 17 %, 0.03 rad or more keeps it at 100 %.

References: J. L. Emken, D. J. Reinkensmeyer, "Robot-enhanced motor learning: accelerating internal
model formation during locomotion by transient dynamic amplification", IEEE TNSRE 13 (2005) 33-39;
J. L. Emken, R. Benitez, A. Sideris, J. E. Bobrow, D. J. Reinkensmeyer, "Motor adaptation as a greedy
optimization of error and effort", J Neurophysiol 97 (2007) 3997-4006; J. L. Emken, J. E. Bobrow,
D. J. Reinkensmeyer, "Robotic movement training as an optimization problem: designing a controller
that assists only as needed", Proc. IEEE ICORR 2005, 307-312.
"""

from __future__ import annotations

import numpy as np

from core.control.impedance import Impedance, _fraction


class AssistAsNeeded(Impedance):
    """:class:`Impedance` whose guidance follows the Emken/Reinkensmeyer law (module docstring)."""

    name = "Assist-as-needed"
    mode = "assist_as_needed"

    def __init__(
        self,
        *args,
        forgetting: float = 0.7,
        error_gain: float = 10.0,
        guidance_min: float = 0.0,
        guidance_max: float = 1.0,
        **kwargs,
    ) -> None:
        super().__init__(*args, **kwargs)
        self.forgetting = _fraction(forgetting, "forgetting")
        if not (np.isfinite(error_gain) and error_gain >= 0):
            raise ValueError(f"error_gain: must be non-negative [1/rad], got {error_gain}")
        self.error_gain = float(error_gain)
        self.guidance_min = _fraction(guidance_min, "guidance_min")
        self.guidance_max = _fraction(guidance_max, "guidance_max")
        if self.guidance_min > self.guidance_max:
            raise ValueError(f"guidance_min: must not exceed guidance_max ({guidance_max}), got {guidance_min}")

    def _adaptation(self) -> np.ndarray:
        return np.array([1.0, self.forgetting, self.error_gain, self.guidance_min, self.guidance_max])
