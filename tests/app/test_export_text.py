"""The CSV / JSON formatter itself (app.export.text.format_rows): every float32 reads back bit for bit, non-finite
values are kept, and the digits are C's ``printf("%.9g")`` (glibc's, through ctypes), exact ties included."""

from __future__ import annotations

import ctypes
import ctypes.util
import json
from fractions import Fraction

import numpy as np
import pytest

from app.export import text

_LIBC = ctypes.CDLL(ctypes.util.find_library("c"))


def c_g9(v: float) -> str:
    """C's ``%.9g`` of ``v``."""
    buf = ctypes.create_string_buffer(64)
    _LIBC.snprintf(buf, 64, b"%.9g", ctypes.c_double(v))
    return buf.value.decode()


def formatted(vals: np.ndarray, style: tuple[np.ndarray, ...] = text.CSV_STYLE) -> list[str]:
    """The formatter's text of one float32 column (t = 0 in front), one string per value."""
    body = text.format_rows(np.zeros(vals.size), vals.reshape(-1, 1).astype(np.float32), style).decode()
    if style is text.CSV_STYLE:
        return [line.split(",")[1] for line in body.splitlines()]
    assert json.loads("[" + body[1:] + "]")  # valid JSON (the strings of non-finite values included)
    return [row.split(",")[1] for row in body[2:-1].split("],[")]


def special_float32() -> np.ndarray:
    """Zeros, subnormals, the extremes, the neighbours of every power of ten and the numbers with 9 digits."""
    f = np.float32
    vals = [
        0.0,
        -0.0,
        1e-45,
        -1e-45,
        1.1754942e-38,
        1.17549435e-38,
        3.4028235e38,
        -3.4028235e38,
        1.0,
        -1.0,
        0.1,
        123456789.0,
        999999999.0,
        1e9,
        16777217.0,
    ]
    for k in range(-45, 39):
        p = f(10.0**k) if 10.0**k < 3.4e38 else f(3.4028235e38)
        vals += [np.nextafter(p, f(0)), p, np.nextafter(p, f(np.inf))]
    return np.array(vals, dtype=np.float32)


def exact_ties() -> np.ndarray:
    """float32 values whose exact decimal has ten significant digits ending in 5: a tie at nine digits
    (524288.0625 and every odd sixteenth up to 1e6, 2**-14 = 6.103515625e-05, ...)."""
    out = [np.float32(524288 + (2 * k + 1) / 16) for k in range(0, 200_000, 997)]
    for e in range(-40, 40):
        for m in range(1, 400, 2):
            v = np.float32(m * 2.0**e)
            x = Fraction(float(v))
            while x.denominator != 1:  # the exact decimal's significant digits
                x *= 10
            s = str(x.numerator).rstrip("0")
            if len(s) == 10 and s.endswith("5"):
                out.append(v)
    return np.array(out, dtype=np.float32)


def random_float32(n: int, seed: int = 14) -> np.ndarray:
    """Finite float32 values of uniformly random bit patterns (every exponent equally often)."""
    v = np.random.default_rng(seed).integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32).view(np.float32)
    return v[np.isfinite(v)]


@pytest.mark.parametrize("style", [text.CSV_STYLE, text.JSON_STYLE], ids=["csv", "json"])
def test_every_float32_reads_back_bit_for_bit(style) -> None:
    vals = np.concatenate([special_float32(), exact_ties(), random_float32(300_000)])
    back = np.array([float(s.strip('"')) for s in formatted(vals, style)], dtype=np.float32)
    assert back.view(np.uint32).tolist() == vals.view(np.uint32).tolist()  # -0.0 and subnormals included


def test_non_finite_values_are_kept() -> None:
    vals = np.array([np.nan, np.inf, -np.inf, 1.5], dtype=np.float32)
    assert formatted(vals) == ["nan", "inf", "-inf", "1.5"]
    assert formatted(vals, text.JSON_STYLE) == ['"NaN"', '"Infinity"', '"-Infinity"', "1.5"]
    t = np.array([np.nan, np.inf, -np.inf, 0.25])
    lines = text.format_rows(t, vals.reshape(-1, 1)).decode().splitlines()
    assert [line.split(",")[0] for line in lines] == ["nan", "inf", "-inf", "0.25"]


def test_the_digits_are_c_printf_9g_ties_to_even() -> None:
    ties = exact_ties()
    assert ties.size > 200 and np.float32(524288.0625) in ties and np.float32(2.0**-14) in ties
    got = formatted(ties)
    assert got[0] == c_g9(524288.0625) == "524288.062"  # half-way: to the even digit, as C rounds
    assert [g for g, v in zip(got, ties) if g != c_g9(float(v))] == []
    # everywhere the scaling is exact (1e-14 <= |v| < 1e31), and the special values
    vals = random_float32(200_000, seed=15)
    vals = np.concatenate([special_float32(), vals[(np.abs(vals) >= 1e-14) & (np.abs(vals) < 1e31)]])
    assert [(g, float(v)) for g, v in zip(formatted(vals), vals) if g != c_g9(float(v))] == []


def test_the_read_ahead_thread_hands_over_errors_and_stops_with_its_consumer() -> None:
    import threading

    closed = threading.Event()

    def items():
        try:
            yield from range(1000)
        finally:
            closed.set()

    it = text.prefetch(items(), 2)
    assert [next(it) for _ in range(3)] == [0, 1, 2]
    it.close()  # a client that went away
    assert closed.wait(5)

    def failing():
        yield 1
        raise OSError("disk I/O error")

    it = text.prefetch(failing(), 2)
    assert next(it) == 1
    with pytest.raises(OSError, match="disk I/O"):
        next(it)
