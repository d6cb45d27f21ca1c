"""Branch-free ``exp``, ``sin``/``cos`` and ``tanh`` that LLVM can vectorise across lanes.

numba lowers ``math.exp``, ``math.sin``, ... to calls into the C library, and a
loop with a call in it is not vectorised (numba's SVML path needs an
SVML-patched llvmlite and Intel's runtime, which the PyPI builds here do not
have). These are written in arithmetic, integer conversion and selects only, so
a lane loop that inlines them compiles to AVX-512 / AVX2 instructions.

Accuracy (``tests/core/test_vecmath.py`` measures it against ``math`` on
millions of points): within 2 ulp of ``math.exp`` / ``math.sin`` /
``math.cos`` / ``math.tanh`` on the ranges the simulator uses, so results
computed with them differ from the C library's in the last bits only. That is
the whole difference between the SIMD batch (:mod:`core.lanes`) and the
bit-exact scalar path.

* ``exp``: x = k ln 2 + r, |r| <= ln 2 / 2, ln 2 split in two parts (Cody-Waite),
  e^r by its Taylor series to r^13 (the next term is below 2e-17), times 2^k
  built in the exponent bits. Returns 0 below x = -708 (where e^x < 2.2e-308,
  the smallest normal number; the C library returns the subnormal) and inf above
  709.78.
* ``sincos``: x = k pi/2 + r, |r| <= pi/4, pi/2 in three parts (Cody-Waite: exact
  reduction for |x| < 1e5 rad), the Taylor series of sin to r^17 and cos to
  r^18, and the quadrant k mod 4 by selects.
* ``tanh``: the rational approximation of Cephes (Moshier) for |x| < 0.625, else
  1 - 2 / (e^(2|x|) + 1) with the sign of x.
"""

from __future__ import annotations

import math

from numba import njit, types
from numba.extending import intrinsic

FM = {"contract"}


@intrinsic
def _bitcast_float(typingctx, bits):
    """The float64 whose bit pattern is the int64 ``bits``."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.float64))

    return sig, codegen


_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # ln 2, upper 32 bits (k * _LN2_HI is exact)
_LN2_LO = 1.90821492927058770002e-10
_EXP_C = tuple(1.0 / math.factorial(n) for n in range(14))


@njit(cache=True, inline="always", error_model="numpy", fastmath=FM)
def exp(x):
    """e^x (see the module docstring)."""
    xc = min(max(x, -708.0), 709.7)
    k = math.floor(xc * _LOG2E + 0.5)
    r = (xc - k * _LN2_HI) - k * _LN2_LO
    c = _EXP_C
    p = c[13]
    p = p * r + c[12]
    p = p * r + c[11]
    p = p * r + c[10]
    p = p * r + c[9]
    p = p * r + c[8]
    p = p * r + c[7]
    p = p * r + c[6]
    p = p * r + c[5]
    p = p * r + c[4]
    p = p * r + c[3]
    p = p * r + c[2]
    p = p * r + 1.0
    p = p * r + 1.0
    # 2^k as 2^(k - 1) * 2: k reaches 1024 near the top of the range, past the largest exponent.
    y = (p * _bitcast_float((int(k) + 1022) << 52)) * 2.0
    if x < -708.0:
        y = 0.0
    if x > 709.7:
        y = math.inf
    if x != x:
        y = x
    return y


_PIO2_1 = 1.57079632673412561417e00  # pi/2 in three parts (fdlibm), the first two exact in k * part
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624879595063154e-21
_TWO_OVER_PI = 0.6366197723675814
_SIN_C = tuple((-1.0) ** n / math.factorial(2 * n + 1) for n in range(9))  # r, r^3 .. r^17
_COS_C = tuple((-1.0) ** n / math.factorial(2 * n) for n in range(10))  # 1, r^2 .. r^18


@njit(cache=True, inline="always", error_model="numpy", fastmath=FM)
def sincos(x):
    """(sin x, cos x) (see the module docstring)."""
    k = math.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    z = r * r
    s = _SIN_C
    ps = s[8]
    ps = ps * z + s[7]
    ps = ps * z + s[6]
    ps = ps * z + s[5]
    ps = ps * z + s[4]
    ps = ps * z + s[3]
    ps = ps * z + s[2]
    ps = ps * z + s[1]
    sn = r + r * z * ps
    c = _COS_C
    pc = c[9]
    pc = pc * z + c[8]
    pc = pc * z + c[7]
    pc = pc * z + c[6]
    pc = pc * z + c[5]
    pc = pc * z + c[4]
    pc = pc * z + c[3]
    pc = pc * z + c[2]
    cs = 1.0 - 0.5 * z + z * z * pc
    # Quadrant k mod 4: odd quadrants swap sin and cos; sin changes sign in quadrants 2, 3 and cos in 1, 2.
    q = int(k)
    odd = (q & 1) == 1
    so = cs if odd else sn
    co = sn if odd else cs
    so = -so if (q & 2) == 2 else so
    co = -co if ((q + 1) & 2) == 2 else co
    return so, co


# Cephes tanh.c (S. L. Moshier): tanh x = x + x^3 P(x^2) / Q(x^2) for |x| < 0.625.
_TANH_P = (-9.64399179425052238628e-1, -9.92877231001918586564e1, -1.61468768441708447952e3)
_TANH_Q = (1.12811678491632931402e2, 2.23548839060100448583e3, 4.84406305325125486048e3)


@njit(cache=True, inline="always", error_model="numpy", fastmath=FM)
def tanh(x):
    """tanh x (see the module docstring)."""
    a = abs(x)
    z = x * x
    P, Q = _TANH_P, _TANH_Q
    small = x + x * z * (((P[0] * z + P[1]) * z + P[2]) / (((z + Q[0]) * z + Q[1]) * z + Q[2]))
    big = 1.0 - 2.0 / (exp(2.0 * a) + 1.0)
    if x < 0.0:
        big = -big
    return small if a < 0.625 else big
