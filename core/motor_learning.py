"""The simulated patient's trial-to-trial motor memory: a feed-forward torque over the repetition's phase.

A person who meets the same load on every repetition of an exercise does not keep lagging: from one
repetition to the next he learns the torque the movement needs at each moment of it and produces it
ahead of the error, outside his (delayed) feedback. This is the trial-to-trial adaptation model of
J. L. Emken, D. J. Reinkensmeyer, "Robot-enhanced motor learning: accelerating internal model
formation during locomotion by transient dynamic amplification", IEEE TNSRE 13 (2005) 33-39
(x_{k+1} = f x_k + g e_k per phase of the movement), here with the two processes of M. A. Smith,
A. Ghazizadeh, R. Shadmehr, "Interacting adaptive processes with different timescales underlie
short-term motor learning", PLoS Biol 4 (2006) e179. Per joint i and phase sample j (width
:data:`core.active_patient.LEARNING_BIN_S`, n = T / width samples), after repetition k::

    ē_k,i(j), ė̄_k,i(j) = means of his perceived error e_i(t - d) and its rate over phase sample j
    D_k,i(j)   = M̂_ii ë̄_k,i(j) + (c_i + s B_h,i) ė̄_k,i(j) + s K_h,i ē_k,i(j)   (ë̄: central difference over j)
    u^f_{k+1}  = clip(A_f u^f_k + B_f D_k, ±T_i)        (fast: learns much, forgets fast)
    u^s_{k+1}  = clip(A_s u^s_k + B_s D_k, ±T_i)        (slow: learns little, retains)
    u_ff,i(t)  = u^f_k,i(φ(t)) + u^s_k,i(φ(t))          (linear between the phase samples' centres)

with φ(t) = ((t - t_first) / T) mod 1 the phase of the repetition (the exercise's timing, which he
knows: the same t_first and period T as the per-repetition laws of :mod:`core.control.impedance`) and
T_i = s T_max,i his fresh strength (the clip is the anti-windup). D is the error turned into the torque
that would have removed it by his model of his own limb and reflexes, Z_i(jω) = -M̂_ii ω² + jω (c_i +
s B_h,i) + s K_h,i (:func:`limb_impedance`: his leg's inertia about the joint, at the pose of the
repetition's end; his muscle viscosity; his voluntary damping and stiffness), the inverse-model form of
iterative learning control that keeps A and B dimensionless as in the force-field models. (The bare
error gain s K_h was tried first: the check found it divergent in transparent mode, and so did the
simulation; docs/modes.md.) The error is binned at the phase it *happened* (t - d), so the reaction delay
does not misalign it; u_ff is added to his drive before the variability, the clip at his (fatigued)
strength and the activation lag of :mod:`core.active_patient`. The memory is updated only when the
delayed phase passes a repetition boundary: within a repetition u_ff is a fixed function of time, so it
does not enter the within-repetition loop that :mod:`core.coupled_stability` linearises (its eigenvalues
are unchanged); what it adds is the repetition-to-repetition map, whose convergence
:func:`core.coupled_stability.learning_radius` checks (the lifted map of iterative learning control,
D. A. Bristow, M. Tharayil, A. G. Alleyne, "A survey of iterative learning control", IEEE Control Syst
Mag 26 (2006) 96-114: per harmonic of the repetition the map of [u^f, u^s] is Φ(jω) = [[A_f - B_f Z P,
-B_f Z P], [-B_s Z P, A_s - B_s Z P]], P(jω) the closed loop from his feed-forward torque to the joint
angle, and it must have spectral radius < 1).

State (array ``lrn`` of :func:`memory_size`): u^f (3 n), u^s (3 n), ē and ė̄ of the repetition in
progress (3 n each), seen (n), then the running sums of the error and its rate (3 + 3), their sample
count, the phase sample and the repetition in progress (stored + 1; 0 = none). It lives beside the
patient's other state, so a run split into chunks equals one run.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from core import active_patient, kernel_cache, kernels, vecmath
from core.active_patient import PA_BH, PA_CAP, PA_CC, PA_KH, PA_LAF, PA_LAS, PA_LBF, PA_LBS
from core.kernels import FMA

#: Compiled and inlined into :func:`core.hri_kernels.integrate_hri` like the patient's other terms (a dict,
#: so that numba's flags dict for ``fastmath`` passes the type stubs).
_INLINE: dict[str, Any] = dict(cache=True, inline="always", error_model="numpy", fastmath=FMA)


def n_bins(period: float, bin_s: float) -> int:
    """Phase samples per repetition: ``period / bin_s`` rounded (1 when there is no finite period)."""
    if not (np.isfinite(period) and period > 0):
        return 1
    return max(1, int(round(period / bin_s)))


def memory_size(n: int) -> int:
    """Length of the ``lrn`` state array for ``n`` phase samples (module docstring)."""
    return 13 * n + 9


def new_memory(period: float, bin_s: float) -> np.ndarray:
    """An empty memory (nothing learnt yet) for a repetition of ``period`` s."""
    return np.zeros(memory_size(n_bins(period, bin_s)))


def _n(lrn: np.ndarray) -> int:
    return (lrn.shape[0] - 9) // 13


def learned_profile(lrn: np.ndarray) -> np.ndarray:
    """The learnt feed-forward u^f + u^s per joint and phase sample [N m], shape (3, n)."""
    n = _n(lrn)
    return (lrn[0 : 3 * n] + lrn[3 * n : 6 * n]).reshape(3, n)


def limb_impedance(
    inertia: np.ndarray, viscosity: np.ndarray, damping: np.ndarray, stiffness: np.ndarray, w: float
) -> np.ndarray:
    """Z_i(jω) = -M̂_ii ω² + jω (c_i + s B_h,i) + s K_h,i per joint (``damping``, ``stiffness`` already
    scaled by s): his model of his own limb and reflexes, through which he turns an error into the torque
    that would have removed it (module docstring)."""
    return -np.asarray(inertia) * w**2 + 1j * w * (np.asarray(viscosity) + np.asarray(damping)) + np.asarray(stiffness)


@njit(**_INLINE)
def feed_forward(lrn, i, t, t_first, period):
    """u_ff of joint ``i`` at absolute time ``t`` [N m] (0 before the first repetition or when held)."""
    n = (lrn.shape[0] - 9) // 13
    if not (t >= t_first and math.isfinite(t_first) and math.isfinite(period)):
        return 0.0
    r = (t - t_first) / period
    x = (r - math.floor(r)) * n - 0.5
    j0 = math.floor(x)
    w = x - j0
    a = int(j0) % n
    b = (a + 1) % n
    return (1.0 - w) * (lrn[i * n + a] + lrn[3 * n + i * n + a]) + w * (lrn[i * n + b] + lrn[3 * n + i * n + b])


@njit(**_INLINE)
def learn(lrn, pat, t_d, t_first, period, e, de, m_diag):
    """Fold the perceived error ``e`` and its rate ``de`` (3 each) [rad, rad/s] of absolute time ``t_d``
    (when it happened) into the repetition in progress; at a repetition boundary, update the memory with
    his limb's inertia ``m_diag`` (M̂_00, M̂_11, M̂_22) (module docstring)."""
    if not (t_d >= t_first and math.isfinite(t_first) and math.isfinite(period)):
        return
    n = (lrn.shape[0] - 9) // 13
    base = 13 * n
    seen = 12 * n
    r = (t_d - t_first) / period
    k = math.floor(r)
    j = min(int((r - k) * n), n - 1)
    cur_j = int(lrn[base + 7]) - 1
    cur_k = lrn[base + 8] - 1.0
    if cur_j >= 0 and (j != cur_j or k != cur_k):
        cnt = lrn[base + 6]
        if cnt > 0.0:
            for i in range(3):
                lrn[6 * n + i * n + cur_j] = lrn[base + i] / cnt
                lrn[9 * n + i * n + cur_j] = lrn[base + 3 + i] / cnt
            lrn[seen + cur_j] = 1.0
        for r2 in range(7):
            lrn[base + r2] = 0.0
    if cur_k >= 0.0 and k != cur_k:
        h = period / n
        for jj in range(n):
            if lrn[seen + jj] > 0.5:
                for i in range(3):
                    # the error's acceleration: central difference of the rate over the phase samples
                    # (periodic; a sample not seen this repetition counts as no acceleration)
                    up = (jj + 1) % n
                    dn = (jj - 1) % n
                    dd = 0.0
                    if lrn[seen + up] > 0.5 and lrn[seen + dn] > 0.5:
                        dd = (lrn[9 * n + i * n + up] - lrn[9 * n + i * n + dn]) / (2.0 * h)
                    drive = (
                        m_diag[i] * dd
                        + (pat[PA_CC + i] + pat[PA_BH + i]) * lrn[9 * n + i * n + jj]
                        + pat[PA_KH + i] * lrn[6 * n + i * n + jj]
                    )
                    cap = pat[PA_CAP + i]
                    uf = pat[PA_LAF] * lrn[i * n + jj] + pat[PA_LBF] * drive
                    us = pat[PA_LAS] * lrn[3 * n + i * n + jj] + pat[PA_LBS] * drive
                    lrn[i * n + jj] = min(max(uf, -cap), cap)
                    lrn[3 * n + i * n + jj] = min(max(us, -cap), cap)
        for jj in range(n):
            lrn[seen + jj] = 0.0
    for i in range(3):
        lrn[base + i] += e[i]
        lrn[base + 3 + i] += de[i]
    lrn[base + 6] += 1.0
    lrn[base + 7] = j + 1.0
    lrn[base + 8] = k + 1.0


kernel_cache.depends_on(globals(), active_patient, kernels, vecmath)
