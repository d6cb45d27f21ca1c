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


@njit(cache=True)
def mass_matrix(p, q, M):
    """Joint-space inertia matrix M(q) of Eq. (1), written into ``M`` (3x3)."""
    m1, m2, m3 = p[0], p[1], p[2]
    L1, L2 = p[3], p[4]
    a1, a2, a3 = p[6], p[7], p[8]
    I1, I2, I3 = p[9], p[10], p[11]
    A = I1 + m1 * a1 * a1 + (m2 + m3) * L1 * L1
    B = I2 + m2 * a2 * a2 + m3 * L2 * L2
    Cc = I3 + m3 * a3 * a3
    D = (m2 * a2 + m3 * L2) * L1
    E = m3 * a3 * L1
    F = m3 * a3 * L2
    c2 = math.cos(q[1])
    c3 = math.cos(q[2])
    c23 = math.cos(q[1] + q[2])
    M[2, 2] = Cc + p[15]
    M[1, 2] = Cc + F * c3
    M[0, 2] = Cc + E * c23 + F * c3
    M[1, 1] = B + Cc + 2.0 * F * c3 + p[14]
    M[0, 1] = B + Cc + D * c2 + E * c23 + 2.0 * F * c3
    M[0, 0] = A + B + Cc + 2.0 * (D * c2 + E * c23 + F * c3) + p[13]
    M[1, 0] = M[0, 1]
    M[2, 0] = M[0, 2]
    M[2, 1] = M[1, 2]


@njit(cache=True)
def coriolis_matrix(p, q, qd, C):
    """Christoffel-form C(q, qd) of Eq. (6) into ``C``: C_ij = sum_k c_ijk qd_k.

    c_ijk = (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) / 2, so that dM/dt - 2C is
    skew-symmetric (the property used in Eq. (9)).
    """
    m2, m3 = p[1], p[2]
    L1, L2 = p[3], p[4]
    a2, a3 = p[7], p[8]
    D = (m2 * a2 + m3 * L2) * L1
    E = m3 * a3 * L1
    F = m3 * a3 * L2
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


@njit(cache=True)
def coriolis_vector(p, q, qd, V):
    """Velocity coupling V(q, qd) = C(q, qd) qd of Eq. (1), into ``V`` (closed form)."""
    m2, m3 = p[1], p[2]
    L1, L2 = p[3], p[4]
    a2, a3 = p[7], p[8]
    D = (m2 * a2 + m3 * L2) * L1
    E = m3 * a3 * L1
    F = m3 * a3 * L2
    s2 = math.sin(q[1])
    s3 = math.sin(q[2])
    s23 = math.sin(q[1] + q[2])
    w1, w2, w3 = qd[0], qd[1], qd[2]
    # Closed form of sum_jk (dM_ij/dq_k - dM_jk/dq_i / 2) qd_j qd_k (checked against
    # coriolis_matrix(q, qd) @ qd in the tests).
    V[0] = -(D * s2 * w2 * (2.0 * w1 + w2)
             + E * s23 * (2.0 * w1 * w2 + 2.0 * w1 * w3 + w2 * w2 + 2.0 * w2 * w3 + w3 * w3)
             + F * s3 * w3 * (2.0 * w1 + 2.0 * w2 + w3))
    V[1] = (D * s2 + E * s23) * w1 * w1 - F * s3 * w3 * (2.0 * w1 + 2.0 * w2 + w3)
    V[2] = E * s23 * w1 * w1 + F * s3 * (w1 + w2) * (w1 + w2)


@njit(cache=True)
def gravity_vector(p, q, G):
    """Gravity torques G(q) of Eq. (1) into ``G``; gravity along -y, theta1 from +x."""
    m1, m2, m3 = p[0], p[1], p[2]
    L1, L2 = p[3], p[4]
    a1, a2, a3 = p[6], p[7], p[8]
    g = p[12]
    c1 = math.cos(q[0])
    c12 = math.cos(q[0] + q[1])
    c123 = math.cos(q[0] + q[1] + q[2])
    g3 = g * m3 * a3 * c123
    g2 = g * (m2 * a2 + m3 * L2) * c12 + g3
    G[0] = g * (m1 * a1 + (m2 + m3) * L1) * c1 + g2
    G[1] = g2
    G[2] = g3


@njit(cache=True)
def solve3(M, b, out):
    """Solve the symmetric positive-definite 3x3 system M out = b (Cholesky)."""
    l00 = math.sqrt(M[0, 0])
    l10 = M[1, 0] / l00
    l20 = M[2, 0] / l00
    l11 = math.sqrt(M[1, 1] - l10 * l10)
    l21 = (M[2, 1] - l20 * l10) / l11
    l22 = math.sqrt(M[2, 2] - l20 * l20 - l21 * l21)
    y0 = b[0] / l00
    y1 = (b[1] - l10 * y0) / l11
    y2 = (b[2] - l20 * y0 - l21 * y1) / l22
    out[2] = y2 / l22
    out[1] = (y1 - l21 * out[2]) / l11
    out[0] = (y0 - l10 * out[1] - l20 * out[2]) / l00


@njit(cache=True)
def friction_torque(fp, qd, out):
    """Smoothed Stribeck friction (see :class:`core.params.FrictionParams`) into ``out``."""
    for i in range(3):
        Fs = fp[i]
        Fc = fp[3 + i]
        b = fp[6 + i]
        vs = fp[9 + i]
        eps = fp[12 + i]
        v = qd[i]
        r = v / vs
        out[i] = (Fc + (Fs - Fc) * math.exp(-r * r)) * math.tanh(v / eps) + b * v


@njit(cache=True)
def _gaussians(x, centres, offset, n, width, out):
    for k in range(n):
        z = (x - centres[offset + k]) / width
        out[k] = math.exp(-0.5 * z * z)


@njit(cache=True)
def control_law(kind, c, q, qd, rq, rqd, rqdd, theta, tau, dtheta):
    """Torque of the controller ``kind`` at the measured state (q, qd).

    CGPD, Eq. (11):  tau = G^(q) + Kp e - Kd qd
    IDPD, Eqs. (12), (14):  tau = M^(q)(qdd_d + Kp e + Kd de) + V^(q, qd) + G^(q)
    Adaptive fuzzy (see :class:`core.control.AdaptiveFuzzy`):
        s = de + Lambda e;  tau = [ff] + F^(x | theta) + K_D s + W tanh(s / phi)
        dtheta_i = Gamma_i (s_i xi(x_i) - sigma_i theta_i), written into ``dtheta``.
    with e = q_d - q, de = qd_d - qd. ``theta`` and ``dtheta`` are empty for the PD laws.
    """
    e = np.empty(3)
    de = np.empty(3)
    for i in range(3):
        e[i] = rq[i] - q[i]
        de[i] = rqd[i] - qd[i]
    body = c[C_BODY:C_BODY + 16]
    G = np.empty(3)
    if kind == CGPD_KIND:
        gravity_vector(body, q, G)
        for i in range(3):
            acc = G[i]
            for j in range(3):
                acc += c[C_KP + 3 * i + j] * e[j] - c[C_KD + 3 * i + j] * qd[j]
            tau[i] = acc
    elif kind == IDPD_KIND:
        M = np.empty((3, 3))
        V = np.empty(3)
        mass_matrix(body, q, M)
        coriolis_vector(body, q, qd, V)
        gravity_vector(body, q, G)
        u = np.empty(3)
        for i in range(3):
            acc = rqdd[i]
            for j in range(3):
                acc += c[C_KP + 3 * i + j] * e[j] + c[C_KD + 3 * i + j] * de[j]
            u[i] = acc
        for i in range(3):
            acc = V[i] + G[i]
            for j in range(3):
                acc += M[i, j] * u[j]
            tau[i] = acc
    else:
        f = C_FUZZY
        nq = int(c[f + F_NQ])
        nv = int(c[f + F_NV])
        nr = nq * nv
        wq = c[f + F_WQ]
        wv = c[f + F_WV]
        cen = c[f + F_CENTRES:f + F_CENTRES + nq + nv]
        s = np.empty(3)
        for i in range(3):
            s[i] = de[i] + c[f + F_LAMBDA + i] * e[i]
        if c[f + F_FF] > 0.5:
            # Nominal-model feed-forward: M^(qdd_d + L de) + C^(q, qd)(qd_d + L e) + G^
            M = np.empty((3, 3))
            Cm = np.empty((3, 3))
            mass_matrix(body, q, M)
            coriolis_matrix(body, q, qd, Cm)
            gravity_vector(body, q, G)
            a = np.empty(3)
            v = np.empty(3)
            for i in range(3):
                a[i] = rqdd[i] + c[f + F_LAMBDA + i] * de[i]
                v[i] = rqd[i] + c[f + F_LAMBDA + i] * e[i]
            for i in range(3):
                acc = G[i]
                for j in range(3):
                    acc += M[i, j] * a[j] + Cm[i, j] * v[j]
                tau[i] = acc
        else:
            for i in range(3):
                tau[i] = 0.0
        muq = np.empty(nq)
        muv = np.empty(nv)
        xi = np.empty(nr)
        for i in range(3):
            _gaussians(q[i], cen, 0, nq, wq, muq)
            _gaussians(qd[i], cen, nq, nv, wv, muv)
            total = 0.0
            for a_ in range(nq):
                for b_ in range(nv):
                    w = muq[a_] * muv[b_]       # product inference
                    xi[a_ * nv + b_] = w
                    total += w
            fhat = 0.0
            base = i * nr
            gam = c[f + F_GAMMA + i]
            sig = c[f + F_SIGMA + i]
            thmax = c[f + F_THMAX + i]
            for r in range(nr):
                xi[r] /= total                  # centre-average defuzzification
                th = theta[base + r]
                fhat += th * xi[r]
                d = gam * (s[i] * xi[r] - sig * th)
                # Projection: do not let a component leave [-thmax, thmax].
                if (th >= thmax and d > 0.0) or (th <= -thmax and d < 0.0):
                    d = 0.0
                dtheta[base + r] = d
            tau[i] += fhat + c[f + F_KD + i] * s[i] + c[f + F_W + i] * math.tanh(s[i] / c[f + F_PHI + i])


@njit(cache=True)
def plant_derivative(pp, x, tau_cmd, dist, dx, aux):
    """Time derivative of the plant state (rigid body + optional motors).

    Rigid body, Eq. (1): M(q) qdd + V(q, qd) + G(q) = tau_joint - tau_friction - tau_spastic + tau_ext.
    Motor drive (when modelled): i_ref = clip(tau_cmd / (Kg Km), +-i_max),
    u = clip(Rm i_ref + Ke Kg qd + kc (i_ref - i), +-v_max),
    Lm di/dt = u - Rm i - Ke Kg qd, tau_joint = Kg Km i.
    ``aux`` receives [tau_joint(3), voltage(3)].
    """
    body = pp[P_BODY:P_BODY + 16]
    q = x[0:3]
    qd = x[3:6]
    net = np.empty(3)
    if pp[P_HAS_MOTOR] > 0.5:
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
            u = Rm * iref + Ke * Kg * qd[i] + kc * (iref - cur)
            u = min(max(u, -vmax), vmax)
            dx[6 + i] = (u - Rm * cur - Ke * Kg * qd[i]) / Lm
            aux[i] = Kg * Km * cur
            aux[3 + i] = u
    else:
        for i in range(3):
            dx[6 + i] = 0.0
            aux[i] = tau_cmd[i]
            aux[3 + i] = 0.0
    for i in range(3):
        net[i] = aux[i] + dist[i]
    if pp[P_HAS_FRICTION] > 0.5:
        fr = np.empty(3)
        friction_torque(pp[P_FRICTION:P_FRICTION + 15], qd, fr)
        for i in range(3):
            net[i] -= fr[i]
    for i in range(3):
        k = pp[P_SPASTIC + i]
        if k > 0.0:
            v = qd[i]
            excess = abs(v) - pp[P_SPASTIC + 3 + i]
            if excess > 0.0:
                net[i] -= k * excess * (1.0 if v > 0.0 else -1.0)
    M = np.empty((3, 3))
    V = np.empty(3)
    G = np.empty(3)
    mass_matrix(body, q, M)
    coriolis_vector(body, q, qd, V)
    gravity_vector(body, q, G)
    rhs = np.empty(3)
    for i in range(3):
        rhs[i] = net[i] - V[i] - G[i]
    qdd = np.empty(3)
    solve3(M, rhs, qdd)
    for i in range(3):
        dx[i] = qd[i]
        dx[3 + i] = qdd[i]


@njit(cache=True)
def _derivative(kind, c, pp, x, ref, dist, continuous, tau_hold, dx, tau_out, aux):
    """Closed-loop derivative: in continuous mode the controller is evaluated here."""
    n = x.shape[0]
    if continuous:
        control_law(kind, c, x[0:3], x[3:6], ref[0:3], ref[3:6], ref[6:9], x[9:n], tau_out, dx[9:n])
    else:
        for i in range(3):
            tau_out[i] = tau_hold[i]
        for r in range(9, n):
            dx[r] = 0.0
    plant_derivative(pp, x, tau_out, dist, dx, aux)


@njit(cache=True)
def integrate(kind, c, pp, x0, ref, dist, noise, dt, n_steps, ctrl_every, record_every,
              out_x, out_tau, out_aux):
    """Fixed-step RK4 over ``n_steps`` steps of ``dt``.

    ``ref`` (2 n_steps + 1, 9) and ``dist`` (2 n_steps + 1, 3) are sampled on the
    half-step grid t = k dt / 2. ``ctrl_every = 0`` evaluates the controller at
    every RK4 stage (continuous time, the paper's Simulink setting); ``ctrl_every
    = N`` samples it every N steps with zero-order hold, measuring the encoder
    (quantised, plus ``noise`` (n_steps + 1, 3)) and estimating velocity by a
    filtered backward difference. Records every ``record_every`` steps into
    ``out_x`` (state), ``out_tau`` (commanded torque) and ``out_aux`` (joint
    torque, voltage). Returns the number of records written; stops early (and
    returns a negative count) if the state becomes non-finite.
    """
    n = x0.shape[0]
    x = x0.copy()
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    xt = np.empty(n)
    tau = np.zeros(3)
    tau_hold = np.zeros(3)
    aux = np.zeros(6)
    dtheta = np.zeros(n - 9)
    continuous = ctrl_every == 0
    Ts = dt * ctrl_every
    qm = np.zeros(3)
    qm_prev = np.zeros(3)
    vel = np.zeros(3)
    res = pp[P_ENC_RES:P_ENC_RES + 3]
    vtau = pp[P_VEL_TAU]
    rec = 0
    for step in range(n_steps + 1):
        h = 2 * step
        if not continuous and step % ctrl_every == 0:
            for i in range(3):
                y = x[i] + noise[step, i]
                if res[i] > 0.0:
                    y = res[i] * math.floor(y / res[i] + 0.5)
                qm[i] = y
            if step == 0:
                for i in range(3):
                    qm_prev[i] = qm[i]
                    vel[i] = x[3 + i]
            else:
                alpha = Ts / (vtau + Ts)
                for i in range(3):
                    vel[i] += alpha * ((qm[i] - qm_prev[i]) / Ts - vel[i])
                    qm_prev[i] = qm[i]
            control_law(kind, c, qm, vel, ref[h, 0:3], ref[h, 3:6], ref[h, 6:9], x[9:n], tau_hold, dtheta)
            for r in range(9, n):
                x[r] += Ts * dtheta[r - 9]
        if step % record_every == 0:
            # Evaluate once at the record instant for the torque/aux outputs.
            _derivative(kind, c, pp, x, ref[h], dist[h], continuous, tau_hold, k1, tau, aux)
            for r in range(n):
                out_x[rec, r] = x[r]
            for i in range(3):
                out_tau[rec, i] = tau[i]
            for i in range(6):
                out_aux[rec, i] = aux[i]
            rec += 1
            computed_k1 = True
        else:
            computed_k1 = False
        if step == n_steps:
            break
        if not computed_k1:
            _derivative(kind, c, pp, x, ref[h], dist[h], continuous, tau_hold, k1, tau, aux)
        for r in range(n):
            xt[r] = x[r] + 0.5 * dt * k1[r]
        _derivative(kind, c, pp, xt, ref[h + 1], dist[h + 1], continuous, tau_hold, k2, tau, aux)
        for r in range(n):
            xt[r] = x[r] + 0.5 * dt * k2[r]
        _derivative(kind, c, pp, xt, ref[h + 1], dist[h + 1], continuous, tau_hold, k3, tau, aux)
        for r in range(n):
            xt[r] = x[r] + dt * k3[r]
        _derivative(kind, c, pp, xt, ref[h + 2], dist[h + 2], continuous, tau_hold, k4, tau, aux)
        finite = True
        for r in range(n):
            x[r] += dt / 6.0 * (k1[r] + 2.0 * k2[r] + 2.0 * k3[r] + k4[r])
            if not math.isfinite(x[r]):
                finite = False
        if not finite:
            return -rec
    return rec


@njit(cache=True, parallel=True)
def integrate_batch(kind, C, PP, X0, ref, dist, noise, dt, n_steps, ctrl_every, record_every,
                    out_x, out_tau, out_aux, counts):
    """:func:`integrate` for each row of C (controllers), PP (plants), X0 (initial states)."""
    for b in prange(C.shape[0]):
        counts[b] = integrate(kind, C[b], PP[b], X0[b], ref, dist, noise, dt, n_steps, ctrl_every,
                              record_every, out_x[b], out_tau[b], out_aux[b])
