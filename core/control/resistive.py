"""Resistive mode: a virtual spring/damper load that opposes the patient, scaled to a target effort.

The law of :class:`~core.control.impedance.Impedance` with no guidance (g = 0; the robot carries only
itself) and the load term::

    τ_load = -λ (K_res (q - q_0) + B_res q̇)

a spring towards the rest pose q_0 and a damper that takes energy out of the leg whichever way it
moves (its work is -λ B_res q̇² <= 0): the patient must make up for it. With ``target_nm`` the load
scale λ adapts per repetition so that the load the patient meets, the largest over the joints of the
RMS interaction torque *read by the torque sensor*, approaches the target::

    λ_{k+1} = clip(λ_k (T_target / T_rms,k)^(1/2), λ_min, λ_max)

(a multiplicative step, half of the log-error per repetition, so it settles without overshoot when the
load is proportional to λ). This is the mode that uses the sensor in its law.

References: N. Hogan 1985 (impedance, see :mod:`core.control.impedance`); the target-effort loop is the
"resist-as-needed" counterpart of assist-as-needed (R. Riener et al., "Patient-cooperative strategies
for robot-aided treadmill training: first experimental results", IEEE TNSRE 13 (2005) 380-394).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from core.control.impedance import Impedance, _diag
from core.params import as_joint_vector


class Resistive(Impedance):
    """Resistive load with an optional target effort (module docstring)."""

    name = "Resistive"
    mode = "resistive"

    def __init__(
        self,
        *args,
        K_res: float | Sequence[float] = 0.0,
        B_res: float | Sequence[float] = (20.0, 10.0, 1.0),
        rest: float | Sequence[float] = 0.0,
        target_nm: float | None = None,
        load_min: float = 0.1,
        load_max: float = 5.0,
        **kwargs,
    ) -> None:
        kwargs.setdefault("guidance", 0.0)
        super().__init__(*args, **kwargs)
        self.K_res = np.diag(_diag(K_res, "K_res"))
        self.B_res = np.diag(_diag(B_res, "B_res"))
        self.rest = as_joint_vector(rest, "rest")
        if target_nm is not None and not (np.isfinite(target_nm) and target_nm > 0):
            raise ValueError(f"target_nm: must be a positive torque [N m], got {target_nm}")
        if not (0 < load_min <= 1.0 <= load_max and np.isfinite(load_max)):
            raise ValueError(f"load_min, load_max: need 0 < load_min <= 1 <= load_max, got {load_min}, {load_max}")
        self.target_nm = target_nm
        self.load_bounds = (float(load_min), float(load_max))

    def _resistance(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.K_res, self.B_res, self.rest

    def _effort(self) -> np.ndarray:
        if self.target_nm is None:
            return np.array([0.0, 0.0, 0.5, 1.0, 1.0])
        return np.array([1.0, self.target_nm, 0.5, *self.load_bounds])
