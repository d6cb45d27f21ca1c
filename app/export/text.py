"""CSV and JSON rows of a session, formatted by a compiled kernel while a thread reads the next batches.

``python -m bench.exports`` measures it, end to end over HTTP and in one
process by stage (docs/export.md, "Measured"). Numbers are written so that
they read back to the stored value bit for bit: ``t`` (float64) as its
shortest round-trip decimal (pyarrow's formatter), the float32 channels and
clinical angles as C's ``printf("%.9g")`` writes them (9 significant digits,
always enough for a float32; ties to even, see :func:`_scaled`).
Non-finite values are kept, not blanked:

* CSV: ``nan``, ``inf``, ``-inf`` (read as floats by pandas, numpy, Python ``float``);
* JSON: the strings ``"NaN"``, ``"Infinity"``, ``"-Infinity"`` in the row arrays
  (JSON has no number for them).
"""

from __future__ import annotations

import json
import math
import queue
import threading
from typing import Any, Iterator, TypeVar

import numba
import numpy as np

from app.export import table
from app.export.record import SessionRecord

T = TypeVar("T")

_POW10 = np.array([float(f"1e{k}") for k in range(-60, 61)])
_PAIRS = np.frombuffer("".join(f"{k:02d}" for k in range(100)).encode(), dtype=np.uint8).copy()


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _put(out: np.ndarray, pos: int, src: np.ndarray) -> int:
    for k in range(src.size):
        out[pos + k] = src[k]
    return pos + src.size


_SPLIT = 134217729.0  # 2**27 + 1: Veltkamp's split of a float64 into two halves of 26 bits


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _split(a: float) -> tuple[float, float]:
    c = _SPLIT * a
    hi = c - (c - a)
    return hi, a - hi


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _beyond(v: float, p: int, y: float, pow10: np.ndarray) -> float:
    """A number with the sign of ``v * 10**p - y`` (0 when equal), for ``y`` the float64 nearest to it and
    ``|p| <= 22`` (``10**|p|`` is exact in float64); Dekker's exact products, so no rounding decides it."""
    if p >= 0:
        hi, lo = _split(pow10[60 + p])  # v (a float32: 24 bits) times 26 or 27 bits: both products exact
        return (v * hi - y) + v * lo  # v * hi - y exact (Sterbenz): the sign survives the last rounding
    d = pow10[60 - p]  # y = v / d rounded: the sign of v - y * d, with y * d = h + t exactly
    h = y * d
    yh, yl = _split(y)
    dh, dl = _split(d)
    t = ((yh * dh - h) + yh * dl + yl * dh) + yl * dl
    return (v - h) - t


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _scaled(v: float, p: int, pow10: np.ndarray) -> int:
    """``v * 10**p`` rounded to an integer as C's printf rounds it: to nearest, ties to even.

    For ``|p| <= 22`` the scaling is one correctly rounded float64 operation (``10**|p|`` is exact), which moves
    a value across no half-integer; only a result exactly on a half is looked at again (:func:`_beyond`): an
    exact tie goes to the even neighbour. Beyond (values below 1e-14 or above 1e31) ``10**p`` is rounded
    itself; no float32 there lies on a tie of nine digits, and the two roundings err by less than 1e-6 of a
    unit, so a last digit may differ from C's only for a value within that of a tie.
    """
    if 0 <= p <= 22:
        y = v * pow10[60 + p]
    elif -22 <= p < 0:
        y = v / pow10[60 - p]
    else:
        y = v * pow10[60 + p]
    k = int(y + 0.5)  # exact: y < 2**31, a half is a bit y has
    if k - y != 0.5:
        return k
    r = _beyond(v, p, y, pow10) if -22 <= p <= 22 else 0.0
    if r > 0:
        return k
    if r < 0:
        return k - 1
    return k - (k & 1)


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _g9(v: float, out: np.ndarray, pos: int, pow10: np.ndarray, digits: np.ndarray) -> int:
    """Write finite ``v`` (a float32's value) as C's ``printf("%.9g")`` does; returns the new position."""
    if v == 0.0:
        if math.copysign(1.0, v) < 0:
            out[pos] = 45
            pos += 1
        out[pos] = 48
        return pos + 1
    if v < 0:
        out[pos] = 45
        pos += 1
        v = -v
    e = int(math.floor((math.frexp(v)[1] - 1) * 0.30102999566398120))  # floor(log10(v)), or one less
    if v >= pow10[61 + e]:
        e += 1
    m = _scaled(v, 8 - e, pow10)
    if m >= 1_000_000_000:
        e += 1
        m = _scaled(v, 8 - e, pow10)
    elif m < 100_000_000:
        e -= 1
        m = _scaled(v, 8 - e, pow10)
    if m >= 1_000_000_000:  # rounding carried into a tenth digit
        m //= 10
        e += 1
    for k in range(7, -1, -2):  # two digits at a time
        r = m % 100
        m //= 100
        digits[k] = _PAIRS[2 * r]
        digits[k + 1] = _PAIRS[2 * r + 1]
    digits[0] = 48 + m
    nd = 9
    while nd > 1 and digits[nd - 1] == 48:
        nd -= 1
    if -4 <= e < 9:
        if e >= 0:
            for k in range(e + 1):
                out[pos] = digits[k] if k < nd else 48
                pos += 1
            if nd > e + 1:
                out[pos] = 46
                pos += 1
                for k in range(e + 1, nd):
                    out[pos] = digits[k]
                    pos += 1
        else:
            out[pos] = 48
            out[pos + 1] = 46
            pos += 2
            for k in range(-e - 1):
                out[pos] = 48
                pos += 1
            for k in range(nd):
                out[pos] = digits[k]
                pos += 1
        return pos
    out[pos] = digits[0]
    pos += 1
    if nd > 1:
        out[pos] = 46
        pos += 1
        for k in range(1, nd):
            out[pos] = digits[k]
            pos += 1
    out[pos] = 101
    out[pos + 1] = 45 if e < 0 else 43
    pos += 2
    a = -e if e < 0 else e
    if a >= 100:
        out[pos] = 48 + a // 100
        pos += 1
    out[pos] = 48 + (a // 10) % 10
    out[pos + 1] = 48 + a % 10
    return pos + 2


# allocates nothing: no reference counting in the loop
@numba.njit(cache=True, nogil=True, _nrt=False, error_model="numpy")
def _rows(
    t: np.ndarray,
    t_chars: np.ndarray,
    t_offsets: np.ndarray,
    vals: np.ndarray,
    prefix: np.ndarray,
    sep: np.ndarray,
    suffix: np.ndarray,
    nan_tok: np.ndarray,
    pinf_tok: np.ndarray,
    ninf_tok: np.ndarray,
    out: np.ndarray,
    pow10: np.ndarray,
    digits: np.ndarray,
    lead: bool,
) -> int:
    pos = 0
    for i in range(vals.shape[0]):
        pos = _put(out, pos, prefix)
        if not lead:
            pass
        elif math.isfinite(t[i]):
            for k in range(t_offsets[i], t_offsets[i + 1]):
                out[pos] = t_chars[k]
                pos += 1
        else:
            pos = _put(out, pos, nan_tok if math.isnan(t[i]) else pinf_tok if t[i] > 0 else ninf_tok)
        for j in range(vals.shape[1]):
            if lead or j > 0:
                pos = _put(out, pos, sep)
            v = float(vals[i, j])
            if math.isnan(v):
                pos = _put(out, pos, nan_tok)
            elif math.isinf(v):
                pos = _put(out, pos, pinf_tok if v > 0 else ninf_tok)
            else:
                pos = _g9(v, out, pos, pow10, digits)
        pos = _put(out, pos, suffix)
    return pos


#: Rows formatted per call (amortises the per-call costs; ~5 MB of text).
BATCH = 16384


def _b(s: str) -> np.ndarray:
    return np.frombuffer(s.encode(), dtype=np.uint8)


CSV_STYLE = (_b(""), _b(","), _b("\n"), _b("nan"), _b("inf"), _b("-inf"))
JSON_STYLE = (_b(",["), _b(","), _b("]"), _b('"NaN"'), _b('"Infinity"'), _b('"-Infinity"'))
_PLOT_STYLE = (_b(",["), _b(","), _b("]"), _b("null"), _b("null"), _b("null"))


def format_rows(t: np.ndarray, vals: np.ndarray, style: tuple[np.ndarray, ...] = CSV_STYLE) -> bytes:
    """Rows ``t, vals[i, 0], ...`` as bytes in ``style`` (:data:`CSV_STYLE` lines, or :data:`JSON_STYLE`
    arrays each preceded by a comma)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    t = np.ascontiguousarray(t, dtype=float)
    vals = np.ascontiguousarray(vals, dtype=np.float32)
    strings = pc.cast(pa.array(np.where(np.isfinite(t), t, 0.0)), pa.string())
    _, offsets, chars = strings.buffers()
    offsets = np.frombuffer(offsets, dtype=np.int32, count=len(t) + 1)
    chars = np.frombuffer(chars, dtype=np.uint8) if chars is not None else np.zeros(0, np.uint8)
    width = sum(len(s) for s in style[:3]) + 12 + int(np.diff(offsets).max(initial=0)) + vals.shape[1] * (16 + 11)
    out = np.empty(t.size * width, dtype=np.uint8)
    n = _rows(t, chars, offsets, vals, *style, out, _POW10, np.empty(9, dtype=np.uint8), True)
    return out[:n].tobytes()


def json_matrix(vals: np.ndarray) -> bytes:
    """A JSON array of rows (``[[a, b, c], ...]``; or of numbers for a 1-D array) with 9 significant digits and
    ``null`` for non-finite values (what the dashboard's plots take)."""
    flat = np.ndim(vals) == 1
    vals = np.ascontiguousarray(np.reshape(vals, (-1, 1)) if flat else vals, dtype=np.float32)
    style = (_b(","), _b(","), _b(""), *_PLOT_STYLE[3:]) if flat else _PLOT_STYLE
    out = np.empty(vals.shape[0] * (4 + vals.shape[1] * 16) + 2, dtype=np.uint8)
    n = _rows(
        np.zeros(0),
        np.zeros(0, np.uint8),
        np.zeros(1, np.int32),
        vals,
        *style,
        out,
        _POW10,
        np.empty(9, dtype=np.uint8),
        False,
    )
    return b"[" + out[1:n].tobytes() + b"]"


def csv_header() -> str:
    """The CSV header line."""
    return ",".join(table.COLUMNS) + "\n"


def _tables(record: SessionRecord, decimate: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """``(t, table.values)`` of each batch of the session's samples, read :data:`AHEAD` batches ahead of the
    formatter by a thread of their own (:func:`prefetch`)."""
    return prefetch(((b.t, table.values(b)) for b in record.batches(BATCH, decimate)), AHEAD)


#: Batches read ahead of the formatter: the reading (queries, zstd, numpy) holds the GIL for part of its time,
#: the compiled formatter for none, so on two cores the two overlap.
AHEAD = 2


def prefetch(items: Iterator[T], depth: int) -> Iterator[T]:
    """``items``, produced by a daemon thread at most ``depth`` ahead of the consumer (so memory stays flat).

    An exception of ``items`` is raised by the consumer at the point it happened; a consumer that stops early
    (a client that went away) stops the thread, which closes ``items`` (and so its database session).
    """
    box: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def offer(kind: str, value: Any) -> bool:
        while not stop.is_set():
            try:
                box.put((kind, value), timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not offer("item", item):
                    return
            offer("end", None)
        except BaseException as exc:  # handed to the consumer, raised there
            offer("error", exc)
        finally:
            close = getattr(items, "close", None)
            if close is not None:
                close()

    worker = threading.Thread(target=produce, name="export-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            kind, value = box.get()
            if kind == "end":
                return
            if kind == "error":
                raise value
            yield value
    finally:
        stop.set()


def csv_stream(record: SessionRecord, decimate: int = 1) -> Iterator[bytes]:
    """The whole session as CSV: a header line, then one line per kept sample."""
    yield csv_header().encode()
    for t, vals in _tables(record, decimate):
        yield format_rows(t, vals)


def json_stream(record: SessionRecord, decimate: int = 1) -> Iterator[bytes]:
    """The whole session log as one JSON object: session, patient, prescription, summary, events, metadata and
    ``samples`` (``columns``, ``units`` and ``rows``, one array per sample).

    The head is serialised before the first byte is sent, so a problem with it is an error, not a broken file.
    """
    head: dict[str, Any] = {
        "session": record.session,
        "patient": record.patient,
        "prescription": record.prescription,
        "summary": record.summary,
        "events": record.events,
        "metadata": record.metadata(),
    }
    text = json.dumps(head, allow_nan=False, default=str)
    opening = (
        text[:-1]
        + ', "samples": {"decimate": '
        + str(decimate)
        + ', "columns": '
        + json.dumps(table.COLUMNS)
        + ', "units": '
        + json.dumps([table.unit(c) for c in table.COLUMNS])
        + ', "rows": ['
    ).encode()

    def rows() -> Iterator[bytes]:
        yield opening
        first = True
        for t, vals in _tables(record, decimate):
            body = format_rows(t, vals, JSON_STYLE)
            if first and body:
                body, first = body[1:], False
            yield body
        yield b"]}}"

    return rows()
