"""A controller whose torque is exactly zero, for free-fall runs through :func:`core.simulate.simulate`.

core.control offers no passive controller (its gains must be positive-definite),
so this is a CGPD whose nominal model has g = 0 (Ĝ = 0) and whose packed
gains are zeroed: tau = 0 + 0 e - 0 qd = 0 at every stage.
"""

from __future__ import annotations

from core import kernels
from core.control import CGPD
from core.params import LegParams


class ZeroTorque(CGPD):
    """tau = 0 (the leg falls freely under gravity)."""

    name = "zero"

    def __init__(self) -> None:
        super().__init__(Kp=1.0, Kd=1.0, model=LegParams(g=0.0))

    def pack(self):
        c = super().pack()
        c[kernels.C_KP : kernels.C_KP + 9] = 0.0
        c[kernels.C_KD : kernels.C_KD + 9] = 0.0
        return c
