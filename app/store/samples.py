"""The stored encoding of full-rate sample blocks (one chunk row each).

A block holds ``n`` consecutive samples: time ``t`` (float64) and 18 float32
channels - ``q``, ``qd``, ``q_ref``, ``qd_ref``, ``tau``, ``error`` for hip,
knee, ankle (rad, rad/s, N m). Every value, non-finite ones included, is kept
bit for bit (the channels as the float32 they were stored as).

Two versions are read; :func:`encode` writes the newest.

* ``RS01`` (version 1): ``zlib(b"RS01" | n (u32) | t (n f8) | samples (n x 18 f4, row-major))``.
* ``RS02`` (version 2): ``b"RS02" | n (u32) | zstd(planes)``, where ``planes``
  is column by column (``t``, then the 18 channels in :data:`CHANNELS` order)
  the difference of each value's bit pattern from the previous one's (a
  wrapping integer subtraction, exactly invertible), split into byte planes
  (all first bytes, then all second bytes, ...). Slowly changing signals then
  differ in their low bytes only and the planes of high bytes compress to
  almost nothing: about 34 bytes per sample instead of about 50.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np
import zstandard

from core.clinical import JOINTS

FIELDS = ("q", "qd", "q_ref", "qd_ref", "tau", "error")
#: The 18 stored channels, ``<field>_<joint>``, in storage order.
CHANNELS = tuple(f"{f}_{j}" for f in FIELDS for j in JOINTS)
#: The version :func:`encode` writes.
FORMAT_VERSION = 2

_HEADER = struct.Struct("<4sI")
_V1, _V2 = b"RS01", b"RS02"
_ZSTD_LEVEL = 3


def _planes(words: np.ndarray) -> bytes:
    """Delta of consecutive words (along the last axis), as byte planes."""
    d = np.diff(words, axis=-1, prepend=np.zeros(words.shape[:-1] + (1,), words.dtype))
    width = words.dtype.itemsize
    return np.ascontiguousarray(d).view(np.uint8).reshape(-1, words.shape[-1], width).transpose(0, 2, 1).tobytes()


def _unplanes(buf: bytes, rows: int, n: int, dtype: str) -> np.ndarray:
    width = np.dtype(dtype).itemsize
    b = np.frombuffer(buf, dtype=np.uint8).reshape(rows, width, n).transpose(0, 2, 1)
    return np.cumsum(np.ascontiguousarray(b).view(dtype).reshape(rows, n), axis=1, dtype=dtype)


def encode(t: np.ndarray, arrays: dict[str, np.ndarray]) -> bytes:
    """Pack ``t`` (n,) and the (n, 3) arrays named in :data:`FIELDS` (version 2)."""
    t = np.ascontiguousarray(t, dtype="<f8")
    n = t.size
    body = np.concatenate([np.asarray(arrays[f], dtype="<f4").reshape(n, 3) for f in FIELDS], axis=1)
    raw = _planes(t.view("<u8")[None, :]) + _planes(np.ascontiguousarray(body.T).view("<u4"))
    return _HEADER.pack(_V2, n) + zstandard.ZstdCompressor(level=_ZSTD_LEVEL).compress(raw)


def decode(blob: bytes) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Inverse of :func:`encode`, for every version: ``t`` (n,) and the fields as float64 (n, 3)."""
    if blob[:4] == _V2:
        _, n = _HEADER.unpack_from(blob)
        raw = zstandard.ZstdDecompressor().decompress(blob[_HEADER.size :], max_output_size=n * 80)
        t = _unplanes(raw[: 8 * n], 1, n, "<u8").view("<f8")[0]
        body = _unplanes(raw[8 * n :], 18, n, "<u4").view("<f4").T.astype(float)
    else:
        raw = zlib.decompress(blob)
        magic, n = _HEADER.unpack_from(raw)
        if magic != _V1:
            raise ValueError("not a sample block")
        off = _HEADER.size
        t = np.frombuffer(raw, dtype="<f8", count=n, offset=off).astype(float)
        body = np.frombuffer(raw, dtype="<f4", count=n * 18, offset=off + 8 * n).reshape(n, 18).astype(float)
    return t.astype(float), {f: body[:, 3 * k : 3 * k + 3] for k, f in enumerate(FIELDS)}


def version(blob: bytes) -> int:
    """The format version of a stored block."""
    return 2 if blob[:4] == _V2 else 1


def concat(blocks) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Join decoded blocks in order."""
    ts, parts = [], {f: [] for f in FIELDS}
    for t, arrs in blocks:
        ts.append(t)
        for f in FIELDS:
            parts[f].append(arrs[f])
    if not ts:
        return np.zeros(0), {f: np.zeros((0, 3)) for f in FIELDS}
    return np.concatenate(ts), {f: np.concatenate(parts[f]) for f in FIELDS}


def json_values(a: np.ndarray, digits: int = 7) -> list:
    """Array -> nested lists with ``None`` for non-finite values."""
    a = np.asarray(a, dtype=float)
    if np.isfinite(a).all():
        return np.round(a, digits).tolist()
    out = np.round(a, digits).astype(object)
    out[~np.isfinite(a)] = None
    return out.tolist()


def to_json(t: np.ndarray, arrays: dict[str, np.ndarray]) -> dict:
    """Column arrays for the dashboard's JSON: SI channels (n, 3) plus clinical angles in degrees.

    Non-finite values are ``null`` here (plots skip them); the exports keep them (see ``app.export``).
    """
    from core.clinical import joint_to_clinical_deg

    out: dict = {"t": json_values(t, 6)}
    for f in FIELDS:
        out[f] = json_values(arrays[f])
    with np.errstate(invalid="ignore"):
        out["clinical_deg"] = json_values(joint_to_clinical_deg(arrays["q"]), 4) if t.size else []
        out["clinical_ref_deg"] = json_values(joint_to_clinical_deg(arrays["q_ref"]), 4) if t.size else []
    return out
