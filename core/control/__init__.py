"""The three controllers: CGPD (Eq. 11), IDPD (Eqs. 12, 14) and the adaptive fuzzy controller.

All share one call signature, ``controller.torque(q, qd, q_ref, qd_ref, qdd_ref)``,
hold a *nominal* model (what the controller believes, which may differ from the
simulated plant) and keep their state explicitly; ``reset()`` clears it.
"""

from core.control.base import Controller, gain_matrix
from core.control.cgpd import CGPD
from core.control.fuzzy import AdaptiveFuzzy
from core.control.idpd import IDPD

CONTROLLERS = {"cgpd": CGPD, "idpd": IDPD, "fuzzy": AdaptiveFuzzy}


def make_controller(name: str, gains: dict | None = None, model=None) -> Controller:
    """Build a controller by name (``"cgpd"``, ``"idpd"``, ``"fuzzy"``) with optional gains.

    ``gains`` holds keyword arguments of the class (``Kp``, ``Kd`` for the PD laws,
    ``Lambda``, ``K_D``, ``gamma``, ... for the fuzzy one).
    """
    key = name.lower()
    if key not in CONTROLLERS:
        raise ValueError(f"controller: expected one of {sorted(CONTROLLERS)}, got {name!r}")
    return CONTROLLERS[key](model=model, **(gains or {}))


__all__ = ["Controller", "CGPD", "IDPD", "AdaptiveFuzzy", "CONTROLLERS", "make_controller", "gain_matrix"]
