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

Implementation: :func:`_run_stream` runs one stream through a block of samples with its whole
state in local variables (loaded once, stored once), which is what makes it fast; the
per-sample update (a block of one) and the batch forms all go through it, so their numbers are
identical.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .d2c import IDLE, OK, REJ_NONFINITE, REJ_RANGE, WARMUP, d2c_arx

#: Output fields of one estimate, in kernel order.
FIELDS = ("Ke", "Kedot", "wnm", "zeta_nm", "a1", "a2", "b0", "b1", "pe", "mspe", "vaf", "status", "tau")
F_KE, F_KD, F_WNM, F_ZETA, F_A1, F_A2, F_B0, F_B1, F_PE, F_MSPE, F_VAF, F_STATUS, F_TAU = range(13)
NF = len(FIELDS)


@njit(cache=True)
def _run_stream(k, e, u, i0, T, cfg, nk, theta, P, he, hu, ist, fst, out, row0):
    """Run stream ``k`` over samples ``e[i0:i0+T]``, ``u[i0:i0+T]``; estimates to
    ``out[row0:row0+T]``.

    cfg = (lam, p_max, e_max, u_max, du_idle, dt, lam_sel); ist[k] = (pos, head, valid);
    fst[k] = (s_pe2, s_u2, s_sel). History rows ``he[k]``, ``hu[k]`` are mirrored rings of
    length 2L (each value written at ``h`` and ``h + L``): the value of ``j <= L`` samples ago
    is at ``h + L - j``, so no modulo is needed.
    """
    lam, p_max, e_max, u_max, du_idle, dt, lam_sel = cfg
    L = he.shape[1] // 2
    n = nk[k]
    tau = (n - 1) * dt
    settle = 3.0 / (1.0 - lam)
    lam_p = p_max * lam
    # ---- load state
    t0, t1, t2, t3 = theta[k, 0], theta[k, 1], theta[k, 2], theta[k, 3]
    p00, p01, p02, p03 = P[k, 0, 0], P[k, 0, 1], P[k, 0, 2], P[k, 0, 3]
    p11, p12, p13 = P[k, 1, 1], P[k, 1, 2], P[k, 1, 3]
    p22, p23, p33 = P[k, 2, 2], P[k, 2, 3], P[k, 3, 3]
    pos, head, valid = ist[k, 0], ist[k, 1], ist[k, 2]
    s_pe2, s_u2, s_sel = fst[k, 0], fst[k, 1], fst[k, 2]
    hek = he[k]
    huk = hu[k]
    for i in range(T):
        ei = e[i0 + i]
        ui = u[i0 + i]
        r = row0 + i
        out[r, F_TAU] = tau
        if not (math.isfinite(ei) and math.isfinite(ui)) or abs(ei) > e_max or abs(ui) > u_max:
            valid = 0
            for j in range(F_STATUS):
                out[r, j] = np.nan
            out[r, F_STATUS] = REJ_NONFINITE if not (math.isfinite(ei) and math.isfinite(ui)) else REJ_RANGE
            continue
        status = WARMUP
        eps = np.nan
        s_u2 = lam * s_u2 + ui * ui
        if valid >= n + 1:
            h = head + L
            u1 = huk[h - 1]
            u2 = huk[h - 2]
            e1 = hek[h - n]
            e2 = hek[h - n - 1]
            e0 = hek[h - n + 1] if n > 1 else ei
            if (abs(ui - u1) <= du_idle and abs(u1 - u2) <= du_idle) or (
                abs(e0 - e1) <= du_idle and abs(e1 - e2) <= du_idle
            ):
                status = IDLE
            else:
                f0, f1, f2, f3 = -u1, -u2, e1, e2
                eps = ui - (f0 * t0 + f1 * t1 + f2 * t2 + f3 * t3)
                q0 = p00 * f0 + p01 * f1 + p02 * f2 + p03 * f3
                q1 = p01 * f0 + p11 * f1 + p12 * f2 + p13 * f3
                q2 = p02 * f0 + p12 * f1 + p22 * f2 + p23 * f3
                q3 = p03 * f0 + p13 * f1 + p23 * f2 + p33 * f3
                den = lam + f0 * q0 + f1 * q1 + f2 * q2 + f3 * q3
                k0, k1, k2, k3 = q0 / den, q1 / den, q2 / den, q3 / den
                t0 += k0 * eps
                t1 += k1 * eps
                t2 += k2 * eps
                t3 += k3 * eps
                # upper triangle only: P stays exactly symmetric
                p00 -= k0 * q0
                p01 -= k0 * q1
                p02 -= k0 * q2
                p03 -= k0 * q3
                p11 -= k1 * q1
                p12 -= k1 * q2
                p13 -= k1 * q3
                p22 -= k2 * q2
                p23 -= k2 * q3
                p33 -= k3 * q3
                if p00 + p11 + p22 + p33 <= lam_p:  # forget only while the trace stays bounded
                    p00 /= lam
                    p01 /= lam
                    p02 /= lam
                    p03 /= lam
                    p11 /= lam
                    p12 /= lam
                    p13 /= lam
                    p22 /= lam
                    p23 /= lam
                    p33 /= lam
                s_pe2 = lam * s_pe2 + eps * eps
                # the delay-selection criterion starts once the RLS has settled (3 time constants)
                if pos > settle:
                    s_sel = lam_sel * s_sel + (1.0 - lam_sel) * eps * eps
                status = OK
        hek[head] = ei
        hek[head + L] = ei
        huk[head] = ui
        huk[head + L] = ui
        head = head + 1 if head + 1 < L else 0
        pos += 1
        if valid < L:
            valid += 1
        write_row(out, r, t0, t1, t2, t3, eps, s_sel, s_pe2, s_u2, status, dt)
    # ---- store state
    theta[k, 0], theta[k, 1], theta[k, 2], theta[k, 3] = t0, t1, t2, t3
    P[k, 0, 0], P[k, 1, 1], P[k, 2, 2], P[k, 3, 3] = p00, p11, p22, p33
    P[k, 0, 1] = P[k, 1, 0] = p01
    P[k, 0, 2] = P[k, 2, 0] = p02
    P[k, 0, 3] = P[k, 3, 0] = p03
    P[k, 1, 2] = P[k, 2, 1] = p12
    P[k, 1, 3] = P[k, 3, 1] = p13
    P[k, 2, 3] = P[k, 3, 2] = p23
    ist[k, 0], ist[k, 1], ist[k, 2] = pos, head, valid
    fst[k, 0], fst[k, 1], fst[k, 2] = s_pe2, s_u2, s_sel


@njit(cache=True)
def write_row(out, r, a1, a2, b0, b1, eps, s_sel, s_pe2, s_u2, status, dt):
    """One output row (:data:`FIELDS`) from theta and the criteria; the pilot parameters by
    d2c when ``status`` is OK (else NaN, and the status says why). Every estimator writes its
    rows with this."""
    out[r, F_A1] = a1
    out[r, F_A2] = a2
    out[r, F_B0] = b0
    out[r, F_B1] = b1
    out[r, F_PE] = eps
    out[r, F_MSPE] = s_sel
    out[r, F_VAF] = 1.0 - s_pe2 / s_u2 if (s_u2 > 0.0 and status == OK) else np.nan
    if status == OK:
        Ke, Kd, wnm, zeta, st = d2c_arx(a1, a2, b0, b1, dt)
        out[r, F_KE] = Ke
        out[r, F_KD] = Kd
        out[r, F_WNM] = wnm
        out[r, F_ZETA] = zeta
        out[r, F_STATUS] = st
    else:
        out[r, F_KE] = out[r, F_KD] = out[r, F_WNM] = out[r, F_ZETA] = np.nan
        out[r, F_STATUS] = status


@njit(cache=True)
def rls_update(e, u, cfg, nk, theta, P, he, hu, ist, fst, out):
    """One time step for every stream: ``e``, ``u`` (n,) -> ``out`` (n, NF)."""
    for k in range(e.shape[0]):
        _run_stream(k, e, u, k, 1, cfg, nk, theta, P, he, hu, ist, fst, out, k)


@njit(cache=True, parallel=True)
def rls_run(e, u, cfg, nk, theta, P, he, hu, ist, fst, out):
    """T time steps for every stream: ``e``, ``u`` (n, T) -> ``out`` (n, T, NF).

    Streams are independent, so each runs through all its samples in turn, streams spread over
    the cores (no shared state, no reductions: deterministic); the numbers are those of T
    successive :func:`rls_update` calls."""
    n, T = e.shape
    flat = out.reshape(n * T, out.shape[2])
    ef = e.reshape(n * T)
    uf = u.reshape(n * T)
    for k in prange(n):
        _run_stream(k, ef, uf, k * T, T, cfg, nk, theta, P, he, hu, ist, fst, flat, k * T)


@njit(cache=True)
def rls_ragged(slot, off, cnt, e, u, cfg, nk, theta, P, he, hu, ist, fst, out):
    """A block of samples for each of several streams, in one call (the batched monitor): block
    ``b`` is stream ``slot[b]``'s samples ``e[off[b]:off[b]+cnt[b]]``, its estimates to the same
    rows of ``out``. The numbers are those of ``cnt[b]`` successive :func:`rls_update` calls."""
    for b in range(slot.shape[0]):
        _run_stream(slot[b], e, u, off[b], cnt[b], cfg, nk, theta, P, he, hu, ist, fst, out, off[b])
