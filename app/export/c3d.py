"""C3D export for gait-lab software (Mokka, Visual3D, OpenSim's C3D reader; ezc3d reads it back in the tests).

Written directly, frame by frame as the samples stream (a C3D writer library
holds the whole trial in memory: ezc3d 1.7 took about 1.9 kB per frame), in
the C3D float format, Intel byte order:

* **points** (``POINT:ANGLES``, unit ``deg``, at the sample rate): for the leg
  side ``S`` (``L``/``R``) ``SHipAngles``, ``SKneeAngles``, ``SAnkleAngles``
  (X = hip flexion, knee flexion, ankle dorsiflexion in clinical degrees;
  Y = Z = 0, the robot is planar) and the reference ``SHipAnglesRef``, ...;
* **analog channels** at the point rate (one sample per frame): ``HipTorque``,
  ``KneeTorque``, ``AnkleTorque`` [Nm] and the tracking errors ``HipError``, ... [deg];
* **events** (``EVENT`` group): ``Repetition start`` (context ``General``) for
  every repetition that began and ``Safety trip`` for each safety event;
* **subject and session**: ``SUBJECTS:NAMES`` (the patient's pseudonymous code),
  ``PROCESSING:Bodymass`` [kg] and ``Height`` [mm] (Vicon's names), and a
  ``REHAB`` group (session, controller, plant, exercise, prescription JSON,
  software version, sample rate, decimation).

Non-finite values: an analog channel stores the IEEE value (NaN, +/-inf)
itself; an angle point that is not finite keeps its value in X and is marked
invalid (residual -1), which C3D readers show as a gap (ezc3d: NaN). Missing
samples (a gap in the stored indices) are invalid frames.

The frame counter that C3D readers use is 16 bits (ezc3d 1.7 reads at most
65 535 frames and silently drops the rest), so a longer export is refused:
:class:`TooManyFrames` (the API's 422 names ``decimate`` / ``t_from``, ``t_to``).
"""

from __future__ import annotations

import json
import math
import struct
from typing import Any, Iterator

import numpy as np

from app.export import table
from app.export.record import SessionRecord

#: The most frames a C3D file can count (16-bit header word).
MAX_FRAMES = 65535
_POINTS = ("HipAngles", "KneeAngles", "AnkleAngles")
ANALOG_LABELS = ("HipTorque", "KneeTorque", "AnkleTorque", "HipError", "KneeError", "AnkleError")
ANALOG_UNITS = ("Nm", "Nm", "Nm", "deg", "deg", "deg")
_FLOATS_PER_FRAME = 6 * 4 + 6


class TooManyFrames(ValueError):
    """The export would exceed :data:`MAX_FRAMES`; ``limit`` is the smallest decimation that fits."""

    def __init__(self, frames: int, decimate: int, rate_hz: float | None) -> None:
        self.frames = frames
        self.limit = math.ceil(frames * decimate / MAX_FRAMES)
        span = f" ({MAX_FRAMES / rate_hz * decimate:.1f} s at {rate_hz / decimate:g} Hz)" if rate_hz else ""
        super().__init__(
            f"the C3D file would hold {frames} frames; C3D counts at most {MAX_FRAMES}{span}: "
            f"choose decimate >= {self.limit} or a shorter t_from/t_to window"
        )


def point_labels(leg_side: str) -> list[str]:
    """The six point labels for a leg side (``left``/``right``)."""
    s = "L" if str(leg_side).lower().startswith("l") else "R"
    return [s + p for p in _POINTS] + [s + p + "Ref" for p in _POINTS]


# ---------------------------------------------------------------- parameter section
def _param(name: str, gid: int, kind: str, value: Any, desc: str = "") -> bytes:
    """One parameter record, its 'offset to next' pointing right past it."""
    if kind == "char":
        items = [value] if isinstance(value, str) else list(value)
        width = max([len(s) for s in items] + [1])
        data = b"".join(s.encode("ascii", "replace").ljust(width) for s in items)
        dtype, dims = -1, ([width] if isinstance(value, str) else [width, len(items)])
    else:
        arr = np.atleast_1d(np.asarray(value, dtype="<i2" if kind == "int" else "<f4"))
        dtype, data = (2 if kind == "int" else 4), arr.tobytes()
        dims = [] if np.ndim(value) == 0 else list(arr.shape[::-1])
    body = struct.pack("<bB", dtype, len(dims)) + bytes(dims) + data + struct.pack("<B", len(desc)) + desc.encode()
    nm = name.encode()
    return struct.pack("<bb", len(nm), gid) + nm + struct.pack("<h", len(body) + 2) + body


def _group(name: str, gid: int, desc: str) -> bytes:
    nm = name.encode()
    body = struct.pack("<B", len(desc)) + desc.encode()
    return struct.pack("<bb", len(nm), -gid) + nm + struct.pack("<h", len(body) + 2) + body


def _chunks(text: str, width: int = 255) -> list[str]:
    return [text[i : i + width] for i in range(0, len(text), width)] or [""]


def _parameters(record: SessionRecord, frames: int, rate: float, decimate: int, data_start: int) -> bytes:
    meta = record.metadata()
    labels = point_labels(record.patient["leg_side"])
    reps = record.repetition_starts()
    trips = [e for e in record.safety_events() if e.get("t") is not None]
    ev_labels = ["Repetition start"] * len(reps) + ["Safety trip"] * len(trips)
    ev_desc = [f"repetition {k + 1}" for k in range(len(reps))] + [
        f"{e.get('cause') or 'safety'}: {e['message']}"[:120] for e in trips
    ]
    ev_t = list(reps) + [float(e["t"]) for e in trips]
    n_ev = len(ev_t)
    groups: list[tuple[str, str, list[tuple[str, str, Any, str]]]] = [
        (
            "POINT",
            "3-D point parameters",
            [
                ("USED", "int", 6, "number of points"),
                ("FRAMES", "int", np.uint16(frames).view("<i2"), "number of frames (read as unsigned)"),
                ("DATA_START", "int", data_start, "first block of data"),
                ("SCALE", "float", -1.0, "negative: float data"),
                ("RATE", "float", rate, "frames per second"),
                ("LABELS", "char", labels, ""),
                (
                    "DESCRIPTIONS",
                    "char",
                    [
                        "hip flexion (X)",
                        "knee flexion (X)",
                        "ankle dorsiflexion (X)",
                        "reference hip flexion (X)",
                        "reference knee flexion (X)",
                        "reference ankle dorsiflexion (X)",
                    ],
                    "",
                ),
                ("UNITS", "char", "mm", "marker units (there are no markers)"),
                ("ANGLES", "char", labels, "points that are joint angles"),
                ("ANGLE_UNITS", "char", "deg", ""),
                ("TYPE_GROUPS", "char", ["ANGLES"], ""),
            ],
        ),
        (
            "ANALOG",
            "analog data parameters",
            [
                ("USED", "int", len(ANALOG_LABELS), "number of channels"),
                ("LABELS", "char", list(ANALOG_LABELS), ""),
                (
                    "DESCRIPTIONS",
                    "char",
                    [
                        "commanded hip torque",
                        "commanded knee torque",
                        "commanded ankle torque",
                        "hip tracking error q_ref - q",
                        "knee tracking error q_ref - q",
                        "ankle tracking error q_ref - q",
                    ],
                    "",
                ),
                ("GEN_SCALE", "float", 1.0, ""),
                ("SCALE", "float", [1.0] * 6, ""),
                ("OFFSET", "int", [0] * 6, ""),
                ("UNITS", "char", list(ANALOG_UNITS), ""),
                ("RATE", "float", rate, "samples per second"),
                ("FORMAT", "char", "SIGNED", ""),
                ("BITS", "int", 16, ""),
            ],
        ),
        (
            "EVENT",
            "events",
            [
                ("USED", "int", n_ev, "number of events"),
                ("CONTEXTS", "char", ["General"] * n_ev or [""], ""),
                ("LABELS", "char", ev_labels or [""], ""),
                ("DESCRIPTIONS", "char", ev_desc or [""], ""),
                ("SUBJECTS", "char", [record.patient["code"]] * n_ev or [""], ""),
                ("TIMES", "float", np.array([[0.0, t] for t in ev_t] or [[0.0, 0.0]]), "minutes, seconds"),
                ("ICON_IDS", "int", [1] * n_ev or [0], ""),
                ("GENERIC_FLAGS", "int", [0] * n_ev or [0], ""),
            ],
        ),
        (
            "SUBJECTS",
            "subjects",
            [
                ("USED", "int", 1, ""),
                ("NAMES", "char", [record.patient["code"]], "pseudonymous patient code"),
                ("MARKER_SETS", "char", [""], ""),
                ("IS_STATIC", "int", 0, ""),
            ],
        ),
        (
            "PROCESSING",
            "subject measurements",
            [
                ("Bodymass", "float", float(record.patient["body_mass_kg"]), "kg"),
                ("Height", "float", float(record.patient["height_m"]) * 1000.0, "mm"),
            ],
        ),
        (
            "TRIAL",
            "trial",
            [
                ("ACTUAL_START_FIELD", "int", [1, 0], ""),
                ("ACTUAL_END_FIELD", "int", np.array([frames & 0xFFFF, frames >> 16], dtype=np.uint16).view("<i2"), ""),
                ("CAMERA_RATE", "float", rate, ""),
            ],
        ),
        ("FORCE_PLATFORM", "force platforms", [("USED", "int", 0, "")]),
        (
            "REHAB",
            "rehabilitation robot session",
            [
                ("SESSION_ID", "char", str(record.id), ""),
                ("SOFTWARE", "char", f"{meta['software']} {meta['software_version']}", ""),
                ("STATE", "char", str(meta["state"]), ""),
                ("STARTED_AT", "char", str(meta["started_at"] or ""), "UTC"),
                ("EXERCISE", "char", str(meta["exercise_type"]), ""),
                ("CONTROLLER", "char", str(meta["controller"]), ""),
                ("PLANT", "char", str(meta["plant"]), ""),
                ("LEG_SIDE", "char", str(meta["leg_side"]), ""),
                ("SAMPLE_RATE", "float", float(meta["sample_rate_hz"] or rate), "stored samples per second"),
                ("DECIMATE", "int", decimate, "every n-th stored sample"),
                ("PRESCRIPTION", "char", _chunks(json.dumps(meta["prescription"], default=str)), "JSON, in pieces"),
            ],
        ),
    ]
    records = []
    for gid, (gname, gdesc, params) in enumerate(groups, start=1):
        records.append(_group(gname, gid, gdesc))
        records += [_param(name, gid, kind, value, desc) for name, kind, value, desc in params]
    last = records[-1]
    at = 2 + abs(struct.unpack_from("<b", last)[0])
    records[-1] = last[:at] + b"\x00\x00" + last[at + 2 :]  # "offset to next" 0: the end of the section
    return b"".join(records)


def _header(frames: int, rate: float, data_start: int) -> bytes:
    words = np.zeros(256, dtype="<u2")
    h = bytearray(words.tobytes())
    h[0], h[1] = 2, 0x50
    struct.pack_into("<HHHHH", h, 2, 6, len(ANALOG_LABELS), 1, min(frames, MAX_FRAMES), 10)
    struct.pack_into("<f", h, 12, -1.0)
    struct.pack_into("<HH", h, 16, data_start, 1)
    struct.pack_into("<f", h, 20, rate)
    struct.pack_into("<H", h, 2 * 149, 12345)  # word 150: 4-character event labels supported
    return bytes(h)


# ---------------------------------------------------------------- frames
def _frames(vals: np.ndarray) -> np.ndarray:
    """(n, 30) float32 frames from :func:`app.export.table.values` rows."""
    n = vals.shape[0]
    f = np.zeros((n, 6, 4), dtype=np.float32)
    f[:, 0:3, 0] = vals[:, 18:21]
    f[:, 3:6, 0] = vals[:, 21:24]
    ok = np.isfinite(f[:, :, 0])
    f[:, :, 3] = np.where(ok, 0.0, -1.0)
    analog = np.concatenate([vals[:, 12:15], np.degrees(vals[:, 15:18].astype(float)).astype(np.float32)], axis=1)
    return np.concatenate([f.reshape(n, 24), analog], axis=1)


def _invalid(n: int) -> np.ndarray:
    f = np.zeros((n, _FLOATS_PER_FRAME), dtype=np.float32)
    f[:, :24] = np.tile(np.array([np.nan, 0.0, 0.0, -1.0], dtype=np.float32), 6)
    f[:, 24:] = np.nan
    return f


def stream(
    record: SessionRecord, decimate: int = 1, t_from: float | None = None, t_to: float | None = None
) -> Iterator[bytes]:
    """The C3D file in pieces; raises :class:`TooManyFrames` before the first piece if it would not fit."""
    i0, i1 = record.index_range(t_from, t_to)
    first = -(-i0 // decimate) * decimate
    frames = max(0, -(-(i1 - first) // decimate))
    if frames > MAX_FRAMES:
        raise TooManyFrames(frames, decimate, record.sample_rate_hz)
    rate = float(record.sample_rate_hz or 1000.0) / decimate
    params = b"\x01\x50\x00\x54" + _parameters(record, frames, rate, decimate, 0)
    blocks = -(-len(params) // 512)
    data_start = 2 + blocks
    params = b"\x01\x50" + bytes([blocks, 84]) + _parameters(record, frames, rate, decimate, data_start)
    params = params.ljust(blocks * 512, b"\x00")

    def pieces() -> Iterator[bytes]:
        yield _header(frames, rate, data_start) + params
        pos = 0
        for block in record.blocks(decimate, t_from, t_to):
            keep = (block.index >= first) & (block.index < i1)
            if not keep.any() or pos >= frames:
                continue
            k = (block.index[keep] - first) // decimate
            out = _invalid(int(k[-1]) + 1 - pos)
            out[k - pos] = _frames(table.values(block)[keep])
            pos = int(k[-1]) + 1
            yield out.tobytes()
        if pos < frames:
            yield _invalid(frames - pos).tobytes()

    return pieces()
