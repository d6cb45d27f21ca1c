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

Two approximators (``approximator=``):

* ``"joint"`` (decentralised, the form above): F̂_i sees only (q_i, q̇_i). The function
  it must learn is f_i = [M(q) q̈_r + C(q, q̇) q̇_r + G(q)]_i with q̈_r = q̈_d + Λė: it
  depends on q̈_r and on the other joints, which no function of (q_i, q̇_i) can
  represent. The robust term W cannot cover that error (it would need W of the
  order of M q̈_r), so the UUB argument holds only in part; what does the work is
  the high Γ acting as integral action on s (with Γ = 0 the hip sine's error after
  2 s is 0.164 rad, against 0.012 with adaptation — tests).
* ``"coupled"``: the same rule antecedents on (q_i, q̇_i), with first-order
  Takagi-Sugeno consequents in every joint's reference acceleration,
  F̂_i = Σ_r ξ_r(x_i) (Θ_ir0 + Σ_k Θ_irk q̈_r,k / A), A = ``accel_scale``. This can
  represent the inertial coupling M_ik(q_i) q̈_r,k exactly in form (gravity's dependence
  on the other joints' angles remains outside it; at the clinical speeds the Coriolis
  term is small). 4 x 75 consequents. Measured against ``"joint"`` in docs/science.md.

Defaults: W = (2, 1, 0.1) N m; φ = 0.05 rad/s; σ = 1e-4 (the steady tracking bias
the leakage causes is about σ Θ / ξ in s, so it is kept small); Θ_max = (45.6, 45.6,
5) N m — at or below what the drive can deliver (Table 1's motor at 30 A gives
Kg Km i_max = 45.6 N m, :class:`core.params.MotorParams`): a consequent beyond it would
ask the approximator for torque the actuator does not have (it was 100 N m for the
hip before issue 16). Λ, K_D and Γ are *tuned* (:mod:`core.tuning`): a 3 x 3 x 3 grid of
scale factors around the hand-chosen Λ = 8 1/s, K_D = (20, 10, 2) N m s/rad,
Γ = (2000, 1000, 40), on one exercise only — the clinical ``gait`` pattern on the
``patient`` scenario (all three joints move; 1 kHz sampled; the stability check must
accept the point) — and reported on the held-out exercises, the paper's step and
sine among them (docs/science.md). Before, the defaults had been chosen on the
paper's hip sine, the exercise Table 2 reports the fuzzy controller on.
"""

from __future__ import annotations

from typing import Sequence, TypedDict

import numpy as np

from core import kernels
from core.control.base import Controller, gain_matrix
from core.params import LegParams, MotorParams, as_joint_vector

Q_CENTRES = np.linspace(-np.pi / 2, np.pi / 2, kernels.FUZZY_SETS)
V_CENTRES = np.linspace(-2.0, 2.0, kernels.FUZZY_SETS)
N_RULES = Q_CENTRES.size * V_CENTRES.size
#: The compiled law computes the memberships as powers of one exponential, which needs equally spaced centres
#: (core.kernels.memberships); the Gaussians' widths equal the spacing.
Q_SPACING = float(Q_CENTRES[1] - Q_CENTRES[0])
V_SPACING = float(V_CENTRES[1] - V_CENTRES[0])
Q_WIDTH, V_WIDTH = Q_SPACING, V_SPACING
assert np.allclose(np.diff(Q_CENTRES), Q_SPACING, rtol=1e-12) and np.allclose(np.diff(V_CENTRES), V_SPACING, rtol=1e-12)
APPROXIMATORS = ("joint", "coupled")
#: Consequents per rule: the constant, and with the coupled approximator one per joint's q̈_r.
CONSEQUENTS = {"joint": 1, "coupled": 4}
#: Projection bound: the drive's torque limit on hip and knee (Table 1's motor), 5 N m on the ankle.
DRIVE_TORQUE_LIMIT = float(MotorParams().torque_limit[0])
THETA_MAX = (DRIVE_TORQUE_LIMIT, DRIVE_TORQUE_LIMIT, 5.0)


class FuzzyGains(TypedDict):
    """Λ, K_D and Γ of :class:`AdaptiveFuzzy` (keyword arguments of its constructor)."""

    Lambda: float
    K_D: tuple[float, float, float]
    gamma: tuple[float, float, float]


#: The tuned Lambda, K_D and Gamma (core.tuning.tune_fuzzy on the gait exercise, patient scenario).
#: The grid's best accepted point is its upper corner (2 x the hand-chosen Λ, K_D and Γ) for both
#: approximators: the tracking error falls with the gains as long as the loop is accepted. The grid does not
#: bracket it: beyond the corner the error keeps falling while the torque's chatter grows (docs/science.md,
#: "Tuned on one exercise").
TUNED: FuzzyGains = {"Lambda": 16.0, "K_D": (40.0, 20.0, 4.0), "gamma": (4000.0, 2000.0, 80.0)}


class AdaptiveFuzzy(Controller):
    """Adaptive fuzzy sliding controller (see the module docstring for the law and rule base)."""

    kind = kernels.FUZZY_KIND
    name = "Fuzzy"
    # Patient plant, hip ROM at 1 kHz (growth rate of the linearised loop; refused above 0.1/s):
    # defaults 0.16/s; gamma / 2 -0.002/s; Lambda 4 -0.004/s; K_D x 2 -0.004/s; K_D / 2 1.24/s.
    sampled_remedy = "lower the adaptation rates gamma or Lambda (a lower K_D makes it worse)"

    def __init__(
        self,
        Lambda: float | Sequence[float] = TUNED["Lambda"],
        K_D: float | Sequence[float] = TUNED["K_D"],
        W: float | Sequence[float] = (2.0, 1.0, 0.1),
        phi: float | Sequence[float] = 0.05,
        gamma: float | Sequence[float] = TUNED["gamma"],
        sigma: float | Sequence[float] = 1e-4,
        theta_max: float | Sequence[float] = THETA_MAX,
        feedforward: bool = False,
        approximator: str = "joint",
        accel_scale: float = 10.0,
        model: LegParams | None = None,
    ) -> None:
        if approximator not in APPROXIMATORS:
            raise ValueError(f"approximator: expected one of {list(APPROXIMATORS)}, got {approximator!r}")
        if not (np.isfinite(accel_scale) and accel_scale > 0):
            raise ValueError(f"accel_scale: must be a positive acceleration [rad/s^2], got {accel_scale}")
        self.approximator = approximator
        self.accel_scale = float(accel_scale)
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
        """Θ = 0 for all rule consequents (3 x 25, or 3 x 25 x 4 coupled): no prior model knowledge."""
        return np.zeros(3 * N_RULES * CONSEQUENTS[self.approximator])

    def _pack_extra(self) -> np.ndarray:
        return np.concatenate(
            [
                self.Lambda,
                self.K_D,
                self.W,
                self.phi,
                self.gamma,
                self.sigma,
                self.theta_max,
                [
                    1.0 if self.feedforward else 0.0,
                    1.0 if self.approximator == "coupled" else 0.0,
                    self.accel_scale,
                    Q_SPACING / Q_WIDTH**2,
                    V_SPACING / V_WIDTH**2,
                    np.exp(-((Q_SPACING / Q_WIDTH) ** 2) / 2),
                    np.exp(-((V_SPACING / V_WIDTH) ** 2) / 2),
                ],
                Q_CENTRES,
                V_CENTRES,
            ]
        )

    def describe(self) -> str:
        return (
            f"Lambda={self.Lambda.tolist()}, K_D={self.K_D.tolist()}, gamma={self.gamma.tolist()}, "
            f"feedforward={self.feedforward}, approximator={self.approximator!r}"
        )

    def gains(self) -> dict:
        return {
            "Lambda": self.Lambda.tolist(),
            "K_D": self.K_D.tolist(),
            "W": self.W.tolist(),
            "phi": self.phi.tolist(),
            "gamma": self.gamma.tolist(),
            "sigma": self.sigma.tolist(),
            "theta_max": self.theta_max.tolist(),
            "feedforward": self.feedforward,
            "approximator": self.approximator,
            "accel_scale": self.accel_scale,
        }

    def rule_table(self, joint: int) -> np.ndarray:
        """Current consequents Θ of ``joint``: 5 x 5 (rows: q sets, columns: q̇ sets), with a last axis of 4
        (constant, q̈_r of hip, knee, ankle) for the coupled approximator."""
        k = CONSEQUENTS[self.approximator]
        block = self.theta[joint * N_RULES * k : (joint + 1) * N_RULES * k]
        return (
            block.reshape(Q_CENTRES.size, V_CENTRES.size, k)[..., 0]
            if k == 1
            else block.reshape(Q_CENTRES.size, V_CENTRES.size, k)
        )
