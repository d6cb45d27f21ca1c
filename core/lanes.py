"""The SIMD batch: :func:`core.kernels.integrate` for ``LANES`` runs at once, one run per vector lane.

A batch's runs share the reference, the step, the control rate and the parts the
plant models; they differ in parameters and initial states. So the same
instructions apply to every run, and a loop over runs whose body is one RK4
stage of one run can become vector instructions, one run per lane, if nothing
in the body stops LLVM's loop vectoriser. This module arranges that:

* **Structure of arrays.** The runs of a group of ``LANES`` live in one block
  ``W`` (one per group), row-major with ``LANES`` columns: row ``R_S + r`` holds
  state component r of every run, ``R_P + k`` plant parameter k, ``R_C + k``
  controller parameter k, and so on. Lane ``l`` of row ``r`` is ``W[r * LANES + l]``:
  consecutive lanes are consecutive addresses, and, one block per group, the
  vectoriser proves the rows independent without run-time checks.
* **The same physics.** The loop body calls the scalar path's own inlined
  functions (:func:`core.kernels._stage`: the laws, the plant, the limits), with a
  lane's parameter vectors handed over as strided views (:func:`lane_row`, a view
  without the bounds clamping of a slice, whose address arithmetic LLVM can
  follow). Nothing of the controller or the plant is written twice.
* **No calls.** ``exp``, ``sin``, ``cos`` and ``tanh`` come from
  :mod:`core.vecmath` (the ``vec`` flag of the kernels), the limit check is
  branch-free (:func:`core.kernels.limit_code`), values shared by all lanes (the
  reference row, the disturbance, the encoder noise) are read before the lane loop,
  and what cannot vectorise (records, trips, the fuzzy rule loops) is in loops of
  its own.

What differs from the scalar path, and why results agree to ~1e-15 rad rather
than bit for bit: the vector ``exp`` / ``sin`` / ``cos`` / ``tanh`` are within
2 ulp of the C library's but not equal to them, the stage trigonometry is
computed directly instead of by :func:`core.kernels.sincos_near`, and LLVM may
fuse a different set of multiply-adds in the vector code. ``tests/core/test_lanes.py``
bounds the difference on every law, plant and control mode. The scalar path
(:func:`core.kernels.integrate`, ``engine="scalar"`` in
:func:`core.simulate.simulate_batch`) stays bit-identical to a single run.

The adaptive fuzzy law runs here too (same results), but its rule loops sit inside
the lane loop, so its stages are not vectorised: for the fuzzy law the lanes
give correctness, not speed.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange, types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array

from core import kernels as K
from core import kernel_cache, vecmath

#: Runs per group: 8 doubles = one AVX-512 register or two AVX2 registers (LLVM picks the width).
LANES = 8

# Row offsets in a group's block (times LANES for the element index).
R_S = 0  # state q, qd, current (9)
R_KJ = 9  # the previous RK4 stage's derivative (9)
R_ACC = 18  # the step's weighted sum of stage derivatives (9)
R_Z = 27  # LuGre bristle deflections (3)
R_KZ = 30  # their previous stage rate (3)
R_ACCZ = 33  # their weighted sum (3)
R_TAU = 36  # commanded torque at the step's first stage (3)
R_AUX = 39  # joint torque and voltage at the first stage (6)
R_HOLD = 45  # held torque (sampled control) (3)
R_ENC = 48  # previous encoder reading (3)
R_VEL = 51  # velocity estimate (3)
R_QM = 54  # measured state at the last control instant (6)
R_FIRST = 60  # 1 before the first control instant (the filter starts from the true velocity)
R_LIVE = 61  # 1 while the run goes on, 0 once it has tripped or ended
R_CODE = 62  # trip code found at this step's check (0 = none)
R_JOINT = 63  # the joint it concerns
R_KB = 64  # the plant's body constants (12, core.kernels.body_constants)
R_KC = 76  # the controller model's body constants (12)
R_P = 88  # packed plant (core.kernels.PLANT_SIZE)
R_C = R_P + K.PLANT_SIZE  # packed controller, then the adaptive parameters' rows (layout())


@njit(cache=True)
def layout(n_c: int, n_th: int) -> tuple[int, int, int, int, int, int]:
    """Rows (R_TH, R_THS, R_KTH, R_DTH, R_WF, total) after the controller's ``n_c`` rows: theta,
    theta at a stage, its rates at the four stages, its rate at a control instant, fuzzy scratch."""
    m = max(n_th, 1)
    r_th = R_C + n_c
    r_ths = r_th + m
    r_kth = r_ths + m
    r_dth = r_kth + 4 * m
    r_wf = r_dth + m
    return r_th, r_ths, r_kth, r_dth, r_wf, r_wf + 16 + m


@intrinsic
def lane_row(typingctx, arr, start, n, step):
    """``arr[start : start + n * step : step]`` as a 1-D view, without a slice's clamping of the bounds.

    A slice clamps its start and stop to the array (Python semantics), and those selects hide the
    address from LLVM's dependence analysis ("unsafe indirect dependence"), which then refuses to
    vectorise the loop around it. Here the address is plain arithmetic on ``start``; the caller
    guarantees the bounds (the blocks are sized by :func:`layout`).
    """
    view = types.Array(arr.dtype, 1, "A")

    def codegen(context, builder, signature, args):
        src, first, count, stride = args
        a = make_array(signature.args[0])(context, builder, src)
        out = make_array(view)(context, builder)
        size = context.get_constant(types.intp, context.get_abi_sizeof(context.get_data_type(arr.dtype)))
        populate_array(
            out,
            data=cgutils.gep(builder, a.data, first),
            shape=[count],
            strides=[builder.mul(stride, size)],
            itemsize=size,
            meminfo=None,
        )
        return out._getvalue()

    return view(arr, start, n, step), codegen


@njit(cache=True, inline="always", error_model="numpy")
def _get3(W, r, l):
    L = LANES
    return W[r * L + l], W[(r + 1) * L + l], W[(r + 2) * L + l]


@njit(cache=True, inline="always", error_model="numpy")
def _get6(W, r, l):
    L = LANES
    return (
        W[r * L + l],
        W[(r + 1) * L + l],
        W[(r + 2) * L + l],
        W[(r + 3) * L + l],
        W[(r + 4) * L + l],
        W[(r + 5) * L + l],
    )


@njit(cache=True, inline="always", error_model="numpy")
def _get9(W, r, l):
    L = LANES
    return (
        W[r * L + l],
        W[(r + 1) * L + l],
        W[(r + 2) * L + l],
        W[(r + 3) * L + l],
        W[(r + 4) * L + l],
        W[(r + 5) * L + l],
        W[(r + 6) * L + l],
        W[(r + 7) * L + l],
        W[(r + 8) * L + l],
    )


@njit(cache=True, inline="always", error_model="numpy")
def _get12(W, r, l):
    L = LANES
    return (
        W[r * L + l],
        W[(r + 1) * L + l],
        W[(r + 2) * L + l],
        W[(r + 3) * L + l],
        W[(r + 4) * L + l],
        W[(r + 5) * L + l],
        W[(r + 6) * L + l],
        W[(r + 7) * L + l],
        W[(r + 8) * L + l],
        W[(r + 9) * L + l],
        W[(r + 10) * L + l],
        W[(r + 11) * L + l],
    )


@njit(cache=True, inline="always", error_model="numpy")
def _put3(W, r, l, v):
    L = LANES
    W[r * L + l] = v[0]
    W[(r + 1) * L + l] = v[1]
    W[(r + 2) * L + l] = v[2]


@njit(cache=True, inline="always", error_model="numpy")
def _put9(W, r, l, v):
    L = LANES
    for k in range(9):
        W[(r + k) * L + l] = v[k]


@njit(cache=True, inline="always", error_model="numpy", fastmath=K.FMA)
def _trig(q1, q2, q3):
    """:func:`core.kernels.trig` from :func:`core.vecmath.sincos`."""
    s1, c1 = vecmath.sincos(q1)
    s2, c2 = vecmath.sincos(q2)
    s3, c3 = vecmath.sincos(q3)
    return c1, s1, c2, s2, c3, s3


@njit(cache=True, inline="always", error_model="numpy")
def _pick3(keep, new, old):
    """``new`` where ``keep``, else ``old`` (3-tuples; a select, not a branch)."""
    return (new[0] if keep else old[0], new[1] if keep else old[1], new[2] if keep else old[2])


@njit(cache=True, inline="always", error_model="numpy")
def _pick9(keep, new, old):
    return (
        new[0] if keep else old[0],
        new[1] if keep else old[1],
        new[2] if keep else old[2],
        new[3] if keep else old[3],
        new[4] if keep else old[4],
        new[5] if keep else old[5],
        new[6] if keep else old[6],
        new[7] if keep else old[7],
        new[8] if keep else old[8],
    )


@njit(cache=True, error_model="numpy", fastmath=K.FMA, _nrt=False)
def _group(
    vec,
    idpd,
    fuzzy,
    motor,
    friction,
    spastic,
    stiction,
    W,
    n_c,
    n_th,
    ref,
    dist,
    noise,
    dt,
    n_steps,
    ctrl_every,
    record_every,
    include_end,
    limits,
    b0,
    n_runs,
    out_x,
    out_tau,
    out_aux,
    out_ref,
    status,
    counts,
):
    """One group's ``LANES`` runs (block ``W``, runs ``b0 .. b0 + n_runs - 1`` of the output buffers):
    :func:`core.kernels._loop` with a lane loop inside every phase of a step. Same arguments and
    semantics; a run that trips stops there (its lane keeps computing but is no longer advanced)."""
    L = LANES
    r_th, r_ths, r_kth, r_dth, r_wf, _ = layout(n_c, n_th)
    m = max(n_th, 1)
    n_x = out_x.shape[2]
    continuous = ctrl_every == 0
    adapt_stages = continuous and fuzzy is not None
    Ts = dt * ctrl_every
    sixth = dt / 6.0
    d_row, n_row = K.grid_strides(dist, noise)
    a_row = out_aux.shape[1] > 0
    r_row = out_ref.shape[1] > 0
    for step in range(n_steps + 1):
        h = 2 * step
        is_ctrl = continuous or step % ctrl_every == 0
        if step == n_steps and not include_end:
            break
        if not continuous and is_ctrl:
            # The control instant: measure, evaluate the law, hold its torque (kernels._loop's first block).
            nz = K.ext_row(noise, step * n_row)
            rh = K.ref_row(ref, h)
            for l in range(L):
                live = W[R_LIVE * L + l] > 0.5
                pp = lane_row(W, R_P * L + l, K.PLANT_SIZE, L)
                c = lane_row(W, R_C * L + l, n_c, L)
                s = _get9(W, R_S, l)
                enc = _get3(W, R_ENC, l)
                vel = _get3(W, R_VEL, l)
                y, v = K.sample_state(pp, s, nz, enc, vel, W[R_FIRST * L + l] > 0.5, Ts)
                qm = (y[0], y[1], y[2], v[0], v[1], v[2])
                hold = K._law(
                    vec,
                    idpd,
                    fuzzy,
                    c,
                    _get12(W, R_KC, l),
                    _trig(y[0], y[1], y[2]),
                    qm,
                    rh,
                    lane_row(W, r_th * L + l, m, L),
                    0,
                    lane_row(W, r_dth * L + l, m, L),
                    0,
                    lane_row(W, r_wf * L + l, 16 + m, L),
                )
                _put3(W, R_ENC, l, _pick3(live, y, enc))
                _put3(W, R_VEL, l, _pick3(live, v, vel))
                _put3(W, R_HOLD, l, _pick3(live, hold, _get3(W, R_HOLD, l)))
                _put3(W, R_QM, l, _pick3(live, y, _get3(W, R_QM, l)))
                _put3(W, R_QM + 3, l, _pick3(live, v, _get3(W, R_QM + 3, l)))
                W[R_FIRST * L + l] = W[R_FIRST * L + l] if not live else 0.0
            for r in range(n_th):
                for l in range(L):
                    W[(r_th + r) * L + l] += (Ts * W[(r_dth + r) * L + l]) if W[R_LIVE * L + l] > 0.5 else 0.0
            if fuzzy is not None:
                for l in range(L):
                    K.project_theta(lane_row(W, R_C * L + l, n_c, L), lane_row(W, r_th * L + l, m, L), 0, n_th)
        # The four RK4 stages (see kernels._loop); the stage trigonometry directly, from core.vecmath.
        for j in range(4):
            a_j, w_j, dh = K.rk4_stage(j, dt)
            hj = h + dh
            rj = K.ref_row(ref, hj)
            ext = K.ext_row(dist, hj * d_row)
            if adapt_stages:
                for r in range(n_th):
                    for l in range(L):
                        th = W[(r_th + r) * L + l]
                        W[(r_ths + r) * L + l] = th if j == 0 else th + a_j * W[(r_kth + (j - 1) * m + r) * L + l]
            for l in range(L):
                s = _get9(W, R_S, l)
                sj = s if j == 0 else K._axpy(a_j, _get9(W, R_KJ, l), s)
                z = _get3(W, R_Z, l)
                zj = z
                if stiction is not None:
                    zj = z if j == 0 else K._axpy3(a_j, _get3(W, R_KZ, l), z)
                kj, tau, aux, kz = K._stage(
                    vec,
                    idpd,
                    fuzzy,
                    lane_row(W, R_C * L + l, n_c, L),
                    _get12(W, R_KC, l),
                    lane_row(W, R_P * L + l, K.PLANT_SIZE, L),
                    _get12(W, R_KB, l),
                    motor,
                    friction,
                    spastic,
                    stiction,
                    sj,
                    zj,
                    _trig(sj[0], sj[1], sj[2]),
                    rj,
                    ext,
                    continuous,
                    _get3(W, R_HOLD, l),
                    lane_row(W, r_ths * L + l, m, L),
                    0,
                    lane_row(W, r_kth * L + l, 4 * m, L),
                    j * m,
                    lane_row(W, r_wf * L + l, 16 + m, L),
                )
                _put9(W, R_KJ, l, kj)
                _put9(W, R_ACC, l, kj if j == 0 else K._axpy(w_j, kj, _get9(W, R_ACC, l)))
                if stiction is not None:
                    _put3(W, R_KZ, l, kz)
                    _put3(W, R_ACCZ, l, kz if j == 0 else K._axpy3(w_j, kz, _get3(W, R_ACCZ, l)))
                first = j == 0
                _put3(W, R_TAU, l, _pick3(first, tau, _get3(W, R_TAU, l)))
                _put3(W, R_AUX, l, _pick3(first, (aux[0], aux[1], aux[2]), _get3(W, R_AUX, l)))
                _put3(W, R_AUX + 3, l, _pick3(first, (aux[3], aux[4], aux[5]), _get3(W, R_AUX + 3, l)))
            if j > 0:
                continue
            # After the first stage: the limit check, then trips and records (kernels._loop's j == 0 block).
            trips = 0
            if is_ctrl:
                for l in range(L):
                    qm = _get6(W, R_S, l) if continuous else _get6(W, R_QM, l)
                    code, joint = K.limit_code(limits, qm, _get3(W, R_TAU, l), rj)
                    live = W[R_LIVE * L + l] > 0.5
                    W[R_CODE * L + l] = code if live else 0.0
                    W[R_JOINT * L + l] = joint
                    trips += code if live else 0
            if step % record_every == 0 or trips > 0 or step == n_steps:
                for l in range(n_runs):
                    if W[R_LIVE * L + l] < 0.5:
                        continue
                    b = b0 + l
                    code = int(W[R_CODE * L + l]) if is_ctrl else K.TRIP_NONE
                    tripped = code != K.TRIP_NONE
                    if tripped:
                        status[b, 0] = code
                        status[b, 1] = int(W[R_JOINT * L + l])
                        status[b, 2] = step
                    if step % record_every == 0 or tripped:
                        k = counts[b]
                        for r in range(9):
                            out_x[b, k, r] = W[(R_S + r) * L + l]
                        for r in range(n_th):
                            out_x[b, k, 9 + r] = W[(r_th + r) * L + l]
                        if stiction is not None:
                            for r in range(3):
                                out_x[b, k, n_x - 3 + r] = W[(R_Z + r) * L + l]
                        for i in range(3):
                            out_tau[b, k, i] = W[(R_TAU + i) * L + l]
                        if a_row:
                            for i in range(6):
                                out_aux[b, k, i] = W[(R_AUX + i) * L + l]
                        if r_row:
                            for i in range(9):
                                out_ref[b, k, i] = rj[i]
                        counts[b] = k + 1
                    if tripped or step == n_steps:
                        W[R_LIVE * L + l] = 0.0
            if step == n_steps:
                break
        if step == n_steps:
            break
        alive = 0
        for l in range(L):
            live = W[R_LIVE * L + l] > 0.5
            alive += 1 if live else 0
            s = _get9(W, R_S, l)
            _put9(W, R_S, l, _pick9(live, K._axpy(sixth, _get9(W, R_ACC, l), s), s))
            if stiction is not None:
                z = _get3(W, R_Z, l)
                _put3(W, R_Z, l, _pick3(live, K._axpy3(sixth, _get3(W, R_ACCZ, l), z), z))
        if adapt_stages:
            for r in range(n_th):
                for l in range(L):
                    k = r_kth + r
                    d = sixth * (
                        W[k * L + l] + 2.0 * W[(k + m) * L + l] + 2.0 * W[(k + 2 * m) * L + l] + W[(k + 3 * m) * L + l]
                    )
                    W[(r_th + r) * L + l] += d if W[R_LIVE * L + l] > 0.5 else 0.0
            for l in range(L):
                K.project_theta(lane_row(W, R_C * L + l, n_c, L), lane_row(W, r_th * L + l, m, L), 0, n_th)
        if alive == 0:
            break


@njit(cache=True, error_model="numpy")
def fill_blocks(C, PP, X, MEM, n_th, W):
    """Lay the runs' controllers ``C``, plants ``PP``, states ``X`` and memories ``MEM`` (one row each)
    out in the groups' blocks ``W`` (G, rows * LANES); the last group is padded with the last run."""
    L = LANES
    B = C.shape[0]
    n_c = C.shape[1]
    n_x = X.shape[1]
    r_th = layout(n_c, n_th)[0]
    for g in range(W.shape[0]):
        w = W[g]
        w[:] = 0.0
        for l in range(L):
            b = min(g * L + l, B - 1)
            for r in range(9):
                w[(R_S + r) * L + l] = X[b, r]
            for r in range(n_th):
                w[(r_th + r) * L + l] = X[b, 9 + r]
            if n_x >= 9 + n_th + 3:
                for r in range(3):
                    w[(R_Z + r) * L + l] = X[b, n_x - 3 + r]
            for r in range(3):
                w[(R_HOLD + r) * L + l] = MEM[b, r]
                w[(R_ENC + r) * L + l] = MEM[b, 3 + r]
                w[(R_VEL + r) * L + l] = MEM[b, 6 + r]
            w[R_FIRST * L + l] = 1.0 if MEM[b, 9] < 0.5 else 0.0
            w[R_LIVE * L + l] = 1.0
            kb = K.body_constants(PP[b], K.P_BODY)
            kc = K.body_constants(C[b], K.C_BODY)
            for r in range(12):
                w[(R_KB + r) * L + l] = kb[r]
                w[(R_KC + r) * L + l] = kc[r]
            for r in range(K.PLANT_SIZE):
                w[(R_P + r) * L + l] = PP[b, r]
            for r in range(n_c):
                w[(R_C + r) * L + l] = C[b, r]


@njit(cache=True, error_model="numpy")
def read_blocks(W, n_c, n_th, X, MEM):
    """The runs' final states and controller memories back from the blocks (inverse of :func:`fill_blocks`)."""
    L = LANES
    n_x = X.shape[1]
    r_th = layout(n_c, n_th)[0]
    for b in range(X.shape[0]):
        w = W[b // L]
        l = b % L
        for r in range(9):
            X[b, r] = w[(R_S + r) * L + l]
        for r in range(n_th):
            X[b, 9 + r] = w[(r_th + r) * L + l]
        if n_x >= 9 + n_th + 3:
            for r in range(3):
                X[b, n_x - 3 + r] = w[(R_Z + r) * L + l]
        for r in range(3):
            MEM[b, r] = w[(R_HOLD + r) * L + l]
            MEM[b, 3 + r] = w[(R_ENC + r) * L + l]
            MEM[b, 6 + r] = w[(R_VEL + r) * L + l]
        MEM[b, 9] = 0.0 if w[R_FIRST * L + l] > 0.5 else 1.0


@njit(cache=True, parallel=True, error_model="numpy", fastmath=K.FMA)
def integrate_lanes(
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
    """:func:`core.kernels.integrate_batch` (same arguments and results, to the last bits: see the module
    docstring), ``LANES`` runs per group of vector lanes, the groups in parallel (``prange``)."""
    B = C.shape[0]
    n_th = X.shape[1] - 9 - (3 if stiction is not None else 0)
    n_c = C.shape[1]
    n_rec = n_steps // record_every + 2
    if out_x.shape[0] < B or out_x.shape[1] < n_rec or out_x.shape[2] != X.shape[1] or out_tau.shape[1] < n_rec:
        raise ValueError("integrate_lanes: record buffers too small")
    if (out_aux.shape[1] != 0 and out_aux.shape[1] < n_rec) or (out_ref.shape[1] != 0 and out_ref.shape[1] < n_rec):
        raise ValueError("integrate_lanes: out_aux/out_ref need no rows or one per record")
    if ref.shape[0] < 2 * n_steps + 1 or ref.shape[1] < 9 or (dist.shape[0] != 1 and dist.shape[0] < 2 * n_steps + 1):
        raise ValueError("integrate_lanes: ref/dist shorter than the half-step grid")
    if (noise.shape[0] != 1 and noise.shape[0] < n_steps + 1) or MEM.shape[1] < K.MEM_SIZE or limits.shape[0] < 15:
        raise ValueError("integrate_lanes: noise, mem or limits too short")
    G = (B + LANES - 1) // LANES
    W = np.empty((G, layout(n_c, n_th)[5] * LANES))
    fill_blocks(C, PP, X, MEM, n_th, W)
    vec = np.ones(1)
    for b in range(B):
        counts[b] = 0
        status[b, 0] = K.TRIP_NONE
    for g in prange(G):
        b0 = g * LANES
        _group(
            vec,
            idpd,
            fuzzy,
            motor,
            friction,
            spastic,
            stiction,
            W[g],
            n_c,
            n_th,
            ref,
            dist,
            noise,
            dt,
            n_steps,
            ctrl_every,
            record_every,
            include_end,
            limits,
            b0,
            min(LANES, B - b0),
            out_x,
            out_tau,
            out_aux,
            out_ref,
            status,
            counts,
        )
    read_blocks(W, n_c, n_th, X, MEM)


kernel_cache.depends_on(globals(), K, vecmath)
