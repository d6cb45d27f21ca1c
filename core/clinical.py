"""Clinical joint angles and the robot's joint coordinates.

The patient lies supine with the leg along +x at q = 0 (docs/design.md):

* hip flexion        = theta1
* knee flexion       = -theta2
* ankle dorsiflexion = theta3 - pi/2   (negative is plantarflexion)

Functions take and return radians unless their name says ``deg``; arrays have
shape ``(..., 3)`` ordered hip, knee, ankle.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

_SIGN = np.array([1.0, -1.0, 1.0])
_OFFSET = np.array([0.0, 0.0, np.pi / 2])

JOINTS = ("hip", "knee", "ankle")
CLINICAL_NAMES = ("hip_flexion", "knee_flexion", "ankle_dorsiflexion")

#: The device's mechanical range in clinical degrees (min, max) per joint. The
#: paper gives none; these are the hardware stops assumed for the simulated
#: device, chosen to contain the normal adult passive ranges (AAOS norms:
#: hip flexion 0-120, knee flexion 0-135, ankle 20 dorsi / 50 plantar).
HARDWARE_LIMITS_DEG = np.array([[-15.0, 125.0], [-5.0, 140.0], [-50.0, 30.0]])

#: Normal adult passive range of motion (clinical degrees), used to reject
#: prescriptions outside clinical norms (American Academy of Orthopaedic Surgeons).
CLINICAL_NORMS_DEG = np.array([[-10.0, 120.0], [0.0, 135.0], [-50.0, 20.0]])


def clinical_to_joint(clinical: np.ndarray) -> np.ndarray:
    """Clinical angles (rad) -> joint coordinates q (rad)."""
    return np.asarray(clinical, dtype=float) * _SIGN + _OFFSET


def joint_to_clinical(q: np.ndarray) -> np.ndarray:
    """Joint coordinates q (rad) -> clinical angles (rad)."""
    return (np.asarray(q, dtype=float) - _OFFSET) * _SIGN


def clinical_deg_to_joint(clinical_deg: npt.ArrayLike) -> np.ndarray:
    """Clinical angles in degrees -> joint coordinates q (rad)."""
    return clinical_to_joint(np.radians(clinical_deg))


def joint_to_clinical_deg(q: np.ndarray) -> np.ndarray:
    """Joint coordinates q (rad) -> clinical angles in degrees."""
    return np.degrees(joint_to_clinical(q))


def clinical_limits_to_joint(limits_deg: np.ndarray) -> np.ndarray:
    """Per-joint clinical (min, max) degrees -> joint-coordinate (min, max) radians.

    The knee's sign flip swaps its bounds.
    """
    lim = np.asarray(limits_deg, dtype=float)
    a = clinical_deg_to_joint(lim[:, 0])
    b = clinical_deg_to_joint(lim[:, 1])
    return np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1)
