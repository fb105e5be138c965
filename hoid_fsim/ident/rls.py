"""Recursive least squares on the ARX(2,2) pilot model, one compiled step for every form.

Per sample ``i`` and stream, with regressor (Eq. 8) and coefficients (Eq. 9)::

    phi = [-u[i-1], -u[i-2], e[i-nk], e[i-nk-1]],   theta = [a1, a2, b0, b1]
    eps = u[i] - phi theta                 (a priori one-step prediction error)
    k   = P phi / (lam + phi' P phi)
    theta <- theta + k eps
    P   <- (P - k (P phi)') / lam          (upper triangle computed, mirrored: P stays symmetric)
    (if tr(P) would exceed p_max, this step does not divide by lam: no covariance windup)

The textbook update lets rounding grow the antisymmetric part of ``P`` as ``lam^-k``, which
diverges at lam = 0.99609 after some 5000 samples; computing one triangle and mirroring removes
it. When excitation stops, ``P`` grows as ``lam^-k`` along the unexcited directions; the trace
bound stops that growth without shrinking the excited directions.

An idle stick carries no information about the pilot: when ``u[i]``, ``u[i-1]`` and ``u[i-2]``
all lie within ``du_idle`` of each other (a stick that does not move), or the delayed display
error does not move (a paused or blanked task), the update is skipped (status IDLE; theta, P
held, history kept), so the estimate does not learn "zero gain" while the pilot lets go, and
resumes at once when the task and the pilot move again.

Input checks come first: a NaN / Inf sample or one beyond ``e_max`` / ``u_max`` is rejected with
a status and leaves ``theta`` and ``P`` untouched; the history is marked broken, so the next
``nk + 2`` samples refill it (status WARMUP) before updates resume. The same holds after
:meth:`gap`. Each step also converts ``theta`` to pilot parameters (:func:`d2c_arx`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .d2c import IDLE, OK, REJ_NONFINITE, REJ_RANGE, WARMUP, d2c_arx

#: Output fields of one estimate, in kernel order.
FIELDS = ("Ke", "Kedot", "wnm", "zeta_nm", "a1", "a2", "b0", "b1", "pe", "mspe", "vaf", "status",
          "tau")
F_KE, F_KD, F_WNM, F_ZETA, F_A1, F_A2, F_B0, F_B1, F_PE, F_MSPE, F_VAF, F_STATUS, F_TAU = range(13)
NF = len(FIELDS)


@njit(cache=True)
def _step_one(k, e, u, nk, lam, p_max, e_max, u_max, du_idle, dt,
              theta, P, he, hu, pos, valid, s_pe2, s_u2, s_sel, lam_sel, out):
    """One sample of stream ``k``; writes the estimate into ``out`` (length NF)."""
    L = he.shape[1]
    th = theta[k]
    out[F_TAU] = (nk[k] - 1) * dt
    if not (math.isfinite(e) and math.isfinite(u)):
        valid[k] = 0
        out[F_STATUS] = REJ_NONFINITE
        for j in range(F_STATUS):
            out[j] = np.nan
        return
    if abs(e) > e_max or abs(u) > u_max:
        valid[k] = 0
        out[F_STATUS] = REJ_RANGE
        for j in range(F_STATUS):
            out[j] = np.nan
        return
    n = nk[k]
    p = pos[k]
    status = WARMUP
    eps = np.nan
    lam_v = lam
    s_u2[k] = lam_v * s_u2[k] + u * u
    if valid[k] >= n + 1:
        u1 = hu[k, (p - 1) % L]
        u2 = hu[k, (p - 2) % L]
        e0 = he[k, (p - n + 1) % L] if n > 1 else e
        e1 = he[k, (p - n) % L]
        e2 = he[k, (p - n - 1) % L]
        idle = (abs(u - u1) <= du_idle and abs(u1 - u2) <= du_idle) or (
            abs(e0 - e1) <= du_idle and abs(e1 - e2) <= du_idle)
    else:
        idle = False
    if idle:
        status = IDLE
    elif valid[k] >= n + 1:
        f0 = -hu[k, (p - 1) % L]
        f1 = -hu[k, (p - 2) % L]
        f2 = he[k, (p - n) % L]
        f3 = he[k, (p - n - 1) % L]
        eps = u - (f0 * th[0] + f1 * th[1] + f2 * th[2] + f3 * th[3])
        Pp = np.empty(4)
        for r in range(4):
            Pp[r] = P[k, r, 0] * f0 + P[k, r, 1] * f1 + P[k, r, 2] * f2 + P[k, r, 3] * f3
        den = lam + f0 * Pp[0] + f1 * Pp[1] + f2 * Pp[2] + f3 * Pp[3]
        tr = 0.0
        for r in range(4):
            kr = Pp[r] / den
            th[r] += kr * eps
            for c in range(r, 4):
                v = P[k, r, c] - kr * Pp[c]
                P[k, r, c] = v
                P[k, c, r] = v
            tr += P[k, r, r]
        if tr <= p_max * lam:  # forget only while the trace stays bounded
            for r in range(4):
                for c in range(4):
                    P[k, r, c] /= lam
        s_pe2[k] = lam_v * s_pe2[k] + eps * eps
        # the delay-selection criterion starts once the RLS has settled (3 time constants)
        if pos[k] > 3.0 / (1.0 - lam):
            s_sel[k] = lam_sel * s_sel[k] + (1.0 - lam_sel) * eps * eps
        status = OK
    he[k, p % L] = e
    hu[k, p % L] = u
    pos[k] = p + 1
    if valid[k] < L:
        valid[k] += 1
    out[F_A1] = th[0]
    out[F_A2] = th[1]
    out[F_B0] = th[2]
    out[F_B1] = th[3]
    out[F_PE] = eps
    out[F_MSPE] = s_sel[k]
    out[F_VAF] = 1.0 - s_pe2[k] / s_u2[k] if s_u2[k] > 0.0 and status == OK else np.nan
    if status == OK:
        Ke, Kd, wnm, zeta, st = d2c_arx(th[0], th[1], th[2], th[3], dt)
        out[F_KE] = Ke
        out[F_KD] = Kd
        out[F_WNM] = wnm
        out[F_ZETA] = zeta
        out[F_STATUS] = st
    else:
        for j in range(4):
            out[j] = np.nan
        out[F_STATUS] = status


@njit(cache=True)
def rls_update(e, u, nk, lam, p_max, e_max, u_max, du_idle, dt,
               theta, P, he, hu, pos, valid, s_pe2, s_u2, s_sel, lam_sel, out):
    """One time step for every stream: ``e``, ``u`` (n,) -> ``out`` (n, NF)."""
    for k in range(e.shape[0]):
        _step_one(k, e[k], u[k], nk, lam, p_max, e_max, u_max, du_idle, dt,
                  theta, P, he, hu, pos, valid, s_pe2, s_u2, s_sel, lam_sel, out[k])


@njit(cache=True)
def rls_run(e, u, nk, lam, p_max, e_max, u_max, du_idle, dt,
            theta, P, he, hu, pos, valid, s_pe2, s_u2, s_sel, lam_sel, out):
    """T time steps for every stream: ``e``, ``u`` (n, T) -> ``out`` (n, T, NF)."""
    for i in range(e.shape[1]):
        for k in range(e.shape[0]):
            _step_one(k, e[k, i], u[k, i], nk, lam, p_max, e_max, u_max, du_idle, dt,
                      theta, P, he, hu, pos, valid, s_pe2, s_u2, s_sel, lam_sel, out[k, i])
