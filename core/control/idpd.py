"""Inverse-dynamics (computed-torque) PD control, Eqs. (12) and (14) of the paper."""

from __future__ import annotations

import numpy as np

from core import kernels
from core.control.base import Controller, gain_matrix
from core.params import LegParams


class IDPD(Controller):
    """tau = M̂(q) U + V̂(q, qd) + Ĝ(q), U = qdd_d + Kp e + Kd de (Eqs. 12, 14).

    With an exact model the closed loop is ë + Kd ė + Kp e = 0 (Eq. 15) per
    joint. Defaults Kp = 156.25 I, Kd = 25 I: s^2 + 25 s + 156.25 = (s + 12.5)^2,
    critically damped (Eq. 17).
    """

    kind = kernels.IDPD_KIND
    name = "IDPD"

    def __init__(
        self, Kp: float | np.ndarray = 156.25, Kd: float | np.ndarray = 25.0, model: LegParams | None = None
    ) -> None:
        self.Kp = gain_matrix(Kp, "Kp")
        self.Kd = gain_matrix(Kd, "Kd")
        super().__init__(model)
