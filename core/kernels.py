"""Compiled numerical kernels: dynamics, friction, controllers and the RK4 loop.

Everything here is a free function over flat ``float64`` vectors (the
Pinocchio model/data split: parameters are packed once by :mod:`core.params`
and :mod:`core.control`, the kernels only compute). The Python classes in
:mod:`core.dynamics`, :mod:`core.control` and :mod:`core.simulate` are thin
wrappers; the single-run loop and the batch loop call the same
:func:`integrate`, so a batch equals a loop of single runs bit for bit.

Packed body vector ``p`` (:meth:`core.params.LegParams.pack`)::

    p[0:3] m   p[3:6] L   p[6:9] a   p[9:12] I (centroidal)   p[12] g   p[13:16] rotor

State vector ``x``: ``q[0:3] qd[3:6] current[6:9] theta[9:]`` (theta = the
adaptive controller's parameters, when it has any).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

CGPD_KIND = 0
IDPD_KIND = 1
FUZZY_KIND = 2

#: Offsets in the packed controller vector (see :mod:`core.control`).
C_KP = 0
C_KD = 9
C_BODY = 18
C_FUZZY = 34
#: Fuzzy block layout, relative to C_FUZZY.
F_LAMBDA, F_KD, F_W, F_PHI, F_GAMMA, F_SIGMA, F_THMAX, F_FF, F_NQ, F_NV, F_WQ, F_WV, F_CENTRES = (
    0, 3, 6, 9, 12, 15, 18, 21, 22, 23, 24, 25, 26)

#: Offsets in the packed plant vector (see :mod:`core.plant`).
P_BODY = 0
P_HAS_FRICTION = 16
P_FRICTION = 17      # Fs Fc b vs eps (15)
P_HAS_MOTOR = 32
P_MOTOR = 33         # Km Ke Lm Rm Kg vmax imax kc (24)
P_SPASTIC = 57       # gain (3), threshold velocity (3)
P_ENC_RES = 63       # encoder resolution [rad] (3), 0 = ideal
P_VEL_TAU = 66       # velocity-estimate filter time constant [s]
PLANT_SIZE = 67

N_RECORD = 7  # q, qd, tau_cmd, tau_joint, current, voltage per record + theta norm


@njit(cache=True, inline='always', error_model='numpy')
def inertia_coefficients(p, o):
    """The six inertia constants of the closed form, from the body parameters at ``p[o:o + 16]``:

    A = I1 + m1 a1² + (m2 + m3) L1²,  B = I2 + m2 a2² + m3 L2²,  Cc = I3 + m3 a3²,
    D = (m2 a2 + m3 L2) L1,  E = m3 a3 L1,  F = m3 a3 L2,
    so that, e.g., M33 = Cc, M23 = Cc + F cos θ3, M11 = A + B + Cc + 2(D c2 + E c23 + F c3).
    """
    m1, m2, m3 = p[o], p[o + 1], p[o + 2]
    L1, L2 = p[o + 3], p[o + 4]
    a1, a2, a3 = p[o + 6], p[o + 7], p[o + 8]
    A = p[o + 9] + m1 * a1 * a1 + (m2 + m3) * L1 * L1
    B = p[o + 10] + m2 * a2 * a2 + m3 * L2 * L2
    Cc = p[o + 11] + m3 * a3 * a3
    return A, B, Cc, (m2 * a2 + m3 * L2) * L1, m3 * a3 * L1, m3 * a3 * L2


@njit(cache=True, error_model='numpy')
def mass_matrix(p, q, M):
    """Joint-space inertia matrix M(q) of Eq. (1), written into ``M`` (3x3)."""
    body_terms(p, 0, q[0], q[1], q[2], 0.0, 0.0, 0.0, M, np.empty(3), np.empty(3))


@njit(cache=True, error_model='numpy')
def coriolis_vector(p, q, qd, V):
    """Velocity coupling V(q, qd) = C(q, qd) qd of Eq. (1), into ``V`` (closed form)."""
    body_terms(p, 0, q[0], q[1], q[2], qd[0], qd[1], qd[2], np.empty((3, 3)), V, np.empty(3))


@njit(cache=True, error_model='numpy')
def gravity_vector(p, q, G):
    """Gravity torques G(q) of Eq. (1) into ``G``; gravity along -y, theta1 from +x."""
    body_terms(p, 0, q[0], q[1], q[2], 0.0, 0.0, 0.0, np.empty((3, 3)), np.empty(3), G)


@njit(cache=True, error_model='numpy')
def coriolis_matrix(p, q, qd, C):
    """Christoffel-form C(q, qd) of Eq. (6) into ``C``: C_ij = sum_k c_ijk qd_k.

    c_ijk = (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) / 2, so that dM/dt - 2C is
    skew-symmetric (the property used in Eq. (9)). Built from the derivatives
    of M, independently of the closed form of V used in the simulation (the
    tests check C qd = V).
    """
    _, _, _, D, E, F = inertia_coefficients(p, 0)
    s2 = math.sin(q[1])
    s3 = math.sin(q[2])
    s23 = math.sin(q[1] + q[2])
    # dM/dq2 (index 1) and dM/dq3 (index 2); M does not depend on q1.
    d = np.zeros((3, 3, 3))
    d[1, 0, 0] = -2.0 * (D * s2 + E * s23)
    d[1, 0, 1] = -(D * s2 + E * s23)
    d[1, 0, 2] = -E * s23
    d[2, 0, 0] = -2.0 * (E * s23 + F * s3)
    d[2, 0, 1] = -(E * s23) - 2.0 * F * s3
    d[2, 0, 2] = -(E * s23 + F * s3)
    d[2, 1, 1] = -2.0 * F * s3
    d[2, 1, 2] = -F * s3
    for k in range(1, 3):
        d[k, 1, 0] = d[k, 0, 1]
        d[k, 2, 0] = d[k, 0, 2]
        d[k, 2, 1] = d[k, 1, 2]
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += 0.5 * (d[k, i, j] + d[j, i, k] - d[i, j, k]) * qd[k]
            C[i, j] = acc


_INV6, _INV12, _INV20, _INV30, _INV42, _INV56, _INV72 = (1 / 6, 1 / 12, 1 / 20, 1 / 30, 1 / 42, 1 / 56, 1 / 72)


@njit(cache=True, inline='always', error_model='numpy')
def sincos_near(c0, s0, d):
    """cos and sin of (a + d) from c0 = cos a, s0 = sin a.

    For |d| <= 0.02 rad the increments use their Taylor series to the d^9
    term (truncation < 1e-23) and the angle-addition formulas, so the result
    equals cos/sin to rounding; larger d falls back to ``math``. RK4's stage
    states differ from the step's start by q̇·dt/2 ≈ 1e-4 rad, so the loop
    needs the transcendental functions once per step instead of once per stage.
    """
    if abs(d) <= 0.02:
        d2 = d * d
        # Horner form with reciprocal constants (multiplications, no division latency).
        cd = 1.0 - 0.5 * d2 * (1.0 - d2 * _INV12 * (1.0 - d2 * _INV30 * (1.0 - d2 * _INV56)))
        sd = d * (1.0 - d2 * _INV6 * (1.0 - d2 * _INV20 * (1.0 - d2 * _INV42 * (1.0 - d2 * _INV72))))
    else:
        cd = math.cos(d)
        sd = math.sin(d)
    return c0 * cd - s0 * sd, s0 * cd + c0 * sd


@njit(cache=True, inline='always', error_model='numpy')
def trig(q1, q2, q3, tr):
    """tr = [cos q1, sin q1, cos q2, sin q2, cos q3, sin q3]."""
    tr[0] = math.cos(q1)
    tr[1] = math.sin(q1)
    tr[2] = math.cos(q2)
    tr[3] = math.sin(q2)
    tr[4] = math.cos(q3)
    tr[5] = math.sin(q3)


@njit(cache=True, inline='always', error_model='numpy')
def body_terms_trig(p, o, tr, w1, w2, w3, M, V, G):
    """M(q), V(q, qd) and G(q) at once from the joint angles' cosines and sines ``tr``
    (see :func:`trig`); body parameters at ``p[o:o + 16]``. The hot path."""
    A, B, Cc, D, E, F = inertia_coefficients(p, o)
    c1, s1, c2, s2, c3, s3 = tr[0], tr[1], tr[2], tr[3], tr[4], tr[5]
    c23 = c2 * c3 - s2 * s3
    s23 = s2 * c3 + c2 * s3
    M[2, 2] = Cc + p[o + 15]
    M[1, 2] = Cc + F * c3
    M[0, 2] = Cc + E * c23 + F * c3
    M[1, 1] = B + Cc + 2.0 * F * c3 + p[o + 14]
    M[0, 1] = B + Cc + D * c2 + E * c23 + 2.0 * F * c3
    M[0, 0] = A + B + Cc + 2.0 * (D * c2 + E * c23 + F * c3) + p[o + 13]
    M[1, 0] = M[0, 1]
    M[2, 0] = M[0, 2]
    M[2, 1] = M[1, 2]
    # V = C(q, qd) qd in closed form: sum_jk (dM_ij/dq_k - dM_jk/dq_i / 2) qd_j qd_k (Eq. 6).
    w12 = w1 + w2
    V[0] = -(D * s2 * w2 * (2.0 * w1 + w2)
             + E * s23 * (2.0 * w1 * w2 + 2.0 * w1 * w3 + w2 * w2 + 2.0 * w2 * w3 + w3 * w3)
             + F * s3 * w3 * (2.0 * w1 + 2.0 * w2 + w3))
    V[1] = (D * s2 + E * s23) * w1 * w1 - F * s3 * w3 * (2.0 * w1 + 2.0 * w2 + w3)
    V[2] = E * s23 * w1 * w1 + F * s3 * w12 * w12
    gravity_trig(p, o, tr, G)


@njit(cache=True, error_model='numpy')
def body_terms(p, o, q1, q2, q3, w1, w2, w3, M, V, G):
    """M, V and G at (q, qd) (:func:`body_terms_trig` after :func:`trig`); equal to
    :func:`mass_matrix`, :func:`coriolis_vector` and :func:`gravity_vector` (tested)."""
    tr = np.empty(6)
    trig(q1, q2, q3, tr)
    body_terms_trig(p, o, tr, w1, w2, w3, M, V, G)


@njit(cache=True, inline='always', error_model='numpy')
def gravity_trig(p, o, tr, G):
    """G(q) of Eq. (1) from ``tr`` (see :func:`trig`), body parameters at ``p[o:o + 16]``."""
    m1, m2, m3 = p[o], p[o + 1], p[o + 2]
    L1, L2 = p[o + 3], p[o + 4]
    a1, a2, a3 = p[o + 6], p[o + 7], p[o + 8]
    g = p[o + 12]
    c1, s1, c2, s2, c3, s3 = tr[0], tr[1], tr[2], tr[3], tr[4], tr[5]
    c12 = c1 * c2 - s1 * s2
    s12 = s1 * c2 + c1 * s2
    g3 = g * m3 * a3 * (c12 * c3 - s12 * s3)
    g2 = g * (m2 * a2 + m3 * L2) * c12 + g3
    G[0] = g * (m1 * a1 + (m2 + m3) * L1) * c1 + g2
    G[1] = g2
    G[2] = g3


@njit(cache=True, inline='always', error_model='numpy')
def solve3(M, b, out):
    """Solve the symmetric 3x3 system M out = b by the adjugate (one division).

    Cheaper on the hot path than a Cholesky factorisation (whose square roots
    and divisions form a serial latency chain); M is well conditioned here
    (a positive-definite inertia matrix), and the tests compare it with numpy.
    """
    a00, a01, a02 = M[0, 0], M[0, 1], M[0, 2]
    a11, a12, a22 = M[1, 1], M[1, 2], M[2, 2]
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    inv_det = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
    b0, b1, b2 = b[0], b[1], b[2]
    out[0] = (c00 * b0 + c01 * b1 + c02 * b2) * inv_det
    out[1] = (c01 * b0 + c11 * b1 + c12 * b2) * inv_det
    out[2] = (c02 * b0 + c12 * b1 + c22 * b2) * inv_det


@njit(cache=True, inline='always', error_model='numpy')
def friction_at(fp, o, i, v):
    """Smoothed Stribeck friction torque of joint ``i`` at velocity ``v``
    (see :class:`core.params.FrictionParams`); parameters at ``fp[o:o + 15]``."""
    r = v / fp[o + 9 + i]
    Fs = fp[o + i]
    Fc = fp[o + 3 + i]
    return (Fc + (Fs - Fc) * math.exp(-r * r)) * math.tanh(v / fp[o + 12 + i]) + fp[o + 6 + i] * v


@njit(cache=True, error_model='numpy')
def scratch(n_theta):
    """Scratch buffers (allocated once per run): two 3x3 matrices, 12 rows of 3, fuzzy space."""
    return np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((12, 3)), np.zeros(16 + max(n_theta, 1))


@njit(cache=True, inline='always', error_model='numpy')
def control_law(idpd, fuzzy, c, qm, tr, ref, h, th, toff, tau, dth, doff, M, Cm, wv, wf):
    """Torque of the controller at the measured state ``qm = [q, qd]``.

    The law is chosen by type: ``idpd`` / ``fuzzy`` are ``None`` or an array
    (flag); both ``None`` is CGPD. numba compiles one specialisation per law.

    CGPD, Eq. (11):  tau = G^(q) + Kp e - Kd qd
    IDPD, Eqs. (12), (14):  tau = M^(q)(qdd_d + Kp e + Kd de) + V^(q, qd) + G^(q)
    Adaptive fuzzy (see :class:`core.control.AdaptiveFuzzy`):
        s = de + Lambda e;  tau = [ff] + F^(x | theta) + K_D s + W tanh(s / phi)
        dtheta_i = Gamma_i (s_i xi(x_i) - sigma_i theta_i), with projection.
    with e = q_d - q, de = qd_d - qd and the reference ``ref[h] = [q_d, qd_d, qdd_d]``.
    ``tr`` holds the cosines and sines of q (:func:`trig`). theta is read from
    ``th[toff:]`` and its rate written to ``dth[doff:]`` (the adaptive law only). ``M``, ``Cm``, ``wv``, ``wf`` are scratch space.
    """
    for i in range(3):
        wv[0, i] = ref[h, i] - qm[i]           # e
        wv[1, i] = ref[h, 3 + i] - qm[3 + i]   # de
    if fuzzy is not None:
        _fuzzy_law(c, qm, tr, ref, h, th, toff, tau, dth, doff, M, Cm, wv, wf)
    elif idpd is not None:
        _idpd_law(c, qm, tr, ref, h, th, toff, tau, dth, doff, M, Cm, wv, wf)
    else:
        _cgpd_law(c, qm, tr, ref, h, th, toff, tau, dth, doff, M, Cm, wv, wf)


@njit(cache=True, error_model='numpy')
def _cgpd_law(c, qm, tr, ref, h, th, toff, tau, dth, doff, M, Cm, wv, wf):
    """Eq. (11) (see :func:`control_law`); wv[0] holds e."""
    gravity_trig(c, C_BODY, tr, wv[2])
    for i in range(3):
        acc = wv[2, i]
        for j in range(3):
            acc += c[C_KP + 3 * i + j] * wv[0, j] - c[C_KD + 3 * i + j] * qm[3 + j]
        tau[i] = acc


@njit(cache=True, error_model='numpy')
def _idpd_law(c, qm, tr, ref, h, th, toff, tau, dth, doff, M, Cm, wv, wf):
    """Eqs. (12), (14) (see :func:`control_law`); wv[0], wv[1] hold e, de."""
    body_terms_trig(c, C_BODY, tr, qm[3], qm[4], qm[5], M, wv[3], wv[2])
    for i in range(3):
        acc = ref[h, 6 + i]
        for j in range(3):
            acc += c[C_KP + 3 * i + j] * wv[0, j] + c[C_KD + 3 * i + j] * wv[1, j]
        wv[4, i] = acc
    for i in range(3):
        acc = wv[3, i] + wv[2, i]
        for j in range(3):
            acc += M[i, j] * wv[4, j]
        tau[i] = acc


@njit(cache=True, error_model='numpy')
def _fuzzy_law(c, qm, tr, ref, h, th, toff, tau, dth, doff, M, Cm, wv, wf):
    """Adaptive fuzzy law (see :func:`control_law` and :mod:`core.control.fuzzy`)."""
    f = C_FUZZY
    nq = int(c[f + F_NQ])
    nv = int(c[f + F_NV])
    nr = nq * nv
    wq = c[f + F_WQ]
    width_v = c[f + F_WV]
    cen = f + F_CENTRES
    for i in range(3):
        wv[5, i] = wv[1, i] + c[f + F_LAMBDA + i] * wv[0, i]   # s
    if c[f + F_FF] > 0.5:
        # Nominal-model feed-forward: M^(qdd_d + L de) + C^(q, qd)(qd_d + L e) + G^
        body_terms_trig(c, C_BODY, tr, qm[3], qm[4], qm[5], M, wv[3], wv[2])
        coriolis_matrix(c[C_BODY:C_BODY + 16], qm[0:3], qm[3:6], Cm)
        for i in range(3):
            wv[6, i] = ref[h, 6 + i] + c[f + F_LAMBDA + i] * wv[1, i]
            wv[7, i] = ref[h, 3 + i] + c[f + F_LAMBDA + i] * wv[0, i]
        for i in range(3):
            acc = wv[2, i]
            for j in range(3):
                acc += M[i, j] * wv[6, j] + Cm[i, j] * wv[7, j]
            tau[i] = acc
    else:
        for i in range(3):
            tau[i] = 0.0
    for i in range(3):
        for a_ in range(nq):
            z = (qm[i] - c[cen + a_]) / wq
            wf[a_] = math.exp(-0.5 * z * z)
        for b_ in range(nv):
            z = (qm[3 + i] - c[cen + nq + b_]) / width_v
            wf[nq + b_] = math.exp(-0.5 * z * z)
        total = 0.0
        x0 = nq + nv
        for a_ in range(nq):
            for b_ in range(nv):
                w = wf[a_] * wf[nq + b_]       # product inference
                wf[x0 + a_ * nv + b_] = w
                total += w
        fhat = 0.0
        base = i * nr
        si = wv[5, i]
        gam = c[f + F_GAMMA + i]
        sig = c[f + F_SIGMA + i]
        thmax = c[f + F_THMAX + i]
        for r in range(nr):
            xi = wf[x0 + r] / total          # centre-average defuzzification
            t_ = th[toff + base + r]
            fhat += t_ * xi
            d = gam * (si * xi - sig * t_)
            # Projection: do not let a component leave [-thmax, thmax].
            if (t_ >= thmax and d > 0.0) or (t_ <= -thmax and d < 0.0):
                d = 0.0
            dth[doff + base + r] = d
        tau[i] += fhat + c[f + F_KD + i] * si + c[f + F_W + i] * math.tanh(si / c[f + F_PHI + i])


@njit(cache=True, error_model='numpy')
def plant_derivative(pp, motor, friction, spastic, x, tr, tau_cmd, dist, hd, dx, aux, M, wv):
    """Time derivative of the plant state (rigid body + optional motors).

    Rigid body, Eq. (1): M(q) qdd + V(q, qd) + G(q) = tau_joint - tau_friction - tau_spastic + tau_ext
    with tau_ext = ``dist[hd]``. Motor drive (when modelled):
    i_ref = clip(tau_cmd / (Kg Km), +-i_max), u = clip(Rm i_ref + Ke Kg qd + kc (i_ref - i), +-v_max),
    Lm di/dt = u - Rm i - Ke Kg qd, tau_joint = Kg Km i. ``aux`` receives [tau_joint(3), voltage(3)].

    ``tr`` holds the cosines and sines of q (:func:`trig`).
    ``motor``, ``friction`` and ``spastic`` are ``None`` when that part is not
    modelled (numba then compiles the branch away: a disabled part costs
    nothing) and any array (the flag) when it is; its parameters are read from ``pp``.
    """
    if motor is not None:
        mo = P_MOTOR
        for i in range(3):
            Km = pp[mo + i]
            Ke = pp[mo + 3 + i]
            Lm = pp[mo + 6 + i]
            Rm = pp[mo + 9 + i]
            Kg = pp[mo + 12 + i]
            vmax = pp[mo + 15 + i]
            imax = pp[mo + 18 + i]
            kc = pp[mo + 21 + i]
            cur = x[6 + i]
            iref = tau_cmd[i] / (Kg * Km)
            iref = min(max(iref, -imax), imax)
            u = Rm * iref + Ke * Kg * x[3 + i] + kc * (iref - cur)
            u = min(max(u, -vmax), vmax)
            dx[6 + i] = (u - Rm * cur - Ke * Kg * x[3 + i]) / Lm
            aux[i] = Kg * Km * cur
            aux[3 + i] = u
    else:
        for i in range(3):
            dx[6 + i] = 0.0
            aux[i] = tau_cmd[i]
            aux[3 + i] = 0.0
    for i in range(3):
        wv[8, i] = aux[i] + dist[hd, i]
    if friction is not None:
        for i in range(3):
            wv[8, i] -= friction_at(pp, P_FRICTION, i, x[3 + i])
    if spastic is not None:
        for i in range(3):
            k = pp[P_SPASTIC + i]
            v = x[3 + i]
            excess = abs(v) - pp[P_SPASTIC + 3 + i]
            if excess > 0.0:
                wv[8, i] -= k * excess * (1.0 if v > 0.0 else -1.0)
    body_terms_trig(pp, P_BODY, tr, x[3], x[4], x[5], M, wv[3], wv[2])
    for i in range(3):
        wv[10, i] = wv[8, i] - wv[3, i] - wv[2, i]
    solve3(M, wv[10], wv[11])
    for i in range(3):
        dx[i] = x[3 + i]
        dx[3 + i] = wv[11, i]


@njit(cache=True, inline='always', error_model='numpy')
def _derivative(idpd, fuzzy, c, pp, motor, friction, spastic, x, xb, tb, ts, ref, dist, h, continuous, tau_hold,
                dx, tau_out, aux, qm, M, Cm, wv, wf):
    """Closed-loop derivative at the stage state ``x``; ``xb``/``tb`` are the step's
    start state and its trigonometry, from which ``ts`` (this stage's) is derived.
    In continuous mode the controller is evaluated here on the true state."""
    n = x.shape[0]
    for i in range(3):
        ts[2 * i], ts[2 * i + 1] = sincos_near(tb[2 * i], tb[2 * i + 1], x[i] - xb[i])
    if continuous:
        for i in range(6):
            qm[i] = x[i]
        control_law(idpd, fuzzy, c, qm, ts, ref, h, x, 9, tau_out, dx, 9, M, Cm, wv, wf)
    else:
        for i in range(3):
            tau_out[i] = tau_hold[i]
        for r in range(9, n):
            dx[r] = 0.0
    plant_derivative(pp, motor, friction, spastic, x, ts, tau_out, dist, h, dx, aux, M, wv)


@njit(cache=True, inline='always', error_model='numpy')
def _project_theta(c, x):
    """Projection of the fuzzy consequents onto the box |theta_ij| <= theta_max,i
    after each update (the rate-level projection alone lets one step overshoot)."""
    f = C_FUZZY
    nr = int(c[f + F_NQ]) * int(c[f + F_NV])
    for r in range(9, x.shape[0]):
        lim = c[f + F_THMAX + (r - 9) // nr]
        if x[r] > lim:
            x[r] = lim
        elif x[r] < -lim:
            x[r] = -lim


#: Trip codes written into ``status[0]`` by :func:`integrate`.
TRIP_NONE, TRIP_NONFINITE, TRIP_POSITION, TRIP_VELOCITY, TRIP_TORQUE, TRIP_TRACKING = 0, 1, 2, 3, 4, 5
#: Layout of the controller memory ``mem``: held torque, previous encoder reading,
#: velocity estimate, "initialised" flag.
MEM_SIZE = 10


@njit(cache=True, inline='always', error_model='numpy')
def _check_limits(limits, qm, tau, ref, h, status, step):
    """Per-step safety check of the measured state ``qm = [q, qd]``, torque and
    tracking error; limits = [q_min(3) q_max(3) qd_max(3) tau_max(3) e_max(3)]."""
    for i in range(3):
        if not (math.isfinite(qm[i]) and math.isfinite(qm[3 + i]) and math.isfinite(tau[i])):
            status[0] = TRIP_NONFINITE
            status[1] = i
            status[2] = step
            return True
    for i in range(3):
        code = TRIP_NONE
        if qm[i] < limits[i] or qm[i] > limits[3 + i]:
            code = TRIP_POSITION
        elif abs(qm[3 + i]) > limits[6 + i]:
            code = TRIP_VELOCITY
        elif abs(tau[i]) > limits[9 + i]:
            code = TRIP_TORQUE
        elif abs(ref[h, i] - qm[i]) > limits[12 + i]:
            code = TRIP_TRACKING
        if code != TRIP_NONE:
            status[0] = code
            status[1] = i
            status[2] = step
            return True
    return False


@njit(cache=True, error_model='numpy')
def integrate(idpd, fuzzy, c, pp, motor, friction, spastic, x, mem, ref, dist, noise, dt, n_steps, ctrl_every, record_every,
              include_end, limits, out_x, out_tau, out_aux, status):
    """Fixed-step RK4 over ``n_steps`` steps of ``dt``, advancing ``x`` and ``mem`` in place.

    ``ref`` (2 n_steps + 1, 9) and ``dist`` (2 n_steps + 1, 3) are sampled on the
    half-step grid t = k dt / 2 of this call. ``ctrl_every = 0`` evaluates the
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
    ``out_tau`` (commanded torque) and ``out_aux`` (joint torque, motor voltage).
    Returns the number of records written.
    """
    n = x.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    xt = np.empty(n)
    tau = np.zeros(3)
    tau_hold = np.zeros(3)
    aux = np.zeros(6)
    dtheta = np.zeros(max(n - 9, 1))
    qm = np.zeros(6)
    M, Cm, wv, wf = scratch(n - 9)
    tb = np.zeros(6)
    ts = np.zeros(6)
    tm = np.zeros(6)
    continuous = ctrl_every == 0
    Ts = dt * ctrl_every
    vtau = pp[P_VEL_TAU]
    for i in range(3):
        tau_hold[i] = mem[i]
    rec = 0
    status[0] = TRIP_NONE
    for step in range(n_steps + 1):
        h = 2 * step
        is_ctrl = continuous or step % ctrl_every == 0
        if step == n_steps and not include_end:
            break
        if not continuous and is_ctrl:
            for i in range(3):
                y = x[i] + noise[step, i]
                res = pp[P_ENC_RES + i]
                if res > 0.0 and math.isfinite(y):  # a NaN/inf reading must stay non-finite (floor would garble it)
                    y = res * math.floor(y / res + 0.5)
                qm[i] = y
            if mem[9] < 0.5:
                for i in range(3):
                    mem[3 + i] = qm[i]
                    mem[6 + i] = x[3 + i]
                mem[9] = 1.0
            else:
                alpha = Ts / (vtau + Ts)
                for i in range(3):
                    mem[6 + i] += alpha * ((qm[i] - mem[3 + i]) / Ts - mem[6 + i])
                    mem[3 + i] = qm[i]
            for i in range(3):
                qm[3 + i] = mem[6 + i]
            trig(qm[0], qm[1], qm[2], tm)
            control_law(idpd, fuzzy, c, qm, tm, ref, h, x, 9, tau_hold, dtheta, 0, M, Cm, wv, wf)
            for i in range(3):
                mem[i] = tau_hold[i]
            for r in range(9, n):
                x[r] += Ts * dtheta[r - 9]
            if fuzzy is not None:
                _project_theta(c, x)
        trig(x[0], x[1], x[2], tb)
        _derivative(idpd, fuzzy, c, pp, motor, friction, spastic, x, x, tb, ts, ref, dist, h, continuous, tau_hold, k1, tau,
                    aux, qm, M, Cm, wv, wf)
        tripped = False
        if is_ctrl:
            # qm holds the measured state (continuous mode: the true state).
            tripped = _check_limits(limits, qm, tau, ref, h, status, step)
        if step % record_every == 0 or tripped:
            for r in range(n):
                out_x[rec, r] = x[r]
            for i in range(3):
                out_tau[rec, i] = tau[i]
            for i in range(6):
                out_aux[rec, i] = aux[i]
            rec += 1
        if tripped or step == n_steps:
            break
        for r in range(n):
            xt[r] = x[r] + 0.5 * dt * k1[r]
        _derivative(idpd, fuzzy, c, pp, motor, friction, spastic, xt, x, tb, ts, ref, dist, h + 1, continuous, tau_hold, k2,
                    tau, aux, qm, M, Cm, wv, wf)
        for r in range(n):
            xt[r] = x[r] + 0.5 * dt * k2[r]
        _derivative(idpd, fuzzy, c, pp, motor, friction, spastic, xt, x, tb, ts, ref, dist, h + 1, continuous, tau_hold, k3,
                    tau, aux, qm, M, Cm, wv, wf)
        for r in range(n):
            xt[r] = x[r] + dt * k3[r]
        _derivative(idpd, fuzzy, c, pp, motor, friction, spastic, xt, x, tb, ts, ref, dist, h + 2, continuous, tau_hold, k4,
                    tau, aux, qm, M, Cm, wv, wf)
        for r in range(n):
            x[r] += dt / 6.0 * (k1[r] + 2.0 * k2[r] + 2.0 * k3[r] + k4[r])
        if fuzzy is not None and continuous:
            _project_theta(c, x)
    return rec


@njit(cache=True, parallel=True, error_model='numpy')
def integrate_batch(idpd, fuzzy, C, PP, motor, friction, spastic, X, MEM, ref, dist, noise, dt, n_steps, ctrl_every, record_every,
                    include_end, limits, out_x, out_tau, out_aux, status, counts):
    """:func:`integrate` for each row of C (controllers), PP (plants), X (states), MEM."""
    for b in prange(C.shape[0]):
        counts[b] = integrate(idpd, fuzzy, C[b], PP[b], motor, friction, spastic, X[b], MEM[b], ref, dist, noise, dt, n_steps, ctrl_every,
                              record_every, include_end, limits, out_x[b], out_tau[b], out_aux[b], status[b])
