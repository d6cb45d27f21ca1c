"""The tabular view of a session's samples, shared by CSV, JSON and Parquet: columns, units, descriptions.

One row per sample: ``t`` [s] (float64), the 18 stored channels (float32,
SI units) and the clinical angles of ``q`` and ``q_ref`` in degrees
(``core.clinical``: hip flexion = θ1, knee flexion = −θ2, ankle
dorsiflexion = θ3 − π/2), computed from the stored float32 values and kept
as float32.
"""

from __future__ import annotations

import numpy as np

from app.export.record import Block
from app.store.samples import CHANNELS, FIELDS
from core.clinical import joint_to_clinical_deg

#: Unit of each stored field (UCUM spelling).
UNITS = {"q": "rad", "qd": "rad/s", "q_ref": "rad", "qd_ref": "rad/s", "tau": "N.m", "error": "rad"}
DESCRIPTIONS = {
    "q": "joint angle (relative, robot coordinates)",
    "qd": "joint velocity",
    "q_ref": "reference joint angle",
    "qd_ref": "reference joint velocity",
    "tau": "commanded joint torque",
    "error": "tracking error e = q_ref - q",
}
CLINICAL = ("hip_flexion_deg", "knee_flexion_deg", "ankle_dorsiflexion_deg")
CLINICAL_REF = tuple(c.replace("_deg", "_ref_deg") for c in CLINICAL)
#: Value columns after ``t``, in order.
VALUE_COLUMNS = CHANNELS + CLINICAL + CLINICAL_REF
#: Every column of CSV and JSON rows.
COLUMNS = ("t",) + VALUE_COLUMNS


def unit(column: str) -> str:
    """The unit of a column."""
    if column == "t":
        return "s"
    if column == "index":
        return "1"
    if column.endswith("_deg"):
        return "deg"
    return UNITS[column.rsplit("_", 1)[0]]


def description(column: str) -> str:
    """One line saying what a column holds."""
    if column == "t":
        return "simulated time since the session started"
    if column == "index":
        return "sample index in the session (0-based; a gap means samples that were not stored)"
    if column in CLINICAL or column in CLINICAL_REF:
        what = column.replace("_ref_deg", "").replace("_deg", "").replace("_", " ")
        return f"{'reference ' if '_ref_' in column else ''}{what}, clinical angle"
    field, joint = column.rsplit("_", 1)
    return f"{DESCRIPTIONS[field]}, {joint}"


def values(block: Block) -> np.ndarray:
    """(n, 24) float32 matrix of :data:`VALUE_COLUMNS` for a block."""
    n = block.t.size
    out = np.empty((n, len(VALUE_COLUMNS)), dtype=np.float32)
    for k, f in enumerate(FIELDS):
        out[:, 3 * k : 3 * k + 3] = block.arrays[f]
    q = out[:, 0:3].astype(float)
    qr = out[:, 6:9].astype(float)
    with np.errstate(invalid="ignore"):
        out[:, 18:21] = joint_to_clinical_deg(q)
        out[:, 21:24] = joint_to_clinical_deg(qr)
    return out
