"""Closed-form rigid-body dynamics of the 3-link leg, Eqs. (1) and (6).

``M(q) qdd + C(q, qd) qd + G(q) = tau`` with relative joint angles
``q = [theta1, theta2, theta3]`` (hip, knee, ankle), theta1 from the horizontal
+x axis, gravity along -y. The numbers are computed by the compiled kernels in
:mod:`core.kernels`; this class only holds the packed parameters.
"""

from __future__ import annotations

import numpy as np

from core import kernels
from core.params import LegParams


def _vec(x: object, name: str) -> np.ndarray:
    arr = np.ascontiguousarray(x, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,), got {arr.shape}")
    return arr


class LegDynamics:
    """Inertia, Coriolis and gravity terms of the leg for a given :class:`LegParams`.

    Examples
    --------
    >>> dyn = LegDynamics()
    >>> dyn.gravity_vector([0, 0, 0]).round(6)
    array([28.304303,  8.880503,  0.404663])
    """

    def __init__(self, params: LegParams | None = None) -> None:
        self.params = params if params is not None else LegParams()
        self.packed = self.params.pack()

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Symmetric positive-definite inertia matrix M(q) [kg m^2], Eq. (1)."""
        M = np.empty((3, 3))
        kernels.mass_matrix(self.packed, _vec(q, "q"), M)
        return M

    def coriolis_matrix(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Christoffel-form C(q, qd) of Eq. (6); dM/dt - 2C is skew-symmetric."""
        C = np.empty((3, 3))
        kernels.coriolis_matrix(self.packed, _vec(q, "q"), _vec(qd, "qd"), C)
        return C

    def velocity_coupling(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """V(q, qd) = C(q, qd) qd [N m], Eq. (1)."""
        V = np.empty(3)
        kernels.coriolis_vector(self.packed, _vec(q, "q"), _vec(qd, "qd"), V)
        return V

    def gravity_vector(self, q: np.ndarray) -> np.ndarray:
        """Gravity torques G(q) [N m], Eq. (1)."""
        G = np.empty(3)
        kernels.gravity_vector(self.packed, _vec(q, "q"), G)
        return G

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """tau = M(q) qdd + V(q, qd) + G(q), Eq. (1)."""
        return self.mass_matrix(q) @ _vec(qdd, "qdd") + self.velocity_coupling(q, qd) + self.gravity_vector(q)

    def forward_dynamics(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """qdd = M(q)^-1 (tau - V(q, qd) - G(q)), Eq. (18) without the controller."""
        rhs = _vec(tau, "tau") - self.velocity_coupling(q, qd) - self.gravity_vector(q)
        out = np.empty(3)
        kernels.solve3(self.mass_matrix(q), rhs, out)
        return out

    def kinetic_energy(self, q: np.ndarray, qd: np.ndarray) -> float:
        """qd^T M(q) qd / 2 [J]."""
        qd = _vec(qd, "qd")
        return 0.5 * float(qd @ self.mass_matrix(q) @ qd)

    def potential_energy(self, q: np.ndarray) -> float:
        """Gravitational potential energy [J], zero with the leg along +x; dU/dq = G(q)."""
        p = self.params
        q = _vec(q, "q")
        m, L, a = p.masses, p.lengths, p.com
        s1, s12, s123 = np.sin(q[0]), np.sin(q[0] + q[1]), np.sin(q.sum())
        return p.g * (
            (m[0] * a[0] + (m[1] + m[2]) * L[0]) * s1 + (m[1] * a[1] + m[2] * L[1]) * s12 + m[2] * a[2] * s123
        )

    def joint_positions(self, q: np.ndarray) -> np.ndarray:
        """Planar positions (x, y) [m] of hip, knee, ankle and toe, shape (4, 2)."""
        q = _vec(q, "q")
        phi = np.cumsum(q)
        pts = np.zeros((4, 2))
        for i in range(3):
            pts[i + 1] = pts[i] + self.params.lengths[i] * np.array([np.cos(phi[i]), np.sin(phi[i])])
        return pts
