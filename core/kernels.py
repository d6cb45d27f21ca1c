"""Compiled numerical kernels: dynamics, friction, controllers and the RK4 loop.

Everything here is a free function over flat ``float64`` vectors (the
Pinocchio model/data split: parameters are packed once by :mod:`core.params`
and :mod:`core.control`, the kernels only compute). The Python classes in
:mod:`core.dynamics`, :mod:`core.control` and :mod:`core.simulate` are thin
wrappers; the single-run loop and the batch loop call the same
:func:`integrate`, so a batch equals a loop of single runs bit for bit.

The hot path (everything :func:`_loop` inlines) takes and returns scalars and
tuples: the dynamics in closed form (:func:`mass_terms`, :func:`velocity_terms`,
:func:`gravity_terms`, :func:`solve_sym3`), the laws and the plant. The
array-writing forms (:func:`body_terms`, :func:`mass_matrix`,
:func:`control_law`, :func:`plant_derivative`, ...) wrap the same functions for
Python callers and the tests.

Packed body vector ``p`` (:meth:`core.params.LegParams.pack`)::

    p[0:3] m   p[3:6] L   p[6:9] a   p[9:12] I (centroidal)   p[12] g   p[13:16] rotor

State vector ``x``: ``q[0:3] qd[3:6] current[6:9] theta[9:9 + n_theta] z[-3:]``
(theta = the adaptive controller's parameters, when it has any; z = the LuGre
friction's bristle deflections, when the plant models stiction).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from core import kernel_cache, vecmath

CGPD_KIND = 0
IDPD_KIND = 1
FUZZY_KIND = 2

#: Offsets in the packed controller vector (see :mod:`core.control`).
C_KP = 0
C_KD = 9
C_BODY = 18
C_FUZZY = 34
#: Gaussian sets on each input of the fuzzy rule base (:mod:`core.control.fuzzy`): the compiled law is
#: written for five (:func:`memberships`), so its rule loops have a fixed length.
FUZZY_SETS = 5
#: Fuzzy block layout, relative to C_FUZZY.
#: F_DQ / F_DV spacing / width^2 of the Gaussians (the centres are equally spaced), F_KQ / F_KV
#: exp(-(spacing / width)^2 / 2) (see :func:`memberships`), F_CENTRES the centres (FUZZY_SETS on q, then on qd).
(
    F_LAMBDA,
    F_KD,
    F_W,
    F_PHI,
    F_GAMMA,
    F_SIGMA,
    F_THMAX,
    F_FF,
    F_COUPLED,
    F_ASCALE,
    F_DQ,
    F_DV,
    F_KQ,
    F_KV,
    F_CENTRES,
) = (0, 3, 6, 9, 12, 15, 18, 21, 22, 23, 24, 25, 26, 27, 28)

#: Offsets in the packed plant vector (see :mod:`core.plant`).
P_BODY = 0
P_HAS_FRICTION = 16
P_FRICTION = 17  # Fs Fc b vs eps (15)
P_HAS_MOTOR = 32
P_MOTOR = 33  # Km Ke Lm Rm Kg vmax imax kc (24)
P_SPASTIC = 57  # gain (3), threshold velocity (3)
P_ENC_RES = 63  # encoder resolution [rad] (3), 0 = ideal
P_VEL_TAU = 66  # velocity-estimate filter time constant [s]
P_LUGRE = 67  # LuGre bristle stiffness sigma0 (3), bristle damping sigma1 (3)
PLANT_SIZE = 73

#: Let LLVM fuse a * b + c into one fused multiply-add (a single rounding, so
#: never less accurate); no other fast-math licence is taken.
FMA = {"contract": True}


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _exp(vec, x):
    """e^x: the C library's (``vec is None``, the bit-exact scalar path) or :func:`core.vecmath.exp`,
    which a lane loop vectorises (any array as ``vec``; numba compiles the other branch away)."""
    if vec is None:
        return math.exp(x)
    return vecmath.exp(x)


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _tanh(vec, x):
    """tanh x, the C library's or :func:`core.vecmath.tanh` (see :func:`_exp`)."""
    if vec is None:
        return math.tanh(x)
    return vecmath.tanh(x)


@njit(cache=True, inline="always", error_model="numpy")
def rk4_stage(j, dt):
    """Stage ``j`` of the classic RK4 step: ``(a_j, w_j, dh)``. The stage evaluates the derivative at
    s + a_j k_(j-1) and t + c_j dt (``dh`` half-steps after the step's start) and enters the step with
    weight w_j / 6: a = c = (0, 1/2, 1/2, 1), w = (1, 2, 2, 1)."""
    a_j = 0.0 if j == 0 else (dt if j == 3 else 0.5 * dt)
    w_j = 1.0 if (j == 0 or j == 3) else 2.0
    return a_j, w_j, (j + 1) // 2


@njit(cache=True, inline="always", error_model="numpy")
def grid_strides(dist, noise):
    """Row steps into the disturbance and encoder-noise grids: 0 for the one-row "none" grid."""
    return (1 if dist.shape[0] > 1 else 0), (1 if noise.shape[0] > 1 else 0)


@njit(cache=True, inline="always", error_model="numpy")
def ref_row(ref, h):
    """Row ``h`` of the reference grid as a 9-tuple (q_d, qd_d, qdd_d): the laws take values, not the grid."""
    return (ref[h, 0], ref[h, 1], ref[h, 2], ref[h, 3], ref[h, 4], ref[h, 5], ref[h, 6], ref[h, 7], ref[h, 8])


@njit(cache=True, inline="always", error_model="numpy")
def ext_row(dist, hd):
    """Row ``hd`` of the external-torque (or encoder-noise) grid as a 3-tuple."""
    return dist[hd, 0], dist[hd, 1], dist[hd, 2]


# The hot path works on scalars and tuples (values in registers): no temporary
# arrays, no array views and no calls that are not inlined, so the compiled
# loop does no reference counting per step. Arrays appear only as read-only
# parameter vectors and as the loop's inputs and outputs.

# --------------------------------------------------------------------- rigid body, Eq. (1)


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def body_constants(p, o):
    """Constants of the closed-form M, V and G, from the body parameters at ``p[o:o + 16]``.

    Returns (A, B, Cc, D, E, F, J1, J2, J3, K1, K2, K3) with
    A = I1 + m1 a1² + (m2 + m3) L1²,  B = I2 + m2 a2² + m3 L2²,  Cc = I3 + m3 a3²,
    D = (m2 a2 + m3 L2) L1,  E = m3 a3 L1,  F = m3 a3 L2,  J_i the rotor inertia
    on joint i, and K1 = g (m1 a1 + (m2 + m3) L1), K2 = g (m2 a2 + m3 L2), K3 = g m3 a3;
    so that M33 = Cc + J3, M23 = Cc + F cos θ3, M11 = A + B + Cc + 2(D c2 + E c23 + F c3) + J1,
    G3 = K3 cos(θ1 + θ2 + θ3). Computed once per run, not per derivative.
    """
    m1, m2, m3 = p[o], p[o + 1], p[o + 2]
    L1, L2 = p[o + 3], p[o + 4]
    a1, a2, a3 = p[o + 6], p[o + 7], p[o + 8]
    g = p[o + 12]
    A = p[o + 9] + m1 * a1 * a1 + (m2 + m3) * L1 * L1
    B = p[o + 10] + m2 * a2 * a2 + m3 * L2 * L2
    Cc = p[o + 11] + m3 * a3 * a3
    return (
        A,
        B,
        Cc,
        (m2 * a2 + m3 * L2) * L1,
        m3 * a3 * L1,
        m3 * a3 * L2,
        p[o + 13],
        p[o + 14],
        p[o + 15],
        g * (m1 * a1 + (m2 + m3) * L1),
        g * (m2 * a2 + m3 * L2),
        g * m3 * a3,
    )


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def trig(q1, q2, q3):
    """(cos q1, sin q1, cos q2, sin q2, cos q3, sin q3)."""
    return math.cos(q1), math.sin(q1), math.cos(q2), math.sin(q2), math.cos(q3), math.sin(q3)


_INV6, _INV12, _INV20, _INV30, _INV42 = (1 / 6, 1 / 12, 1 / 20, 1 / 30, 1 / 42)


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def sincos_near(c0, s0, d):
    """cos and sin of (a + d) from c0 = cos a, s0 = sin a.

    For |d| <= 0.02 rad the increments use their Taylor series, truncated
    where the next term is below half an ulp (to d^4 / d^5 for |d| <= 0.005,
    to d^6 / d^7 up to 0.02), and the angle-addition formulas, so the result
    equals cos/sin to rounding; larger d falls back to ``math``. RK4's stage
    states differ from the step's start by q̇·dt/2 ≈ 1e-4 rad, so the loop
    needs the transcendental functions once per step instead of once per stage.
    """
    a = abs(d)
    d2 = d * d
    if a <= 0.005:
        # Dropped terms: d^6/720 < 2.2e-17 and d^7/5040 < 1.2e-17 |d| (below half an ulp).
        cd = 1.0 - 0.5 * d2 * (1.0 - d2 * _INV12)
        sd = d * (1.0 - d2 * _INV6 * (1.0 - d2 * _INV20))
    elif a <= 0.02:
        # Dropped terms: d^8/40320 < 6.4e-19 and d^9/362880 < 7.1e-20 |d|.
        cd = 1.0 - 0.5 * d2 * (1.0 - d2 * _INV12 * (1.0 - d2 * _INV30))
        sd = d * (1.0 - d2 * _INV6 * (1.0 - d2 * _INV20 * (1.0 - d2 * _INV42)))
    else:
        cd = math.cos(d)
        sd = math.sin(d)
    return c0 * cd - s0 * sd, s0 * cd + c0 * sd


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def trig_near(tb, d1, d2, d3):
    """:func:`trig` of (q + d) from ``tb = trig(q)`` (see :func:`sincos_near`)."""
    c1, s1 = sincos_near(tb[0], tb[1], d1)
    c2, s2 = sincos_near(tb[2], tb[3], d2)
    c3, s3 = sincos_near(tb[4], tb[5], d3)
    return c1, s1, c2, s2, c3, s3


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def mass_terms(k, tr):
    """The six distinct entries (M11, M12, M13, M22, M23, M33) of M(q), Eq. (1), from
    :func:`body_constants` ``k`` and :func:`trig` ``tr``."""
    A, B, Cc, D, E, F = k[0], k[1], k[2], k[3], k[4], k[5]
    c2, s2, c3, s3 = tr[2], tr[3], tr[4], tr[5]
    c23 = c2 * c3 - s2 * s3
    return (
        A + B + Cc + 2.0 * (D * c2 + E * c23 + F * c3) + k[6],
        B + Cc + D * c2 + E * c23 + 2.0 * F * c3,
        Cc + E * c23 + F * c3,
        B + Cc + 2.0 * F * c3 + k[7],
        Cc + F * c3,
        Cc + k[8],
    )


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def velocity_terms(k, tr, w1, w2, w3):
    """V(q, qd) = C(q, qd) qd of Eq. (1) in closed form:
    V_i = sum_jk (dM_ij/dq_k - dM_jk/dq_i / 2) qd_j qd_k (Eq. 6)."""
    D, E, F = k[3], k[4], k[5]
    c2, s2, c3, s3 = tr[2], tr[3], tr[4], tr[5]
    s23 = s2 * c3 + c2 * s3
    w12 = w1 + w2
    return (
        -(
            D * s2 * w2 * (2.0 * w1 + w2)
            + E * s23 * (2.0 * w1 * w2 + 2.0 * w1 * w3 + w2 * w2 + 2.0 * w2 * w3 + w3 * w3)
            + F * s3 * w3 * (2.0 * w1 + 2.0 * w2 + w3)
        ),
        (D * s2 + E * s23) * w1 * w1 - F * s3 * w3 * (2.0 * w1 + 2.0 * w2 + w3),
        E * s23 * w1 * w1 + F * s3 * w12 * w12,
    )


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def gravity_terms(k, tr):
    """G(q) of Eq. (1); gravity along -y, θ1 from +x (relative angles)."""
    c1, s1, c2, s2, c3, s3 = tr[0], tr[1], tr[2], tr[3], tr[4], tr[5]
    c12 = c1 * c2 - s1 * s2
    s12 = s1 * c2 + c1 * s2
    g3 = k[11] * (c12 * c3 - s12 * s3)
    g2 = k[10] * c12 + g3
    return k[9] * c1 + g2, g2, g3


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _christoffel(d, w, i, j):
    acc = 0.0
    for kk in range(3):
        acc += 0.5 * (d[kk * 9 + i * 3 + j] + d[j * 9 + i * 3 + kk] - d[i * 9 + j * 3 + kk]) * w[kk]
    return acc


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def christoffel_matrix(k, tr, w1, w2, w3):
    """Christoffel-form C(q, qd) of Eq. (6), row-major 9-tuple: C_ij = sum_k c_ijk qd_k,
    c_ijk = (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) / 2, so that dM/dt - 2C is
    skew-symmetric (the property used in Eq. (9)). Built from the derivatives
    of M, independently of :func:`velocity_terms` (the tests check C qd = V).
    """
    D, E, F = k[3], k[4], k[5]
    c2, s2, c3, s3 = tr[2], tr[3], tr[4], tr[5]
    s23 = s2 * c3 + c2 * s3
    a = D * s2 + E * s23
    b = E * s23 + F * s3
    es = E * s23
    fs = F * s3
    # d[kk * 9 + i * 3 + j] = dM_ij / dq_kk; M does not depend on q1.
    d = (
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        -2.0 * a,
        -a,
        -es,
        -a,
        0.0,
        0.0,
        -es,
        0.0,
        0.0,
        -2.0 * b,
        -es - 2.0 * fs,
        -b,
        -es - 2.0 * fs,
        -2.0 * fs,
        -fs,
        -b,
        -fs,
        0.0,
    )
    w = (w1, w2, w3)
    return (
        _christoffel(d, w, 0, 0),
        _christoffel(d, w, 0, 1),
        _christoffel(d, w, 0, 2),
        _christoffel(d, w, 1, 0),
        _christoffel(d, w, 1, 1),
        _christoffel(d, w, 1, 2),
        _christoffel(d, w, 2, 0),
        _christoffel(d, w, 2, 1),
        _christoffel(d, w, 2, 2),
    )


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def solve_sym3(m, b0, b1, b2):
    """Solve M x = b for the symmetric M given as (M11, M12, M13, M22, M23, M33),
    by the adjugate (one division).

    Cheaper on the hot path than a Cholesky factorisation (whose square roots
    and divisions form a serial latency chain); M is well conditioned here
    (a positive-definite inertia matrix), and the tests compare it with numpy.
    """
    a00, a01, a02, a11, a12, a22 = m[0], m[1], m[2], m[3], m[4], m[5]
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    inv_det = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
    return (
        (c00 * b0 + c01 * b1 + c02 * b2) * inv_det,
        (c01 * b0 + c11 * b1 + c12 * b2) * inv_det,
        (c02 * b0 + c12 * b1 + c22 * b2) * inv_det,
    )


# Array-writing forms for Python callers (core.dynamics, core.feasibility, core.stability).


@njit(cache=True, error_model="numpy", fastmath=FMA)
def body_terms(p, o, q1, q2, q3, w1, w2, w3, M, V, G):
    """M(q), V(q, qd) and G(q) of Eq. (1) into ``M`` (3x3), ``V``, ``G``; body parameters at ``p[o:o + 16]``."""
    k = body_constants(p, o)
    tr = trig(q1, q2, q3)
    m = mass_terms(k, tr)
    M[0, 0], M[0, 1], M[0, 2] = m[0], m[1], m[2]
    M[1, 0], M[1, 1], M[1, 2] = m[1], m[3], m[4]
    M[2, 0], M[2, 1], M[2, 2] = m[2], m[4], m[5]
    V[0], V[1], V[2] = velocity_terms(k, tr, w1, w2, w3)
    G[0], G[1], G[2] = gravity_terms(k, tr)


@njit(cache=True, error_model="numpy", fastmath=FMA)
def mass_matrix(p, q, M):
    """Joint-space inertia matrix M(q) of Eq. (1), written into ``M`` (3x3)."""
    body_terms(p, 0, q[0], q[1], q[2], 0.0, 0.0, 0.0, M, np.empty(3), np.empty(3))


@njit(cache=True, error_model="numpy", fastmath=FMA)
def coriolis_vector(p, q, qd, V):
    """Velocity coupling V(q, qd) = C(q, qd) qd of Eq. (1), into ``V`` (closed form)."""
    body_terms(p, 0, q[0], q[1], q[2], qd[0], qd[1], qd[2], np.empty((3, 3)), V, np.empty(3))


@njit(cache=True, error_model="numpy", fastmath=FMA)
def gravity_vector(p, q, G):
    """Gravity torques G(q) of Eq. (1) into ``G``; gravity along -y, theta1 from +x."""
    body_terms(p, 0, q[0], q[1], q[2], 0.0, 0.0, 0.0, np.empty((3, 3)), np.empty(3), G)


@njit(cache=True, error_model="numpy", fastmath=FMA)
def coriolis_matrix(p, q, qd, C):
    """Christoffel-form C(q, qd) of Eq. (6) into ``C`` (see :func:`christoffel_matrix`)."""
    c = christoffel_matrix(body_constants(p, 0), trig(q[0], q[1], q[2]), qd[0], qd[1], qd[2])
    for i in range(3):
        for j in range(3):
            C[i, j] = c[3 * i + j]


@njit(cache=True, error_model="numpy", fastmath=FMA)
def solve3(M, b, out):
    """Solve the symmetric 3x3 system M out = b (:func:`solve_sym3`)."""
    out[0], out[1], out[2] = solve_sym3((M[0, 0], M[0, 1], M[0, 2], M[1, 1], M[1, 2], M[2, 2]), b[0], b[1], b[2])


#: Below this |argument| [rad], :func:`core.vecmath.sincos` reduces exactly (its docstring).
VEC_TRIG_RANGE = 1e5


@njit(cache=True, error_model="numpy", fastmath=FMA)
def _sincos_rows(t, w, ph, s, c):
    """s[k], c[k] = sin and cos of w t[k] + ph; a call-free loop LLVM vectorises when every argument
    is within :data:`VEC_TRIG_RANGE`, else the C library's one by one."""
    n = t.shape[0]
    big = 0.0
    for k in range(n):
        big = max(big, abs(w * t[k] + ph))
    if big < VEC_TRIG_RANGE:
        for k in range(n):
            s[k], c[k] = vecmath.sincos(w * t[k] + ph)
    else:
        for k in range(n):
            x = w * t[k] + ph
            s[k], c[k] = math.sin(x), math.cos(x)


@njit(cache=True, error_model="numpy", fastmath=FMA)
def sine_rows(t, A, w, ph, off, shared, out):
    """Fill ``out`` (n, 9) with [q_d, qd_d, qdd_d] of q_d = off + A sin(w t + phase) at the times ``t``
    (``shared``: the joints share w[0] and ph[0], one sine and cosine per instant).

    The simulator's reference grid (two points per RK4 step), its sines from :func:`_sincos_rows`:
    with :func:`core.vecmath.sincos` the loop vectorises (several times the C library's sin and cos
    one element at a time), within 2 ulp of them (tests/core/test_vecmath.py)."""
    n = t.shape[0]
    m = 1 if shared else 3
    S = np.empty((m, n))
    C = np.empty((m, n))
    for i in range(m):
        _sincos_rows(t, w[i], ph[i], S[i], C[i])
    js = 0 if shared else 1
    a0, a1, a2 = A[0], A[1], A[2]
    v0, v1, v2 = A[0] * w[0], A[1] * w[1], A[2] * w[2]
    c0, c1, c2 = -A[0] * w[0] ** 2, -A[1] * w[1] ** 2, -A[2] * w[2] ** 2
    o0, o1, o2 = off[0], off[1], off[2]
    s0_, s1_, s2_ = S[0], S[js], S[2 * js]
    k0_, k1_, k2_ = C[0], C[js], C[2 * js]
    for k in range(n):
        s0, s1, s2 = s0_[k], s1_[k], s2_[k]
        k0, k1, k2 = k0_[k], k1_[k], k2_[k]
        out[k, 0] = o0 + a0 * s0
        out[k, 1] = o1 + a1 * s1
        out[k, 2] = o2 + a2 * s2
        out[k, 3] = v0 * k0
        out[k, 4] = v1 * k1
        out[k, 5] = v2 * k2
        out[k, 6] = c0 * s0
        out[k, 7] = c1 * s1
        out[k, 8] = c2 * s2


# ------------------------------------------------------------------------ controllers


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _gain_row(c, acc, i, e, v):
    """acc + sum_j (Kp_ij e_j + Kd_ij v_j), gains from the packed controller ``c``."""
    r = 3 * i
    acc += c[C_KP + r] * e[0] + c[C_KD + r] * v[0]
    acc += c[C_KP + r + 1] * e[1] + c[C_KD + r + 1] * v[1]
    acc += c[C_KP + r + 2] * e[2] + c[C_KD + r + 2] * v[2]
    return acc


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _cgpd_law(c, kc, tr, qm, e):
    """Eq. (11): tau = G^(q) + Kp e - Kd qd."""
    G = gravity_terms(kc, tr)
    v = (-qm[3], -qm[4], -qm[5])
    return _gain_row(c, G[0], 0, e, v), _gain_row(c, G[1], 1, e, v), _gain_row(c, G[2], 2, e, v)


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _idpd_law(c, kc, tr, qm, e, de, r):
    """Eqs. (12), (14): tau = M^(q)(qdd_d + Kp e + Kd de) + V^(q, qd) + G^(q); ``r`` the reference row."""
    m = mass_terms(kc, tr)
    V = velocity_terms(kc, tr, qm[3], qm[4], qm[5])
    G = gravity_terms(kc, tr)
    u0 = _gain_row(c, r[6], 0, e, de)
    u1 = _gain_row(c, r[7], 1, e, de)
    u2 = _gain_row(c, r[8], 2, e, de)
    return (
        V[0] + G[0] + m[0] * u0 + m[1] * u1 + m[2] * u2,
        V[1] + G[1] + m[1] * u0 + m[3] * u1 + m[4] * u2,
        V[2] + G[2] + m[2] * u0 + m[4] * u1 + m[5] * u2,
    )


@njit(cache=True, error_model="numpy", fastmath=FMA, _nrt=False)
def _fuzzy_law(vec, c, kc, tr, qm, e, de, r, th, toff, dth, doff, wf):
    """Adaptive fuzzy sliding law (see :func:`control_law` and :mod:`core.control.fuzzy`);
    theta read from ``th[toff:]``, its rate written to ``dth[doff:]``, ``wf`` scratch."""
    f = C_FUZZY
    lam = (c[f + F_LAMBDA], c[f + F_LAMBDA + 1], c[f + F_LAMBDA + 2])
    s = (de[0] + lam[0] * e[0], de[1] + lam[1] * e[1], de[2] + lam[2] * e[2])
    if c[f + F_FF] > 0.5:
        # Nominal-model feed-forward: M^(qdd_d + L de) + C^(q, qd)(qd_d + L e) + G^
        m = mass_terms(kc, tr)
        Cm = christoffel_matrix(kc, tr, qm[3], qm[4], qm[5])
        G = gravity_terms(kc, tr)
        a = (r[6] + lam[0] * de[0], r[7] + lam[1] * de[1], r[8] + lam[2] * de[2])
        b = (r[3] + lam[0] * e[0], r[4] + lam[1] * e[1], r[5] + lam[2] * e[2])
        ff = (
            G[0] + (m[0] * a[0] + Cm[0] * b[0]) + (m[1] * a[1] + Cm[1] * b[1]) + (m[2] * a[2] + Cm[2] * b[2]),
            G[1] + (m[1] * a[0] + Cm[3] * b[0]) + (m[3] * a[1] + Cm[4] * b[1]) + (m[4] * a[2] + Cm[5] * b[2]),
            G[2] + (m[2] * a[0] + Cm[6] * b[0]) + (m[4] * a[1] + Cm[7] * b[1]) + (m[5] * a[2] + Cm[8] * b[2]),
        )
    else:
        ff = (0.0, 0.0, 0.0)
    # The coupled approximator's regressors: every joint's reference acceleration
    # qdd_r = qdd_d + Lambda de, over the scale A (so that each consequent is a torque).
    ia = 1.0 / c[f + F_ASCALE]
    acc = ((r[6] + lam[0] * de[0]) * ia, (r[7] + lam[1] * de[1]) * ia, (r[8] + lam[2] * de[2]) * ia)
    return (
        ff[0] + _fuzzy_joint(vec, c, 0, qm[0], qm[3], s[0], acc, th, toff, dth, doff, wf),
        ff[1] + _fuzzy_joint(vec, c, 1, qm[1], qm[4], s[1], acc, th, toff, dth, doff, wf),
        ff[2] + _fuzzy_joint(vec, c, 2, qm[2], qm[5], s[2], acc, th, toff, dth, doff, wf),
    )


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _adapt(th, toff, dth, doff, k, w, gsig, thmax):
    """Consequent ``th[toff + k]``: its rate Gamma (s xi - sigma theta) = w - (Gamma sigma) theta, with
    w = Gamma s xi, zeroed where the projection |theta| <= theta_max would be left, into
    ``dth[doff + k]``; returns theta. A branch, not a select: a consequent on the box's face is rare,
    so the test of which way it goes is almost never taken and predicted (the select cost as much as
    the rest of the rule)."""
    t_ = th[toff + k]
    d = w - gsig * t_
    if abs(t_) >= thmax:
        if (d > 0.0) if t_ > 0.0 else (d < 0.0):
            d = 0.0
    dth[doff + k] = d
    return t_


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def memberships(vec, x, c_mid, slope, k1, out, o):
    """Gaussian memberships exp(-((x - c_a) / width)^2 / 2) of ``x`` in the :data:`FUZZY_SETS` = 5 sets
    with equally spaced centres c_a = c_mid + (a - 2) spacing, up to a common factor, into
    ``out[o:o + 5]``; returns their sum. Only the ratios matter (the rule weights are normalised), and
    with z = (x - c_mid) / width and d = spacing / width they are
    mu_(2+j) / mu_2 = exp(j d z - j^2 d^2 / 2) = u^j k1^(j^2),  u = exp(d z),  k1 = exp(-d^2 / 2);
    times u^2, the five sets are k1^4, u k1, u^2, u^3 k1, u^4 k1^4: one ``exp`` and no division (the
    direct form takes one ``exp`` per set), in straight-line code with no branch. ``slope`` =
    spacing / width^2 (so d z = (x - c_mid) slope) and ``k1`` are constants of the rule base. Far from
    every centre the direct form underflows to 0 / 0; here d z is clamped to +-150 (u^4 stays finite),
    where the outermost set outweighs its neighbour by e^148 and so fires alone to double precision,
    as it does at any larger distance. A non-finite ``x`` gives NaN (as the direct form does)."""
    dz = (x - c_mid) * slope
    dz = 150.0 if dz > 150.0 else (-150.0 if dz < -150.0 else dz)
    u = _exp(vec, dz)
    k4 = (k1 * k1) * (k1 * k1)
    u2 = u * u
    m1 = u * k1
    m3 = u2 * m1
    m4 = (u2 * u2) * k4
    out[o] = k4
    out[o + 1] = m1
    out[o + 2] = u2
    out[o + 3] = m3
    out[o + 4] = m4
    total = (k4 + m1) + (u2 + (m3 + m4))
    if not math.isfinite(x):
        total = math.nan
    return total


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _tanh_law(vec, x):
    """tanh x for the fuzzy law's robust term: 1 - 2 / (e^(2|x|) + 1) with the sign of x, one ``exp``
    (half the C library's tanh here); |x| is clamped to 20, where tanh rounds to 1. Its absolute error
    is below 2.3e-16 (near 0 its relative error is not small: the term is W tanh(s / phi), a torque,
    so the absolute error is what counts). The lanes use :func:`core.vecmath.tanh`."""
    if vec is not None:
        return vecmath.tanh(x)
    a = abs(x)
    a = 20.0 if a > 20.0 else a
    t = 1.0 - 2.0 / (math.exp(2.0 * a) + 1.0)
    return -t if x < 0.0 else t


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _fuzzy_joint(vec, c, i, q, qd, si, acc, th, toff, dth, doff, wf):
    """Joint ``i``'s fuzzy approximation, sliding terms and adaptation (see :func:`_fuzzy_law`):
    returns F^(q, qd | theta_i) + K_D s + W tanh(s / phi) and writes dtheta_i. The coupled
    approximator's rules have the consequent theta_r0 + sum_k theta_rk acc_k (first-order
    Takagi-Sugeno in every joint's scaled reference acceleration ``acc``).

    Product inference over the (q, qd) sets and centre-average defuzzification: the normalised
    firing strength of rule (a, b) is xi_ab = mu_a nu_b / (sum mu)(sum nu), with the memberships
    from :func:`memberships` (two ``exp`` per joint, where the direct form takes nq + nv = 10 and a
    division per rule; the results agree to rounding, tests/core/test_control.py)."""
    f = C_FUZZY
    nq = FUZZY_SETS
    nv = FUZZY_SETS
    nr = nq * nv
    cen = f + F_CENTRES
    tq = memberships(vec, q, c[cen + 2], c[f + F_DQ], c[f + F_KQ], wf, 0)
    tv = memberships(vec, qd, c[cen + nq + 2], c[f + F_DV], c[f + F_KV], wf, nq)
    inv = 1.0 / (tq * tv)
    fhat = 0.0
    gam = c[f + F_GAMMA + i]
    gsig = gam * c[f + F_SIGMA + i]
    gs = gam * si
    thmax = c[f + F_THMAX + i]
    # F^ = sum_ab theta_ab mu_a nu_b inv = sum_a (mu_a inv) sum_b theta_ab nu_b: five short sums instead
    # of one chain of 25 dependent multiply-adds (the chain's latency was the law's cost). The rates'
    # weight Gamma s xi_ab = (Gamma s mu_a inv) nu_b: one multiply per rule.
    if c[f + F_COUPLED] > 0.5:
        base = 4 * i * nr
        for a_ in range(nq):
            ma = wf[a_] * inv
            wa = gs * ma
            g0 = g1 = g2 = g3 = 0.0
            for b_ in range(nv):
                nb = wf[nq + b_]
                w = wa * nb
                k = base + 4 * (a_ * nv + b_)
                g0 += nb * _adapt(th, toff, dth, doff, k, w, gsig, thmax)
                g1 += nb * _adapt(th, toff, dth, doff, k + 1, w * acc[0], gsig, thmax)
                g2 += nb * _adapt(th, toff, dth, doff, k + 2, w * acc[1], gsig, thmax)
                g3 += nb * _adapt(th, toff, dth, doff, k + 3, w * acc[2], gsig, thmax)
            fhat += ma * (g0 + (g1 * acc[0] + g2 * acc[1] + g3 * acc[2]))
    else:
        base = i * nr
        for a_ in range(nq):
            ma = wf[a_] * inv
            wa = gs * ma
            g = 0.0
            for b_ in range(nv):
                nb = wf[nq + b_]
                g += nb * _adapt(th, toff, dth, doff, base + a_ * nv + b_, wa * nb, gsig, thmax)
            fhat += ma * g
    return fhat + c[f + F_KD + i] * si + c[f + F_W + i] * _tanh_law(vec, si / c[f + F_PHI + i])


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _law(vec, idpd, fuzzy, c, kc, tr, qm, r, th, toff, dth, doff, wf):
    """Torque of the controller at the measured state ``qm = (q, qd)`` and the reference row
    ``r = (q_d, qd_d, qdd_d)`` (see :func:`control_law`)."""
    e = (r[0] - qm[0], r[1] - qm[1], r[2] - qm[2])
    de = (r[3] - qm[3], r[4] - qm[4], r[5] - qm[5])
    if fuzzy is not None:
        return _fuzzy_law(vec, c, kc, tr, qm, e, de, r, th, toff, dth, doff, wf)
    if idpd is not None:
        return _idpd_law(c, kc, tr, qm, e, de, r)
    return _cgpd_law(c, kc, tr, qm, e)


@njit(cache=True, error_model="numpy", fastmath=FMA)
def control_law(idpd, fuzzy, c, qm, ref, h, th, toff, tau, dth, doff):
    """Torque of the controller at the measured state ``qm = [q, qd]``, into ``tau``.

    The law is chosen by type: ``idpd`` / ``fuzzy`` are ``None`` or an array
    (flag); both ``None`` is CGPD. numba compiles one specialisation per law.

    CGPD, Eq. (11):  tau = G^(q) + Kp e - Kd qd
    IDPD, Eqs. (12), (14):  tau = M^(q)(qdd_d + Kp e + Kd de) + V^(q, qd) + G^(q)
    Adaptive fuzzy (see :class:`core.control.AdaptiveFuzzy`):
        s = de + Lambda e;  tau = [ff] + F^(x | theta) + K_D s + W tanh(s / phi)
        dtheta_i = Gamma_i (s_i xi(x_i) - sigma_i theta_i), with projection.
    with e = q_d - q, de = qd_d - qd and the reference ``ref[h] = [q_d, qd_d, qdd_d]``.
    theta is read from ``th[toff:]`` and its rate written to ``dth[doff:]`` (the
    adaptive law only). The compiled loop calls the same law (:func:`_law`).
    """
    wf = np.zeros(16 + max(th.shape[0], 1))
    q = (qm[0], qm[1], qm[2], qm[3], qm[4], qm[5])
    tau[0], tau[1], tau[2] = _law(
        None,
        idpd,
        fuzzy,
        c,
        body_constants(c, C_BODY),
        trig(qm[0], qm[1], qm[2]),
        q,
        ref_row(ref, h),
        th,
        toff,
        dth,
        doff,
        wf,
    )


# ------------------------------------------------------------------------------ plant


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def friction_at(vec, fp, o, i, v):
    """Smoothed Stribeck friction torque of joint ``i`` at velocity ``v``
    (see :class:`core.params.FrictionParams`); parameters at ``fp[o:o + 15]``."""
    r = v / fp[o + 9 + i]
    Fs = fp[o + i]
    Fc = fp[o + 3 + i]
    return (Fc + (Fs - Fc) * _exp(vec, -r * r)) * _tanh(vec, v / fp[o + 12 + i]) + fp[o + 6 + i] * v


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def lugre_at(vec, pp, i, v, z):
    """LuGre friction of joint ``i`` (Canudas de Wit et al. 1995): (torque, dz/dt) at velocity ``v`` and
    bristle deflection ``z``:  dz/dt = v - sigma0 |v| z / g(v),  g(v) = Fc + (Fs - Fc) exp(-(v/v_s)^2),
    tau_f = sigma0 z + sigma1 dz/dt + b v. Fs, Fc, b, v_s from the friction block, sigma0, sigma1 from
    ``P_LUGRE``. In steady sliding tau_f = g(v) sgn(v) + b v (the Stribeck curve); at rest the bristles
    hold up to Fs without motion (true stiction)."""
    o = P_FRICTION
    r = v / pp[o + 9 + i]
    g = pp[o + 3 + i] + (pp[o + i] - pp[o + 3 + i]) * _exp(vec, -r * r)
    s0 = pp[P_LUGRE + i]
    dz = v - s0 * abs(v) * z / g
    return s0 * z + pp[P_LUGRE + 3 + i] * dz + pp[o + 6 + i] * v, dz


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _joint(vec, pp, motor, friction, spastic, stiction, i, tau_cmd, v, cur, tau_ext, z):
    """One joint's drive and resistive torques: (net joint torque, di/dt, tau_joint, voltage, dz/dt).

    Motor drive (when modelled): i_ref = clip(tau_cmd / (Kg Km), ±i_max),
    u = clip(Rm i_ref + Ke Kg qd + kc (i_ref - i), ±v_max), Lm di/dt = u - Rm i - Ke Kg qd,
    tau_joint = Kg Km i; otherwise tau_joint = tau_cmd (an ideal torque source).
    net = tau_joint + tau_ext - friction - spasticity; the friction is LuGre's (:func:`lugre_at`,
    bristle state ``z``) when ``stiction`` is modelled, else the smoothed Stribeck law.
    """
    if motor is not None:
        mo = P_MOTOR
        Km = pp[mo + i]
        Ke = pp[mo + 3 + i]
        Lm = pp[mo + 6 + i]
        Rm = pp[mo + 9 + i]
        Kg = pp[mo + 12 + i]
        vmax = pp[mo + 15 + i]
        imax = pp[mo + 18 + i]
        kc = pp[mo + 21 + i]
        iref = tau_cmd / (Kg * Km)
        iref = min(max(iref, -imax), imax)
        u = Rm * iref + Ke * Kg * v + kc * (iref - cur)
        u = min(max(u, -vmax), vmax)
        di = (u - Rm * cur - Ke * Kg * v) / Lm
        tj = Kg * Km * cur
    else:
        di = 0.0
        tj = tau_cmd
        u = 0.0
    net = tj + tau_ext
    dz = 0.0
    if stiction is not None:
        tf, dz = lugre_at(vec, pp, i, v, z)
        net -= tf
    elif friction is not None:
        net -= friction_at(vec, pp, P_FRICTION, i, v)
    if spastic is not None:
        k = pp[P_SPASTIC + i]
        excess = abs(v) - pp[P_SPASTIC + 3 + i]
        if excess > 0.0:
            net -= k * excess * (1.0 if v > 0.0 else -1.0)
    return net, di, tj, u, dz


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _plant(vec, pp, kb, motor, friction, spastic, stiction, s, z, tr, tau, ext):
    """Time derivative of the plant state ``s`` (9-tuple q, qd, current), (tau_joint, voltage) and the
    bristle rates dz/dt (zeros without stiction; ``z`` the bristle deflections): rigid body, Eq. (1),
    M(q) qdd + V(q, qd) + G(q) = tau_joint - tau_friction - tau_spastic + tau_ext,
    with tau_ext = ``ext`` (3-tuple); see :func:`_joint` for the drive."""
    n0, di0, tj0, u0, z0 = _joint(vec, pp, motor, friction, spastic, stiction, 0, tau[0], s[3], s[6], ext[0], z[0])
    n1, di1, tj1, u1, z1 = _joint(vec, pp, motor, friction, spastic, stiction, 1, tau[1], s[4], s[7], ext[1], z[1])
    n2, di2, tj2, u2, z2 = _joint(vec, pp, motor, friction, spastic, stiction, 2, tau[2], s[5], s[8], ext[2], z[2])
    V = velocity_terms(kb, tr, s[3], s[4], s[5])
    G = gravity_terms(kb, tr)
    a = solve_sym3(mass_terms(kb, tr), n0 - V[0] - G[0], n1 - V[1] - G[1], n2 - V[2] - G[2])
    return (s[3], s[4], s[5], a[0], a[1], a[2], di0, di1, di2), (tj0, tj1, tj2, u0, u1, u2), (z0, z1, z2)


@njit(cache=True, error_model="numpy", fastmath=FMA)
def plant_derivative(pp, motor, friction, spastic, stiction, x, tau_cmd, tau_ext, dx, aux):
    """Time derivative of the plant state ``x[0:9]`` (q, qd, motor current; with stiction
    also the bristle deflections ``x[9:12]``) under the commanded torque ``tau_cmd`` and
    external torque ``tau_ext``, into ``dx``; ``aux`` receives [tau_joint(3), voltage(3)].
    The compiled loop uses the same code (:func:`_plant`).

    ``motor``, ``friction``, ``spastic`` and ``stiction`` are ``None`` when that part is
    not modelled (numba then compiles the branch away: a disabled part costs
    nothing) and any array (the flag) when it is; its parameters are read from ``pp``.
    """
    s = (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8])
    z = (0.0, 0.0, 0.0)
    if stiction is not None:
        z = (x[9], x[10], x[11])
    ds, ax, dz = _plant(
        None,
        pp,
        body_constants(pp, P_BODY),
        motor,
        friction,
        spastic,
        stiction,
        s,
        z,
        trig(x[0], x[1], x[2]),
        (tau_cmd[0], tau_cmd[1], tau_cmd[2]),
        (tau_ext[0], tau_ext[1], tau_ext[2]),
    )
    for r in range(9):
        dx[r] = ds[r]
    if stiction is not None:
        dx[9], dx[10], dx[11] = dz
    for r in range(6):
        aux[r] = ax[r]


# ----------------------------------------------------------------------- closed loop


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _stage(
    vec,
    idpd,
    fuzzy,
    c,
    kc,
    pp,
    kb,
    motor,
    friction,
    spastic,
    stiction,
    s,
    z,
    tr,
    r,
    ext,
    continuous,
    hold,
    ths,
    toff,
    kth,
    koff,
    wf,
):
    """Closed-loop derivative at the RK4 stage state ``s`` (bristles ``z``) whose joint angles'
    cosines and sines are ``tr``. In continuous mode the controller is evaluated here on
    the true state (theta at ``ths``, its rate into ``kth[koff:]``); sampled, the
    held torque ``hold`` acts. The reference row is ``r``, the external torque
    ``ext``. Returns (ds, tau, (tau_joint, voltage), dz)."""
    if continuous:
        tau = _law(vec, idpd, fuzzy, c, kc, tr, (s[0], s[1], s[2], s[3], s[4], s[5]), r, ths, toff, kth, koff, wf)
    else:
        tau = hold
    ds, aux, dz = _plant(vec, pp, kb, motor, friction, spastic, stiction, s, z, tr, tau, ext)
    return ds, tau, aux, dz


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _axpy(a, k, s):
    """s + a k for 9-tuples."""
    return (
        s[0] + a * k[0],
        s[1] + a * k[1],
        s[2] + a * k[2],
        s[3] + a * k[3],
        s[4] + a * k[4],
        s[5] + a * k[5],
        s[6] + a * k[6],
        s[7] + a * k[7],
        s[8] + a * k[8],
    )


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _axpy3(a, k, s):
    """s + a k for 3-tuples."""
    return s[0] + a * k[0], s[1] + a * k[1], s[2] + a * k[2]


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def project_theta(c, x, o, n_th):
    """Projection of the fuzzy consequents ``x[o:o + n_th]`` onto the box |theta_ij| <= theta_max,i
    after each update (the rate-level projection alone lets one step overshoot)."""
    f = C_FUZZY
    nr = n_th // 3  # consequents per joint
    for i in range(3):
        lim = c[f + F_THMAX + i]
        for r in range(o + i * nr, o + (i + 1) * nr):
            v = x[r]
            x[r] = lim if v > lim else (-lim if v < -lim else v)


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def advance_theta(c, x, o, n_th, kth, m, sixth):
    """The RK4 step of the fuzzy consequents ``x[o:o + n_th]`` from their rates at the four stages
    (``kth[j m:]``), then their projection onto the box (as :func:`project_theta`), in one pass."""
    f = C_FUZZY
    nr = n_th // 3
    for i in range(3):
        lim = c[f + F_THMAX + i]
        for r in range(i * nr, (i + 1) * nr):
            v = x[o + r] + sixth * (kth[r] + 2.0 * kth[m + r] + 2.0 * kth[2 * m + r] + kth[3 * m + r])
            x[o + r] = lim if v > lim else (-lim if v < -lim else v)


#: Trip codes written into ``status[0]`` by :func:`integrate`.
TRIP_NONE, TRIP_NONFINITE, TRIP_POSITION, TRIP_VELOCITY, TRIP_TORQUE, TRIP_TRACKING = 0, 1, 2, 3, 4, 5
#: Layout of the controller memory ``mem``: held torque, previous encoder reading,
#: velocity estimate, "initialised" flag.
MEM_SIZE = 10


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def limit_code(limits, qm, tau, r):
    """(trip code, joint) of the measured state ``qm = (q, qd)``, torque ``tau`` and reference row
    ``r``; limits = [q_min(3) q_max(3) qd_max(3) tau_max(3) e_max(3)]. A non-finite value on any
    joint comes first, then the lowest joint with a crossing, by position, velocity, torque,
    tracking error. Written with selects only (no early exit), so a lane loop vectorises it."""
    code = TRIP_NONE
    joint = 0
    for i in range(2, -1, -1):  # the lowest joint is decided last, so it wins
        k = TRIP_TRACKING if abs(r[i] - qm[i]) > limits[12 + i] else TRIP_NONE
        k = TRIP_TORQUE if abs(tau[i]) > limits[9 + i] else k
        k = TRIP_VELOCITY if abs(qm[3 + i]) > limits[6 + i] else k
        k = TRIP_POSITION if (qm[i] < limits[i]) | (qm[i] > limits[3 + i]) else k
        joint = i if k != TRIP_NONE else joint
        code = k if k != TRIP_NONE else code
    for i in range(2, -1, -1):
        bad = not (math.isfinite(qm[i]) and math.isfinite(qm[3 + i]) and math.isfinite(tau[i]))
        joint = i if bad else joint
        code = TRIP_NONFINITE if bad else code
    return code, joint


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _check_limits(limits, qm, tau, r, status, step):
    """Per-step safety check (:func:`limit_code`); a trip writes [code, joint, step] into ``status``."""
    code, joint = limit_code(limits, qm, tau, r)
    if code != TRIP_NONE:
        status[0] = code
        status[1] = joint
        status[2] = step
        return True
    return False


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _encoder(pp, i, y):
    """Encoder reading of joint ``i``: ``y`` (true angle + noise) quantised to the resolution.
    A NaN/inf reading stays non-finite (floor would garble it into a number)."""
    res = pp[P_ENC_RES + i]
    if res > 0.0 and math.isfinite(y):
        return res * math.floor(y / res + 0.5)
    return y


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def sample_state(pp, s, nz, enc, vel, first, Ts):
    """The measured state at a control instant: encoder readings ``y`` of the true angles ``s[0:3]``
    plus the noise ``nz`` (:func:`_encoder`), and the velocity estimate, a backward difference from
    the previous readings ``enc`` through a first-order filter of time constant ``pp[P_VEL_TAU]``
    (``vel`` its previous value; at the ``first`` instant the true velocity). Returns (y, v)."""
    y = (_encoder(pp, 0, s[0] + nz[0]), _encoder(pp, 1, s[1] + nz[1]), _encoder(pp, 2, s[2] + nz[2]))
    if first:
        return y, (s[3], s[4], s[5])
    alpha = Ts / (pp[P_VEL_TAU] + Ts)
    return y, (
        vel[0] + alpha * ((y[0] - enc[0]) / Ts - vel[0]),
        vel[1] + alpha * ((y[1] - enc[1]) / Ts - vel[1]),
        vel[2] + alpha * ((y[2] - enc[2]) / Ts - vel[2]),
    )


@njit(cache=True, error_model="numpy", fastmath=FMA)
def integrate(
    idpd,
    fuzzy,
    c,
    pp,
    motor,
    friction,
    spastic,
    stiction,
    x,
    mem,
    ref,
    dist,
    noise,
    dt,
    n_steps,
    ctrl_every,
    record_every,
    include_end,
    limits,
    out_x,
    out_tau,
    out_aux,
    out_ref,
    status,
):
    """Fixed-step RK4 over ``n_steps`` steps of ``dt``, advancing ``x`` and ``mem`` in place.

    ``ref`` (2 n_steps + 1, 9) and ``dist`` (2 n_steps + 1, 3) are sampled on the
    half-step grid t = k dt / 2 of this call; a ``dist`` of one row (or a
    ``noise`` of one row) holds at every instant. ``ctrl_every = 0`` evaluates the
    controller at every RK4 stage (continuous time, the paper's Simulink
    setting); ``ctrl_every = N`` samples it every N steps with zero-order hold,
    reading the encoder (``noise`` (n_steps + 1, 3) added, then quantised) and
    estimating velocity by a first-order filtered backward difference; the
    adaptive law is then integrated by forward Euler over each sample period.
    With ``include_end`` the final instant (step ``n_steps``) is also checked
    and recorded; without it the call stops there untouched, so a run split into
    calls whose lengths are multiples of ``ctrl_every`` and ``record_every``
    equals one long call (step indices are local to each call).

    The measured state, torque and tracking error are checked against
    ``limits`` (see :func:`_check_limits`) at every control instant (every step
    in continuous mode); on a trip the loop stops there, ``status`` receives
    [code, joint, step] and the state at that step is the last record.
    Records every ``record_every`` steps (step 0 included) into ``out_x``,
    ``out_tau`` (commanded torque), ``out_aux`` (joint torque, motor voltage) and
    ``out_ref`` (the reference row [q_d, qd_d, qdd_d]); an ``out_aux`` or
    ``out_ref`` with no rows is not recorded.
    Returns the number of records written.
    """
    # The loop does not check bounds: check the buffers once here.
    n_rec = n_steps // record_every + 2
    if x.shape[0] < 9 or out_x.shape[0] < n_rec or out_x.shape[1] != x.shape[0] or out_tau.shape[0] < n_rec:
        raise ValueError("integrate: state or record buffers too small")
    if (out_aux.shape[0] != 0 and out_aux.shape[0] < n_rec) or (out_ref.shape[0] != 0 and out_ref.shape[0] < n_rec):
        raise ValueError("integrate: out_aux/out_ref need no rows or one per record")
    if ref.shape[0] < 2 * n_steps + 1 or ref.shape[1] < 9 or (dist.shape[0] != 1 and dist.shape[0] < 2 * n_steps + 1):
        raise ValueError("integrate: ref/dist shorter than the half-step grid")
    if (noise.shape[0] != 1 and noise.shape[0] < n_steps + 1) or mem.shape[0] < MEM_SIZE or limits.shape[0] < 15:
        raise ValueError("integrate: noise, mem or limits too short")
    if stiction is not None and x.shape[0] < 12:
        raise ValueError("integrate: a plant with stiction needs the bristle states at the end of x")
    m = max(x.shape[0] - 9, 1)
    return _loop(
        idpd,
        fuzzy,
        c,
        pp,
        motor,
        friction,
        spastic,
        stiction,
        x,
        mem,
        ref,
        dist,
        noise,
        dt,
        n_steps,
        ctrl_every,
        record_every,
        include_end,
        limits,
        out_x,
        out_tau,
        out_aux,
        out_ref,
        status,
        np.zeros(m),
        np.zeros(4 * m),
        np.zeros(m),
        np.zeros(16 + m),
    )


@njit(cache=True, error_model="numpy", fastmath=FMA, _nrt=False)
def _loop(
    idpd,
    fuzzy,
    c,
    pp,
    motor,
    friction,
    spastic,
    stiction,
    x,
    mem,
    ref,
    dist,
    noise,
    dt,
    n_steps,
    ctrl_every,
    record_every,
    include_end,
    limits,
    out_x,
    out_tau,
    out_aux,
    out_ref,
    status,
    ths,
    kth,
    dtheta,
    wf,
):
    """The loop of :func:`integrate`, given its scratch arrays: ``ths`` (the adaptive
    parameters at an RK4 stage), ``kth`` (their rates at the four stages),
    ``dtheta`` (their rate at a control instant) and ``wf`` (fuzzy memberships).

    Compiled without the runtime's reference counting (``_nrt=False``): it
    allocates nothing, and the arrays it hands to the inlined stage functions
    then cost no atomic increments per step (they cost more than the dynamics).
    A ``dist`` or ``noise`` of one row is used at every step (no disturbance /
    no encoder noise needs no full-length array of zeros).
    """
    n = x.shape[0]
    m = max(n - 9, 1)
    n_th = n - 9  # adaptive parameters (then the bristle states, with stiction)
    zs = (0.0, 0.0, 0.0)  # bristle deflections (stay zero without stiction)
    accz = zs
    kz = zs
    if stiction is not None:
        n_th = n - 12
        zs = (x[n - 3], x[n - 2], x[n - 1])
    kb = body_constants(pp, P_BODY)  # the plant's rigid body
    kc = body_constants(c, C_BODY)  # the controller's nominal model
    continuous = ctrl_every == 0
    adapt_stages = continuous and fuzzy is not None
    Ts = dt * ctrl_every
    sixth = dt / 6.0
    d_row, n_row = grid_strides(dist, noise)
    a_row = out_aux.shape[0] > 0
    r_row = out_ref.shape[0] > 0
    hold = (mem[0], mem[1], mem[2])
    s = (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8])
    qm = (x[0], x[1], x[2], x[3], x[4], x[5])
    rec = 0
    status[0] = TRIP_NONE
    for step in range(n_steps + 1):
        h = 2 * step
        is_ctrl = continuous or step % ctrl_every == 0
        if step == n_steps and not include_end:
            break
        if not continuous and is_ctrl:
            y, v = sample_state(
                pp,
                s,
                ext_row(noise, step * n_row),
                (mem[3], mem[4], mem[5]),
                (mem[6], mem[7], mem[8]),
                mem[9] < 0.5,
                Ts,
            )
            mem[3], mem[4], mem[5] = y
            mem[6], mem[7], mem[8] = v
            mem[9] = 1.0
            qm = (y[0], y[1], y[2], v[0], v[1], v[2])
            hold = _law(None, idpd, fuzzy, c, kc, trig(y[0], y[1], y[2]), qm, ref_row(ref, h), x, 9, dtheta, 0, wf)
            mem[0], mem[1], mem[2] = hold
            for r in range(9, 9 + n_th):
                x[r] += Ts * dtheta[r - 9]
            if fuzzy is not None:
                project_theta(c, x, 9, n_th)
        elif continuous:
            qm = (s[0], s[1], s[2], s[3], s[4], s[5])
        tb = trig(s[0], s[1], s[2])
        # The four RK4 stages (rk4_stage). A loop, not four copies: the inlined stage is
        # compiled once (a third of the compile time).
        acc = s
        kj = s
        tripped = False
        for j in range(4):
            a_j, w_j, dh = rk4_stage(j, dt)
            hj = h + dh
            # the adaptive parameters at this stage: the step's own (x[9:]) at the first
            if adapt_stages and j > 0:
                for r in range(n_th):
                    ths[r] = x[9 + r] + a_j * kth[(j - 1) * m + r]
            th_j, th_o = (x, 9) if j == 0 else (ths, 0)
            zj = zs
            if stiction is not None and j > 0:
                zj = _axpy3(a_j, kz, zs)
            if j == 0:
                sj = s
                tr = tb
            else:
                sj = _axpy(a_j, kj, s)
                # The stage's angles are q + a_j qd_(j-1): their trigonometry from the step's,
                # with the increment a_j qd_(j-1) taken as is (one subtraction off the critical path).
                tr = trig_near(tb, a_j * kj[0], a_j * kj[1], a_j * kj[2])
            rj = ref_row(ref, hj)
            kj, tau, aux, kz = _stage(
                None,
                idpd,
                fuzzy,
                c,
                kc,
                pp,
                kb,
                motor,
                friction,
                spastic,
                stiction,
                sj,
                zj,
                tr,
                rj,
                ext_row(dist, hj * d_row),
                continuous,
                hold,
                th_j,
                th_o,
                kth,
                j * m,
                wf,
            )
            if j == 0:
                if is_ctrl:
                    # qm is the measured state (continuous mode: the true state).
                    tripped = _check_limits(limits, qm, tau, rj, status, step)
                if step % record_every == 0 or tripped:
                    for r in range(9):
                        out_x[rec, r] = s[r]
                    for r in range(9, 9 + n_th):
                        out_x[rec, r] = x[r]
                    if stiction is not None:
                        out_x[rec, n - 3], out_x[rec, n - 2], out_x[rec, n - 1] = zs
                    for i in range(3):
                        out_tau[rec, i] = tau[i]
                    if a_row:
                        for i in range(6):
                            out_aux[rec, i] = aux[i]
                    if r_row:
                        for i in range(9):
                            out_ref[rec, i] = rj[i]
                    rec += 1
                if tripped or step == n_steps:
                    break
                acc = kj
                if stiction is not None:
                    accz = kz
            else:
                acc = _axpy(w_j, kj, acc)
                if stiction is not None:
                    accz = _axpy3(w_j, kz, accz)
        if tripped or step == n_steps:
            break
        s = _axpy(sixth, acc, s)
        if stiction is not None:
            zs = _axpy3(sixth, accz, zs)
        if adapt_stages:
            advance_theta(c, x, 9, n_th, kth, m, sixth)
    for r in range(9):
        x[r] = s[r]
    if stiction is not None:
        x[n - 3], x[n - 2], x[n - 1] = zs
    return rec


@njit(cache=True, parallel=True, error_model="numpy", fastmath=FMA)
def integrate_batch(
    idpd,
    fuzzy,
    C,
    PP,
    motor,
    friction,
    spastic,
    stiction,
    X,
    MEM,
    ref,
    dist,
    noise,
    dt,
    n_steps,
    ctrl_every,
    record_every,
    include_end,
    limits,
    out_x,
    out_tau,
    out_aux,
    out_ref,
    status,
    counts,
):
    """:func:`integrate` for each row of C (controllers), PP (plants), X (states), MEM."""
    for b in prange(C.shape[0]):
        counts[b] = integrate(
            idpd,
            fuzzy,
            C[b],
            PP[b],
            motor,
            friction,
            spastic,
            stiction,
            X[b],
            MEM[b],
            ref,
            dist,
            noise,
            dt,
            n_steps,
            ctrl_every,
            record_every,
            include_end,
            limits,
            out_x[b],
            out_tau[b],
            out_aux[b],
            out_ref[b],
            status[b],
        )


@njit(cache=True, error_model="numpy", fastmath=FMA)
def integrate_rows(
    idpd,
    fuzzy,
    C,
    PP,
    motor,
    friction,
    spastic,
    stiction,
    X,
    MEM,
    ref,
    dist,
    noise,
    dt,
    n_steps,
    ctrl_every,
    record_every,
    include_end,
    limits,
    out_x,
    out_tau,
    out_aux,
    out_ref,
    status,
    counts,
):
    """:func:`integrate_batch` in one thread. For many short runs (the stability check's perturbed
    states): it compiles in a fraction of the parallel version's time, which a first ``simulate()``
    (it checks stability) would otherwise pay."""
    for b in range(C.shape[0]):
        counts[b] = integrate(
            idpd,
            fuzzy,
            C[b],
            PP[b],
            motor,
            friction,
            spastic,
            stiction,
            X[b],
            MEM[b],
            ref,
            dist,
            noise,
            dt,
            n_steps,
            ctrl_every,
            record_every,
            include_end,
            limits,
            out_x[b],
            out_tau[b],
            out_aux[b],
            out_ref[b],
            status[b],
        )


kernel_cache.depends_on(globals(), vecmath)
