"""What every controller shares: gain validation, packing and the Python-level call."""

from __future__ import annotations

import numpy as np

from core import kernels
from core.params import LegParams


def gain_matrix(value: float | np.ndarray | list, name: str) -> np.ndarray:
    """A 3x3 gain from a scalar (times I), a 3-vector (diagonal) or a 3x3 matrix.

    Raises
    ------
    ValueError
        If it is not finite, symmetric and positive-definite; the message names ``name``.
    """
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = float(arr) * np.eye(3)
    elif arr.shape == (3,):
        arr = np.diag(arr)
    if arr.shape != (3, 3):
        raise ValueError(f"{name}: expected a scalar, 3 values or a 3x3 matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: gains must be finite")
    if not np.allclose(arr, arr.T):
        raise ValueError(f"{name}: gain matrix must be symmetric")
    if np.linalg.eigvalsh(arr).min() <= 0:
        raise ValueError(
            f"{name}: gain matrix must be positive-definite, "
            f"got eigenvalues {np.linalg.eigvalsh(arr).round(6).tolist()}"
        )
    return arr


class Controller:
    """Base class. Subclasses set ``kind`` and fill :meth:`_pack_extra`.

    Parameters
    ----------
    model
        The nominal rigid-body model the controller uses (Ĝ, M̂, V̂); Table 1 by default.
    """

    kind: int = -1
    name: str = ""
    #: What to change when :func:`core.stability.check_stability` refuses the law sampled
    #: (measured per law: for the PD laws less derivative gain helps, for the fuzzy law less K_D hurts).
    sampled_remedy: str = "lower the gains (Kd in particular)"
    #: The 3x3 proportional and derivative gains (set by each subclass; :meth:`pack` reads them).
    Kp: np.ndarray
    Kd: np.ndarray

    def __init__(self, model: LegParams | None = None) -> None:
        self.model = model if model is not None else LegParams()
        self.theta = self.initial_theta()

    # --- state -----------------------------------------------------------
    def initial_theta(self) -> np.ndarray:
        """Initial adaptive parameters (empty for fixed-gain laws)."""
        return np.zeros(0)

    def reset(self) -> None:
        """Clear the controller's state (adaptive parameters back to their initial values)."""
        self.theta = self.initial_theta()

    # --- packing ---------------------------------------------------------
    def pack(self) -> np.ndarray:
        """Flat parameter vector read by :func:`core.kernels.control_law`."""
        head = np.zeros(kernels.C_FUZZY)
        head[kernels.C_KP : kernels.C_KP + 9] = self.Kp.ravel()
        head[kernels.C_KD : kernels.C_KD + 9] = self.Kd.ravel()
        head[kernels.C_BODY : kernels.C_BODY + 16] = self.model.pack()
        return np.concatenate([head, self._pack_extra()])

    def _pack_extra(self) -> np.ndarray:
        return np.zeros(0)

    def flags(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(idpd, fuzzy) switches the compiled kernels are specialised on (``None`` = off)."""
        on = np.ones(1)
        return (on if self.kind == kernels.IDPD_KIND else None, on if self.kind == kernels.FUZZY_KIND else None)

    # --- evaluation ------------------------------------------------------
    def torque(self, q, qd, q_ref, qd_ref, qdd_ref) -> np.ndarray:
        """Joint torque command [N m] at the measured state (does not adapt ``theta``)."""
        tau, _ = self.torque_and_adaptation(q, qd, q_ref, qd_ref, qdd_ref)
        return tau

    def torque_and_adaptation(self, q, qd, q_ref, qd_ref, qdd_ref) -> tuple[np.ndarray, np.ndarray]:
        """Torque and d(theta)/dt at the given state (theta is not changed)."""
        args = [np.ascontiguousarray(v, dtype=float) for v in (q, qd, q_ref, qd_ref, qdd_ref)]
        for name, v in zip(("q", "qd", "q_ref", "qd_ref", "qdd_ref"), args):
            if v.shape != (3,):
                raise ValueError(f"{name}: expected shape (3,), got {v.shape}")
        tau = np.empty(3)
        dtheta = np.zeros(max(self.theta.size, 1))
        qm = np.concatenate(args[0:2])
        ref = np.concatenate(args[2:5])[None, :]
        th = np.ascontiguousarray(self.theta, dtype=float)
        th = th if th.size else np.zeros(1)
        kernels.control_law(*self.flags(), self.pack(), qm, ref, 0, th, 0, tau, dtheta, 0)
        dtheta = dtheta[: self.theta.size]
        return tau, dtheta

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.describe()})"

    def describe(self) -> str:
        """Short human-readable gains."""
        return f"Kp={np.diag(self.Kp).tolist()}, Kd={np.diag(self.Kd).tolist()}"

    def gains(self) -> dict:
        """The gains as plain lists (JSON-friendly)."""
        return {"Kp": self.Kp.tolist(), "Kd": self.Kd.tolist()}
