"""Exact zero-order-hold d2c of the ARX(2,2) pilot model (seed paper Eqs. 10-12), closed form.

The delay convention
--------------------
The ARX model of Eq. (7)/(8) is ``u[i] = -a1 u[i-1] - a2 u[i-2] + b0 e[i-nk] + b1 e[i-nk-1]``.
A strictly proper second-order continuous system under zero-order hold has the discrete form
``(n1 z^-1 + n2 z^-2) / (1 + a1 z^-1 + a2 z^-2)``; so the ARX model is::

    z^-(nk-1) * (b0 z^-1 + b1 z^-2) / (1 + a1 z^-1 + a2 z^-2)

i.e. the ZOH equivalent of ``H(s) e^(-s tau)`` with ``tau = (nk - 1) dt`` (not ``nk dt``), and
``b0 = n1``, ``b1 = n2``. With nk = 28 at 100 Hz the continuous dead time is 0.27 s.

The conversion
--------------
Discrete poles ``z1, z2`` (roots of ``z^2 + a1 z + a2``) map to ``s = ln(z) / dt``; hence
``a1c = -(s1 + s2) = -ln(a2) / dt`` and ``a2c = s1 s2`` (``|s|^2`` for a complex pair). With
``Phi = expm(A dt)`` and ``Gamma = A^-1 (Phi - I) B`` of the companion realisation (closed form,
continuous through repeated poles, :mod:`hoid_fsim.lti`), the ZOH numerator is linear in the
continuous numerator ``(b0c, b1c)``::

    [b0, b1] = [[Gamma0, Gamma1], [w0, w1]] [b1c, b0c],    w = (Phi - tr(Phi) I) Gamma

which is solved for ``(b0c, b1c)``. Then (Eq. 12) ``Ke = b1c/a2c``, ``Kedot = b0c/a2c``,
``wnm = sqrt(a2c)``, ``zeta_nm = a1c / (2 sqrt(a2c))``. ``Ke`` also equals the DC gain
``(b0 + b1) / (1 + a1 + a2)``, which exists even when no continuous equivalent does.

No continuous equivalent exists for a pole on the negative real axis or at zero; an unstable
pole gives an unstable "NMS". These return a :class:`Status` and NaN for the quantities that do
not exist (Ke stays the DC gain when finite). ``scipy.linalg.logm`` is the test oracle.
"""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np
from numba import njit


class Status(IntEnum):
    """Status of one estimate (the reason when parameters are missing)."""

    OK = 0
    WARMUP = 1  # not enough history yet (or just after a gap / rejected sample)
    REJECTED_NONFINITE = 2  # the input sample was NaN or Inf: dropped, state unchanged
    REJECTED_RANGE = 3  # the input sample was absurd (|e| or |u| above the limit): dropped
    NEG_REAL_POLE = 4  # a discrete pole on the negative real axis: no ZOH d2c exists
    ZERO_POLE = 5  # a discrete pole at z = 0: no ZOH d2c exists
    UNSTABLE = 6  # a discrete pole on or outside the unit circle
    DEGENERATE = 7  # the numerator map is singular (numerically no unique continuous model)
    IDLE = 8  # the stick or the delayed display error does not move: no information, held

    @property
    def has_parameters(self) -> bool:
        return self is Status.OK


OK, WARMUP, REJ_NONFINITE, REJ_RANGE, NEG_REAL, ZERO_POLE, UNSTABLE, DEGENERATE, IDLE = range(9)


@njit(cache=True)
def _shc(x):
    """sinh(x) / x, stable at 0."""
    if abs(x) < 1e-4:
        return 1.0 + x * x / 6.0
    return math.sinh(x) / x


@njit(cache=True)
def d2c_arx(a1, a2, b0, b1, dt):
    """Closed-form ZOH d2c. Returns (Ke, Kedot, wnm, zeta_nm, status).

    Phi = expm(A dt) of the companion realisation is written with the discrete poles only:
    with ``g = e^(sigma dt) = sqrt(a2)``, ``g cosh(q dt) = (z1 + z2) / 2 = -a1 / 2`` and
    ``g sinh(q dt) / q = dt sqrt(a2) sinh(d) / d`` (``d = ln(z1 / z2) / 2``; ``sin(th) / th`` with
    ``th = arg z1`` for a complex pair), so one log and one atan2 (or a second log) suffice.
    """
    nan = np.nan
    den_dc = 1.0 + a1 + a2
    Ke_dc = (b0 + b1) / den_dc if den_dc != 0.0 else nan
    if not (math.isfinite(a1) and math.isfinite(a2) and math.isfinite(b0) and math.isfinite(b1)):
        return nan, nan, nan, nan, DEGENERATE
    disc = a1 * a1 - 4.0 * a2
    if disc < 0.0:
        # complex pair z = sqrt(a2) e^(+-i th): 0 < a2 required for disc < 0
        if a2 >= 1.0:
            return Ke_dc, nan, nan, nan, UNSTABLE
        sq = math.sqrt(-disc)
        th = math.atan2(0.5 * sq, -0.5 * a1)
        lr = 0.5 * math.log(a2)  # ln |z|
        a2c = (lr * lr + th * th) / (dt * dt)
        gS = dt * 0.5 * sq / th  # = dt sqrt(a2) sin(th) / th
    else:
        sq = math.sqrt(disc)
        q = -0.5 * (a1 + sq) if a1 >= 0.0 else -0.5 * (a1 - sq)
        if q == 0.0 or a2 == 0.0:
            return Ke_dc, nan, nan, nan, ZERO_POLE
        z1 = q
        z2 = a2 / q
        if z1 < 0.0 or z2 < 0.0:
            return Ke_dc, nan, nan, nan, NEG_REAL
        if z1 >= 1.0 or z2 >= 1.0:
            return Ke_dc, nan, nan, nan, UNSTABLE
        lr = 0.5 * math.log(a2)  # (ln z1 + ln z2) / 2
        d = 0.5 * math.log(z1 / z2)  # (ln z1 - ln z2) / 2
        a2c = (lr * lr - d * d) / (dt * dt)  # ln z1 ln z2 / dt^2
        gS = dt * math.sqrt(a2) * _shc(d)
    a1c = -2.0 * lr / dt
    sig = lr / dt  # = -a1c / 2
    gC = -0.5 * a1
    P00 = gC - sig * gS
    P01 = gS
    P10 = -a2c * gS
    P11 = gC + sig * gS
    # Gamma = A^-1 (Phi - I) [0, 1]
    G0 = (1.0 - P00) / a2c
    G1 = P01
    w0 = -P11 * G0 + P01 * G1
    w1 = P10 * G0 - P00 * G1
    det = G0 * w1 - G1 * w0
    if det == 0.0 or not math.isfinite(det) or a2c <= 0.0:
        return Ke_dc, nan, nan, nan, DEGENERATE
    b1c = (b0 * w1 - G1 * b1) / det
    b0c = (G0 * b1 - w0 * b0) / det
    wnm = math.sqrt(a2c)
    return b1c / a2c, b0c / a2c, wnm, a1c / (2.0 * wnm), OK


def d2c(a1, a2, b0, b1, dt=0.01):
    """Vectorised :func:`d2c_arx`: arrays in, ``(Ke, Kedot, wnm, zeta_nm, status)`` arrays out.

    >>> from scipy.signal import cont2discrete
    >>> num, den, _ = cont2discrete(([0.084 * 11.25**2, 0.07 * 11.25**2],
    ...                              [1, 2 * 0.35 * 11.25, 11.25**2]), 0.01, "zoh")
    >>> Ke, Kedot, wnm, zeta, st = d2c(den[1], den[2], num[0][1], num[0][2])
    >>> [round(float(v), 9) for v in (Ke, Kedot, wnm, zeta)], Status(int(st)).name
    ([0.07, 0.084, 11.25, 0.35], 'OK')
    """
    a1, a2, b0, b1 = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (a1, a2, b0, b1)))
    out = np.empty((5,) + a1.shape)
    for idx in np.ndindex(a1.shape):
        out[(slice(None),) + idx] = d2c_arx(a1[idx], a2[idx], b0[idx], b1[idx], dt)
    Ke, Kedot, wnm, zeta, st = out
    return Ke, Kedot, wnm, zeta, st.astype(int)


def c2d_arx(Ke, Kedot, wnm, zeta_nm, dt=0.01):
    """ARX coefficients ``(a1, a2, b0, b1)`` of the ZOH equivalent of ``(Ke + Kedot s) H_nm``
    (the inverse of :func:`d2c`; scipy-free closed form, used for truth comparisons)."""
    from ..lti import nms_zoh

    Ad, Bd = nms_zoh(wnm, zeta_nm, dt)
    C0, C1 = np.asarray(Ke, float), np.asarray(Kedot, float)
    tr = Ad[..., 0, 0] + Ad[..., 1, 1]
    a1 = -tr
    a2 = Ad[..., 0, 0] * Ad[..., 1, 1] - Ad[..., 0, 1] * Ad[..., 1, 0]
    b0 = C0 * Bd[..., 0] + C1 * Bd[..., 1]
    w0 = -Ad[..., 1, 1] * Bd[..., 0] + Ad[..., 0, 1] * Bd[..., 1]
    w1 = Ad[..., 1, 0] * Bd[..., 0] - Ad[..., 0, 0] * Bd[..., 1]
    b1 = C0 * w0 + C1 * w1
    return a1, a2, b0, b1
