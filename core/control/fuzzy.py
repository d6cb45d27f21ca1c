"""Adaptive fuzzy sliding-mode controller, the paper's comparison baseline [13].

Reference [13] (Do & Vu 2017) is not available, so this is the standard
adaptive fuzzy compensation controller of L.-X. Wang, *Adaptive Fuzzy Systems
and Control* (1994) in the robot form of J. Liu, *Robot Control System Design
and MATLAB Simulation* (Springer 2017, Ch. "adaptive fuzzy compensation"):

    e = q_d - q,  s = ė + Λ e                               (sliding variable)
    τ_i = [τ_ff,i] + F̂_i(x_i | Θ_i) + K_D,i s_i + W_i tanh(s_i / φ_i)
    F̂_i = Θ_iᵀ ξ(x_i),  x_i = (q_i, q̇_i)
    Θ̇_i = Γ_i (s_i ξ(x_i) - σ_i Θ_i),  with projection |Θ_ij| <= Θ_max,i

Rule base (per joint): 5 Gaussian sets on q_i ("NB NS ZE PS PB", centres
-π/2 ... π/2 rad, spacing π/4 = width) times 5 on q̇_i (centres -2 ... 2 rad/s,
width 1 rad/s) = 25 rules "IF q_i is A_a AND q̇_i is B_b THEN F_i = Θ_i,ab";
product inference, centre-average defuzzification, so ξ are the normalised
rule firing strengths (Σ ξ = 1). The consequents Θ start at zero: the controller
knows nothing of gravity or inertia and learns the compensation online, which
is what makes it "need no exact model". σ-modification (leakage) and the
projection keep Θ bounded under noise and disturbance; the tanh term is the
smoothed robust switching term (boundary layer φ).

With ``feedforward=True`` a nominal-model term τ_ff = M̂(q̈_d + Λė) + Ĉ(q̇_d + Λe) + Ĝ
is added and the fuzzy system only learns the model error.

Defaults (chosen for the paper's hip sine, documented, not fitted to a number):
Λ = 8 1/s; K_D = (20, 10, 2) N m s/rad; W = (2, 1, 0.1) N m; φ = 0.05 rad/s;
Γ = (2000, 1000, 40); σ = 1e-4; Θ_max = (100, 50, 5) N m. The adaptation rate
Γ sets how fast the fuzzy system learns the hip's gravity load (~28 N m); the
leakage σ is kept small because the steady tracking bias it causes is about
σ Θ / ξ in s.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from core import kernels
from core.control.base import Controller, gain_matrix
from core.params import LegParams, as_joint_vector

Q_CENTRES = np.linspace(-np.pi / 2, np.pi / 2, 5)
V_CENTRES = np.linspace(-2.0, 2.0, 5)
N_RULES = Q_CENTRES.size * V_CENTRES.size


class AdaptiveFuzzy(Controller):
    """Adaptive fuzzy sliding controller (see the module docstring for the law and rule base)."""

    kind = kernels.FUZZY_KIND
    name = "Fuzzy"
    # Patient plant, hip ROM at 1 kHz (growth rate of the linearised loop; refused above 0.1/s):
    # defaults 0.16/s; gamma / 2 -0.002/s; Lambda 4 -0.004/s; K_D x 2 -0.004/s; K_D / 2 1.24/s.
    sampled_remedy = "lower the adaptation rates gamma or Lambda (a lower K_D makes it worse)"

    def __init__(self, Lambda: float | Sequence[float] = 8.0, K_D: float | Sequence[float] = (20.0, 10.0, 2.0),
                 W: float | Sequence[float] = (2.0, 1.0, 0.1), phi: float | Sequence[float] = 0.05,
                 gamma: float | Sequence[float] = (2000.0, 1000.0, 40.0), sigma: float | Sequence[float] = 1e-4,
                 theta_max: float | Sequence[float] = (100.0, 50.0, 5.0), feedforward: bool = False,
                 model: LegParams | None = None) -> None:
        self.Lambda = self._positive(Lambda, "Lambda")
        self.K_D = self._positive(K_D, "K_D")
        self.W = self._positive(W, "W", allow_zero=True)
        self.phi = self._positive(phi, "phi")
        self.gamma = self._positive(gamma, "gamma", allow_zero=True)
        self.sigma = self._positive(sigma, "sigma", allow_zero=True)
        self.theta_max = self._positive(theta_max, "theta_max")
        self.feedforward = bool(feedforward)
        # Equivalent PD gains of K_D s = K_D ė + K_D Λ e (for display and the base packing).
        self.Kp = gain_matrix(self.K_D * self.Lambda, "K_D*Lambda")
        self.Kd = gain_matrix(self.K_D, "K_D")
        super().__init__(model)

    @staticmethod
    def _positive(value, name: str, allow_zero: bool = False) -> np.ndarray:
        arr = as_joint_vector(value, name)
        if np.any(arr < 0) or (not allow_zero and np.any(arr == 0)):
            rel = "non-negative" if allow_zero else "positive"
            raise ValueError(f"{name}: every value must be {rel}, got {arr.tolist()}")
        return arr

    def initial_theta(self) -> np.ndarray:
        """Θ = 0 for all 3 x 25 rule consequents: no prior model knowledge."""
        return np.zeros(3 * N_RULES)

    def _pack_extra(self) -> np.ndarray:
        return np.concatenate([
            self.Lambda, self.K_D, self.W, self.phi, self.gamma, self.sigma, self.theta_max,
            [1.0 if self.feedforward else 0.0, Q_CENTRES.size, V_CENTRES.size,
             Q_CENTRES[1] - Q_CENTRES[0], V_CENTRES[1] - V_CENTRES[0]],
            Q_CENTRES, V_CENTRES,
        ])

    def describe(self) -> str:
        return (f"Lambda={self.Lambda.tolist()}, K_D={self.K_D.tolist()}, gamma={self.gamma.tolist()}, "
                f"feedforward={self.feedforward}")

    def gains(self) -> dict:
        return {"Lambda": self.Lambda.tolist(), "K_D": self.K_D.tolist(), "W": self.W.tolist(),
                "phi": self.phi.tolist(), "gamma": self.gamma.tolist(), "sigma": self.sigma.tolist(),
                "theta_max": self.theta_max.tolist(), "feedforward": self.feedforward}

    def rule_table(self, joint: int) -> np.ndarray:
        """Current consequents Θ of ``joint`` as a 5 x 5 table (rows: q sets, columns: q̇ sets)."""
        return self.theta[joint * N_RULES:(joint + 1) * N_RULES].reshape(Q_CENTRES.size, V_CENTRES.size)
