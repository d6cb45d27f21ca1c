"""Compiled loop of the therapy modes: the robot, the leg and a patient who takes part.

The same rigid body, drive, friction, spasticity and encoder as :func:`core.kernels.integrate`
(their inlined functions are reused), sampled control only (a robot that reads a torque sensor is
a sampled system), plus at every control instant:

1. the encoder read and the filtered velocity estimate (as :func:`core.kernels.integrate`);
2. the therapy-mode law :func:`hri_law` (:mod:`core.control.impedance`), minus its force feedback
   k_f on the torque sensor's reading of the previous instant and k_i on that reading's leaky integral
   (clipped, the anti-windup), held until the next instant;
3. the patient's voluntary torque (:mod:`core.active_patient`, with his trial-to-trial memory
   :mod:`core.motor_learning` when it is on), held likewise, acting on the joints beside the drive
   (an external torque of the rigid body);
4. the interaction torque, the torque the robot applies to the leg through the cuffs, from the
   leg's own equation of motion (the body splits exactly, :func:`core.plant.leg_segments`)::

       τ_int = M_l(q) q̈ + V_l(q, q̇) + G_l(q) - (τ_patient - τ_spastic)

   with q̈ the true acceleration at that instant; the torque sensor reads it (bias, noise,
   first-order bandwidth) and the model-based estimate computes it from the drive torque and the
   nominal robot model: τ̂_int = τ_drive - F̂(q̇̂) - Ĝ_r(q̂) - M̂_r(q̂) q̈̂ (q̈̂ a filtered difference
   of the velocity estimate; the drive torque is Kg Km i, or the command for an ideal source);
5. the per-repetition laws (assist-as-needed guidance, resistive load scale) at repetition ends, on
   the error and the load of the joints the exercise moves (the law's held joints are at full guidance);
6. the limits of :func:`core.kernels.integrate` and the interaction-torque limit on the sensor
   reading (trip code :data:`TRIP_INTERACTION`).

State beyond ``x`` (q, q̇, current) and ``mem`` (the encoder memory of :mod:`core.kernels`) is in
``ps`` (layout ``PS_*``), the delay line ``pbuf`` and the memory ``lrn``, so that a run split into calls
equals one call.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from core import active_patient, kernel_cache, kernels, motor_learning, vecmath
from core.active_patient import (
    PA_ATAU,
    PA_BH,
    PA_BODY,
    PA_CAP,
    PA_CC,
    PA_EFAT,
    PA_FAT,
    PA_FMIN,
    PA_ILIM,
    PA_KH,
    PA_KI,
    PA_LRN,
    PA_ND,
    PA_ON,
    PA_PATTERN,
    PA_SBIAS,
    PA_SNOISE,
    PA_STAU,
    PA_TBW,
    PA_TI,
    PA_TREC,
    PA_TVAR,
    PA_VAR,
)
from core.control import impedance
from core.control.impedance import (
    H_AAN,
    H_ANCHOR,
    H_BRES,
    H_EFF,
    H_FCAP,
    H_FF,
    H_FI,
    H_FL,
    H_FRIC,
    H_HELD,
    H_KRES,
    H_LEG,
    H_OPT,
    H_REP,
)
from core.kernels import (
    C_BODY,
    FMA,
    P_BODY,
    P_SPASTIC,
    TRIP_NONE,
    _axpy,
    _check_limits,
    _gain_row,
    _plant,
    body_constants,
    ext_row,
    grid_strides,
    gravity_terms,
    mass_terms,
    rk4_stage,
    sample_state,
    trig,
    trig_near,
    velocity_terms,
)
from core.motor_learning import feed_forward, learn

TRIP_INTERACTION = 6
#: Layout of ``ps``: patient torque (activation), fatigue F, variability v, sensor reading,
#: model-based estimate, acceleration estimate, guidance g, load scale λ, repetitions done,
#: per-repetition sums of e² and of the reading², samples, delay-line index, tracking intention b̂,
#: the force feedback's integral z of the reading.
PS_ACT, PS_FAT, PS_OU, PS_SENS, PS_EST, PS_ACC = 0, 3, 6, 9, 12, 15
PS_GUIDE, PS_LOAD, PS_REP, PS_ESUM, PS_TSUM, PS_N, PS_BUF, PS_INT = 18, 19, 20, 21, 24, 27, 28, 29
PS_FINT = 32
PS_SIZE = 35
#: Columns of the interaction record ``out_p``.
R_PATIENT, R_INT, R_SENS, R_EST, R_FAT, R_GUIDE, R_LOAD, R_REP = 0, 3, 6, 9, 12, 15, 16, 17
R_SIZE = 18


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _friction_hat(c, i, v):
    """The nominal friction F̂_c tanh(v / ε) + b̂ v of joint ``i`` the law compensates."""
    return c[H_FRIC + i] * math.tanh(v / c[H_FRIC + 6 + i]) + c[H_FRIC + 3 + i] * v


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def hri_law(c, kr, kl, tr, qm, ref, h, g, lam):
    """τ of :mod:`core.control.impedance` at the measured state ``qm`` = (q, q̇), guidance ``g``,
    load scale ``lam``; ``kr``/``kl`` the body constants of the nominal robot and leg."""
    e = (ref[h, 0] - qm[0], ref[h, 1] - qm[1], ref[h, 2] - qm[2])
    de = (ref[h, 3] - qm[3], ref[h, 4] - qm[4], ref[h, 5] - qm[5])
    Gr = gravity_terms(kr, tr)
    Gl = gravity_terms(kl, tr)
    ml = mass_terms(kl, tr)
    a0, a1, a2 = ref[h, 6], ref[h, 7], ref[h, 8]
    gc = c[H_OPT]
    r0, r1, r2 = gc * Gr[0], gc * Gr[1], gc * Gr[2]
    if c[H_OPT + 1] > 0.5:
        mr = mass_terms(kr, tr)
        r0 += mr[0] * a0 + mr[1] * a1 + mr[2] * a2
        r1 += mr[1] * a0 + mr[3] * a1 + mr[4] * a2
        r2 += mr[2] * a0 + mr[4] * a1 + mr[5] * a2
    if c[H_OPT + 2] > 0.5:
        r0 += _friction_hat(c, 0, qm[3])
        r1 += _friction_hat(c, 1, qm[4])
        r2 += _friction_hat(c, 2, qm[5])
    u0 = _gain_row(c, Gl[0] + ml[0] * a0 + ml[1] * a1 + ml[2] * a2, 0, e, de)
    u1 = _gain_row(c, Gl[1] + ml[1] * a0 + ml[3] * a1 + ml[4] * a2, 1, e, de)
    u2 = _gain_row(c, Gl[2] + ml[2] * a0 + ml[4] * a1 + ml[5] * a2, 2, e, de)
    l0 = c[H_KRES] * (qm[0] - c[H_ANCHOR]) + c[H_BRES] * qm[3]
    l1 = c[H_KRES + 1] * (qm[1] - c[H_ANCHOR + 1]) + c[H_BRES + 1] * qm[4]
    l2 = c[H_KRES + 2] * (qm[2] - c[H_ANCHOR + 2]) + c[H_BRES + 2] * qm[5]
    g0, g1, g2 = joint_guidance(c, g)
    return r0 + g0 * u0 - lam * l0, r1 + g1 * u1 - lam * l1, r2 + g2 * u2 - lam * l2


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def joint_guidance(c, g):
    """The guidance of each joint: ``g``, and 1 at the joints the law holds (``Impedance.held``)."""
    return (1.0 if c[H_HELD] > 0.5 else g, 1.0 if c[H_HELD + 1] > 0.5 else g, 1.0 if c[H_HELD + 2] > 0.5 else g)


@njit(cache=True, error_model="numpy", fastmath=FMA)
def law_array(c, qm, ref_row, g, lam, tau):
    """:func:`hri_law` for Python callers, into ``tau``; ``ref_row`` = [q_d, q̇_d, q̈_d]."""
    ref = np.empty((1, 9))
    for r in range(9):
        ref[0, r] = ref_row[r]
    q = (qm[0], qm[1], qm[2], qm[3], qm[4], qm[5])
    tau[0], tau[1], tau[2] = hri_law(
        c, body_constants(c, C_BODY), body_constants(c, H_LEG), trig(qm[0], qm[1], qm[2]), q, ref, 0, g, lam
    )


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _patient(pat, kp, ps, pbuf, lrn, s, ref, h, pn, Ts, g, t, t_first, period):
    """The patient's voluntary torque at a control instant ``t`` (see :mod:`core.active_patient`): updates
    the delay line, variability, activation and fatigue in ``ps``/``pbuf`` and his trial-to-trial memory
    ``lrn`` (:mod:`core.motor_learning`; repetitions from ``t_first``, of ``period``); ``pn`` the row of
    unit normals; ``g`` the guidance of each joint (:func:`joint_guidance`)."""
    nd = int(pat[PA_ND])
    learning = pat[PA_LRN] > 0.5 and pat[PA_PATTERN] < 0.5
    idx = int(ps[PS_BUF])
    # the perceived (delayed) pose and error: the delay line holds (q, e, de) per sample
    if nd > 0:
        qd0, qd1, qd2 = pbuf[9 * idx], pbuf[9 * idx + 1], pbuf[9 * idx + 2]
    else:
        qd0, qd1, qd2 = s[0], s[1], s[2]
    trq = trig(qd0, qd1, qd2)
    Gp = gravity_terms(kp, trq)
    mp = mass_terms(kp, trq)
    a0, a1, a2 = ref[h, 6], ref[h, 7], ref[h, 8]
    ff = (
        (1.0 - g[0]) * (Gp[0] + mp[0] * a0 + mp[1] * a1 + mp[2] * a2),
        (1.0 - g[1]) * (Gp[1] + mp[1] * a0 + mp[3] * a1 + mp[4] * a2),
        (1.0 - g[2]) * (Gp[2] + mp[2] * a0 + mp[4] * a1 + mp[5] * a2),
    )
    a_b = Ts / (pat[PA_TBW] + Ts)
    a_v = math.exp(-Ts / pat[PA_TVAR])
    w_v = math.sqrt(1.0 - a_v * a_v)
    out0 = 0.0
    out1 = 0.0
    out2 = 0.0
    pe0, pe1, pe2 = 0.0, 0.0, 0.0
    pd0, pd1, pd2 = 0.0, 0.0, 0.0
    for i in range(3):
        e = ref[h, i] - s[i]
        de = ref[h, 3 + i] - s[3 + i]
        if nd > 0:
            ed = pbuf[9 * idx + 3 + i]
            ded = pbuf[9 * idx + 6 + i]
            pbuf[9 * idx + i] = s[i]
            pbuf[9 * idx + 3 + i] = e
            pbuf[9 * idx + 6 + i] = de
        else:
            ed = e
            ded = de
        cap = pat[PA_CAP + i]
        if pat[PA_FAT] > 0.5:
            cap *= ps[PS_FAT + i]
        if pat[PA_PATTERN] > 0.5:
            u = ff[i] - cap * math.tanh(ref[h, 3 + i] / 0.05)
        else:
            # the tracking intention: his internal model of a viscous load b̂ (N m s/rad), learnt from the
            # perceived error correlated with the plan's speed, within his strength
            vd = ref[h, 3 + i]
            b = ps[PS_INT + i] + Ts * (pat[PA_KI + i] * ed * vd - ps[PS_INT + i] / pat[PA_TI])
            b = min(max(b, -cap), cap)
            ps[PS_INT + i] = b
            u = ff[i] + pat[PA_KH + i] * ed + pat[PA_BH + i] * ded + b * vd
            if learning:
                u += feed_forward(lrn, i, t, t_first, period)
        if i == 0:
            pe0, pd0 = ed, ded
        elif i == 1:
            pe1, pd1 = ed, ded
        else:
            pe2, pd2 = ed, ded
        v = a_v * ps[PS_OU + i] + w_v * pn[3 + i]
        ps[PS_OU + i] = v
        u = min(max(u * (1.0 + pat[PA_VAR] * v), -cap), cap)
        ps[PS_ACT + i] += a_b * (u - ps[PS_ACT + i])
        # the muscles' own viscosity acts at once (no reflex delay, no activation lag)
        act = min(max(ps[PS_ACT + i] - pat[PA_CC + i] * s[3 + i], -cap), cap)
        if pat[PA_FAT] > 0.5:
            F = ps[PS_FAT + i]
            p = act * s[3 + i]
            dF = (1.0 - F) / pat[PA_TREC]
            if p > 0.0:
                dF -= F * p / pat[PA_EFAT + i]
            ps[PS_FAT + i] = max(F + Ts * dF, pat[PA_FMIN])
        if i == 0:
            out0 = act
        elif i == 1:
            out1 = act
        else:
            out2 = act
    if nd > 0:
        ps[PS_BUF] = (idx + 1) % nd
    if learning:
        # the error he perceives now happened one reaction delay ago: binned at the phase of then
        learn(lrn, pat, t - nd * Ts, t_first, period, (pe0, pe1, pe2), (pd0, pd1, pd2), (mp[0], mp[3], mp[5]))
    return out0, out1, out2


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _interaction(pp, spastic, kp, tr, s, qdd, tp):
    """τ_int = M_l q̈ + V_l + G_l - (τ_patient - τ_spastic): the torque the robot applies to the leg."""
    m = mass_terms(kp, tr)
    V = velocity_terms(kp, tr, s[3], s[4], s[5])
    G = gravity_terms(kp, tr)
    o0 = m[0] * qdd[0] + m[1] * qdd[1] + m[2] * qdd[2] + V[0] + G[0] - tp[0]
    o1 = m[1] * qdd[0] + m[3] * qdd[1] + m[4] * qdd[2] + V[1] + G[1] - tp[1]
    o2 = m[2] * qdd[0] + m[4] * qdd[1] + m[5] * qdd[2] + V[2] + G[2] - tp[2]
    if spastic is not None:
        o0 += _spastic_at(pp, 0, s[3])
        o1 += _spastic_at(pp, 1, s[4])
        o2 += _spastic_at(pp, 2, s[5])
    return o0, o1, o2


@njit(cache=True, inline="always", error_model="numpy", fastmath=FMA)
def _spastic_at(pp, i, v):
    """The spastic resistance of joint ``i`` at velocity ``v`` (as :func:`core.kernels._joint` applies it)."""
    excess = abs(v) - pp[P_SPASTIC + 3 + i]
    if excess > 0.0:
        return pp[P_SPASTIC + i] * excess * (1.0 if v > 0.0 else -1.0)
    return 0.0


@njit(cache=True, error_model="numpy", fastmath=FMA)
def integrate_hri(
    motor,
    friction,
    spastic,
    c,
    pp,
    pat,
    x,
    mem,
    ps,
    pbuf,
    lrn,
    ref,
    dist,
    noise,
    pnoise,
    dt,
    n_steps,
    ctrl_every,
    step0,
    record_every,
    include_end,
    limits,
    out_x,
    out_tau,
    out_aux,
    out_p,
    out_ref,
    status,
):
    """Fixed-step RK4 of the robot, leg and patient over ``n_steps`` steps (see the module docstring).

    As :func:`core.kernels.integrate` with sampled control (``ctrl_every >= 1``), plus: ``pat`` the
    packed patient and sensor (:meth:`core.active_patient.ActivePatient.pack`), ``ps`` and ``pbuf``
    their state, ``lrn`` his trial-to-trial memory (:func:`core.motor_learning.memory_size`), ``pnoise``
    (n_steps + 1, 6) unit normals (sensor noise, patient variability; one row = none), ``step0`` the
    absolute index of this call's first step (repetition boundaries are absolute times), ``out_p``
    (n_rec, :data:`R_SIZE`) the interaction records. Returns the records written.
    """
    n_rec = n_steps // record_every + 2
    if out_x.shape[0] < n_rec or out_p.shape[0] < n_rec or out_tau.shape[0] < n_rec or out_ref.shape[0] < n_rec:
        raise ValueError("integrate_hri: record buffers too small")
    if out_aux.shape[0] < n_rec or ref.shape[0] < 2 * n_steps + 1 or ctrl_every < 1:
        raise ValueError("integrate_hri: aux buffer, reference grid or control period invalid")
    if (dist.shape[0] != 1 and dist.shape[0] < 2 * n_steps + 1) or (
        noise.shape[0] != 1 and noise.shape[0] < n_steps + 1
    ):
        raise ValueError("integrate_hri: dist/noise shorter than the run")
    if (pnoise.shape[0] != 1 and pnoise.shape[0] < n_steps + 1) or pbuf.shape[0] < 9 * max(int(pat[PA_ND]), 1):
        raise ValueError("integrate_hri: patient noise or delay line too short")
    kb = body_constants(pp, P_BODY)
    kr = body_constants(c, C_BODY)
    kl = body_constants(c, H_LEG)
    kp = body_constants(pat, PA_BODY)
    Ts = dt * ctrl_every
    sixth = dt / 6.0
    a_s = Ts / (pat[PA_STAU] + Ts)
    a_a = Ts / (pat[PA_ATAU] + Ts)
    rho_f = 1.0 - Ts / c[H_FL]  # the force feedback integral's leak per control sample
    d_row, n_row = grid_strides(dist, noise)
    p_row = 1 if pnoise.shape[0] > 1 else 0
    on = pat[PA_ON] > 0.5
    t_first = c[H_REP]
    period = c[H_REP + 1]
    hold = (mem[0], mem[1], mem[2])
    tp = (ps[PS_ACT], ps[PS_ACT + 1], ps[PS_ACT + 2])
    s = (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8])
    zs = (0.0, 0.0, 0.0)
    qm = (x[0], x[1], x[2], x[3], x[4], x[5])
    rec = 0
    status[0] = TRIP_NONE
    for step in range(n_steps + 1):
        if step == n_steps and not include_end:
            break
        h = 2 * step
        is_ctrl = step % ctrl_every == 0
        if is_ctrl:
            first = mem[9] < 0.5
            v_old = (s[3], s[4], s[5]) if first else (mem[6], mem[7], mem[8])
            y, v = sample_state(
                pp, s, ext_row(noise, step * n_row), (mem[3], mem[4], mem[5]), (mem[6], mem[7], mem[8]), first, Ts
            )
            mem[3], mem[4], mem[5] = y
            mem[6], mem[7], mem[8] = v
            mem[9] = 1.0
            y0, y1, y2 = y
            qm = (y0, y1, y2, v[0], v[1], v[2])
            for i in range(3):
                ps[PS_ACC + i] += a_a * ((qm[3 + i] - v_old[i]) / Ts - ps[PS_ACC + i])
            trm = trig(y0, y1, y2)
            hold = hri_law(c, kr, kl, trm, qm, ref, h, ps[PS_GUIDE], ps[PS_LOAD])
            # force feedback on the torque sensor's reading (of the previous control instant), proportional
            # and on its leaky integral, whose torque is clipped (the anti-windup); then the integral steps
            hold = (
                hold[0] - c[H_FF] * ps[PS_SENS] - c[H_FI] * ps[PS_FINT],
                hold[1] - c[H_FF + 1] * ps[PS_SENS + 1] - c[H_FI + 1] * ps[PS_FINT + 1],
                hold[2] - c[H_FF + 2] * ps[PS_SENS + 2] - c[H_FI + 2] * ps[PS_FINT + 2],
            )
            for i in range(3):
                if c[H_FI + i] > 0.0:
                    zi = rho_f * ps[PS_FINT + i] + Ts * ps[PS_SENS + i]
                    cap = c[H_FCAP + i] / c[H_FI + i]
                    ps[PS_FINT + i] = min(max(zi, -cap), cap)
            mem[0], mem[1], mem[2] = hold
            if on:
                tp = _patient(
                    pat,
                    kp,
                    ps,
                    pbuf,
                    lrn,
                    s,
                    ref,
                    h,
                    pnoise[step * p_row],
                    Ts,
                    joint_guidance(c, ps[PS_GUIDE]),
                    (step0 + step) * dt,
                    c[H_REP],
                    c[H_REP + 1],
                )
        tb = trig(s[0], s[1], s[2])
        acc = s
        kj = s
        tripped = False
        for j in range(4):
            a_j, w_j, dh = rk4_stage(j, dt)
            hj = h + dh
            if j == 0:
                sj = s
                tr = tb
            else:
                sj = _axpy(a_j, kj, s)
                tr = trig_near(tb, a_j * kj[0], a_j * kj[1], a_j * kj[2])
            dr = hj * d_row
            ext = (dist[dr, 0] + tp[0], dist[dr, 1] + tp[1], dist[dr, 2] + tp[2])
            kj, aux, _z = _plant(None, pp, kb, motor, friction, spastic, None, sj, zs, tr, hold, ext)
            if j == 0:
                if is_ctrl:
                    ti = _interaction(pp, spastic, kp, tb, s, (kj[3], kj[4], kj[5]), tp)
                    pr = step * p_row
                    Gr = gravity_terms(kr, trm)
                    mr = mass_terms(kr, trm)
                    qa = (ps[PS_ACC], ps[PS_ACC + 1], ps[PS_ACC + 2])
                    mq = (
                        mr[0] * qa[0] + mr[1] * qa[1] + mr[2] * qa[2],
                        mr[1] * qa[0] + mr[3] * qa[1] + mr[4] * qa[2],
                        mr[2] * qa[0] + mr[4] * qa[1] + mr[5] * qa[2],
                    )
                    for i in range(3):
                        raw = ti[i] + pat[PA_SBIAS + i] + pat[PA_SNOISE + i] * pnoise[pr, i]
                        ps[PS_SENS + i] += a_s * (raw - ps[PS_SENS + i])
                        fr = _friction_hat(c, i, qm[3 + i]) if c[H_OPT + 2] > 0.5 else 0.0
                        ps[PS_EST + i] = aux[i] - fr - Gr[i] - mq[i]
                    tripped = _check_limits(limits, qm, hold, (ref[h, 0], ref[h, 1], ref[h, 2]), status, step)
                    if not tripped:
                        for i in range(3):
                            if abs(ps[PS_SENS + i]) > pat[PA_ILIM + i]:
                                status[0] = TRIP_INTERACTION
                                status[1] = i
                                status[2] = step
                                tripped = True
                                break
                    t_abs = (step0 + step) * dt
                    if t_abs >= t_first and not tripped:
                        for i in range(3):
                            if c[H_HELD + i] < 0.5:  # the repetition's error and load: the exercised joints
                                ps[PS_ESUM + i] += (ref[h, i] - qm[i]) ** 2
                                ps[PS_TSUM + i] += ps[PS_SENS + i] ** 2
                        ps[PS_N] += 1.0
                        if t_abs >= t_first + (ps[PS_REP] + 1.0) * period - 0.5 * Ts:
                            nn = max(ps[PS_N], 1.0)
                            e_rms = math.sqrt(max(ps[PS_ESUM], ps[PS_ESUM + 1], ps[PS_ESUM + 2]) / nn)
                            t_rms = math.sqrt(max(ps[PS_TSUM], ps[PS_TSUM + 1], ps[PS_TSUM + 2]) / nn)
                            if c[H_AAN] > 0.5:
                                gn = c[H_AAN + 1] * ps[PS_GUIDE] + c[H_AAN + 2] * e_rms
                                ps[PS_GUIDE] = min(max(gn, c[H_AAN + 3]), c[H_AAN + 4])
                            if c[H_EFF] > 0.5:
                                ln = ps[PS_LOAD] * (c[H_EFF + 1] / max(t_rms, 1e-6)) ** c[H_EFF + 2]
                                ps[PS_LOAD] = min(max(ln, c[H_EFF + 3]), c[H_EFF + 4])
                            ps[PS_REP] += 1.0
                            for i in range(3):
                                ps[PS_ESUM + i] = 0.0
                                ps[PS_TSUM + i] = 0.0
                            ps[PS_N] = 0.0
                if step % record_every == 0 or tripped:
                    for r in range(9):
                        out_x[rec, r] = s[r]
                    for i in range(3):
                        out_tau[rec, i] = hold[i]
                        out_aux[rec, i] = aux[i]
                        out_aux[rec, 3 + i] = aux[3 + i]
                        out_p[rec, R_PATIENT + i] = tp[i]
                        out_p[rec, R_SENS + i] = ps[PS_SENS + i]
                        out_p[rec, R_EST + i] = ps[PS_EST + i]
                        out_p[rec, R_FAT + i] = ps[PS_FAT + i]
                    ti2 = _interaction(pp, spastic, kp, tb, s, (kj[3], kj[4], kj[5]), tp)
                    out_p[rec, R_INT], out_p[rec, R_INT + 1], out_p[rec, R_INT + 2] = ti2
                    out_p[rec, R_GUIDE] = ps[PS_GUIDE]
                    out_p[rec, R_LOAD] = ps[PS_LOAD]
                    out_p[rec, R_REP] = ps[PS_REP]
                    for r in range(9):
                        out_ref[rec, r] = ref[h, r]
                    rec += 1
                if tripped or step == n_steps:
                    break
                acc = kj
            else:
                acc = _axpy(w_j, kj, acc)
        if tripped or step == n_steps:
            break
        s = _axpy(sixth, acc, s)
    for r in range(9):
        x[r] = s[r]
    return rec


kernel_cache.depends_on(globals(), kernels, vecmath, active_patient, impedance, motor_learning)
