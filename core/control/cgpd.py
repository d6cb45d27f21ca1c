"""Gravity-compensated PD control, Eq. (11) of the paper."""

from __future__ import annotations

import numpy as np

from core import kernels
from core.control.base import Controller, gain_matrix
from core.params import LegParams


class CGPD(Controller):
    """tau = Ĝ(q) + Kp e - Kd qd, e = q_d - q (Eq. 11).

    Stable for a constant reference by the Lyapunov function of Eq. (2): with
    exact gravity compensation, dV/dt = -qd^T Kd qd <= 0 (Eq. 10) and the
    error converges to zero. Defaults are the paper's gains Kp = 450 I, Kd = 50 I.
    """

    kind = kernels.CGPD_KIND
    name = "CGPD"

    def __init__(
        self, Kp: float | np.ndarray = 450.0, Kd: float | np.ndarray = 50.0, model: LegParams | None = None
    ) -> None:
        self.Kp = gain_matrix(Kp, "Kp")
        self.Kd = gain_matrix(Kd, "Kd")
        super().__init__(model)
