"""The remnant gain that gives a pilot the remnant fraction asked for (numerics only, no loop).

The simulated pilot and the CE are linear in (f_t, remnant) for given parameter traces, so
``u = u_f + Kn u_n`` exactly, with ``u_f`` the response to the forcing function alone and ``u_n``
the response to the unit remnant alone. Given both (one calibration pass of the loop, see
:func:`hoid_fsim.sim.loop.prepare`), :func:`solve_remnant_gain` finds the gain ``Kn`` that makes
``var(n) = fraction * var(u)`` over the measurement window exactly. A pilot whose remnant is
observation noise (``truth.observe``) is scaled the same way on the error it sees:
``var(n) = fraction * var(e)``, with ``e = e_f + Kn e_n``.

On a time-varying CE the fraction holds in each phase, not over the whole flight: the remnant
gain is ``Kn(t) = Kn1 (1 - b(t)) + Kn2 b(t)`` with ``b`` the CE's own transition (0 on H_c1, 1 on
H_c2). ``Kn1`` is solved on the window up to ``M - 10 s`` and ``Kn2`` on the window from
``M + 10 s`` (with ``Kn1``'s share of ``u`` counted as known), from the responses to ``(1 - b) r``
and ``b r``: both exact by linearity. One gain for the whole window would give a TV run about
three times the asked-for fraction before M, because H_c2 needs about five times the stick
variance of H_c1. A long flight that switches between H_c1 and H_c2 several times has the same
two gains, solved on every stretch of each CE at least 10 s from a transition
(:func:`phase_samples`).
"""

from __future__ import annotations

import numpy as np

#: a loop's remnant fraction is clipped to this share of the most it can reach
REMNANT_CLIP = 0.75
#: [s] either side of M left out when a TV run's two remnant gains are solved
PHASE_MARGIN = 10.0


def solve_remnant_gain(r, u_f, u_n, frac):
    """Kn such that var(Kn r) = frac var(u_f + Kn u_n) (per row; arrays (n, T) over the window).

    As Kn grows the fraction tends to ``var(r) / var(u_n)``: a loop that amplifies its own
    remnant cannot reach more. Such rows are clipped to :data:`REMNANT_CLIP` of that limit (at
    75 % the remnant's share of u is three times the forcing's; nearer the limit Kn, and the
    error, grow without bound). Returns ``(Kn, clipped)``."""
    c = u_f.var(axis=1)
    a = u_n.var(axis=1)
    b = np.mean((u_f - u_f.mean(1, keepdims=True)) * (u_n - u_n.mean(1, keepdims=True)), axis=1)
    sr = r.var(axis=1)
    limit = sr / a
    clipped = (frac > 0) & (frac >= REMNANT_CLIP * limit)
    frac = np.where(clipped, REMNANT_CLIP * limit, frac)
    A = sr - frac * a
    with np.errstate(invalid="ignore", divide="ignore"):
        Kn = (frac * b + np.sqrt((frac * b) ** 2 + A * frac * c)) / A
    return np.where(frac > 0, Kn, 0.0), clipped


def phase_slices(M_abs: float, w: slice, dt: float) -> tuple[slice, slice] | None:
    """A TV run's two remnant phases in the window ``w``: up to M - 10 s and from M + 10 s
    (None when either is shorter than 5 s: a short test window; that run keeps one gain)."""
    M = int(round(M_abs / dt))
    g = int(round(PHASE_MARGIN / dt))
    A, B = slice(w.start, M - g), slice(M + g, w.stop)
    if min(A.stop - A.start, B.stop - B.start) < int(round(5.0 / dt)):
        return None
    return A, B


def phase_samples(b, centres, w: slice, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
    """A flight with several transitions between two CEs: its samples in ``w`` at least 10 s from
    every transition centre [s from the run start], on H_c1 (``b`` < 0.5) and on H_c2 (None when
    either has less than 5 s)."""
    i = np.arange(w.start, w.stop)
    ti = i * dt
    far = np.ones(i.size, dtype=bool)
    for c in np.asarray(centres, float):  # one centre at a time: an hour has dozens of them
        far &= np.abs(ti - c) >= PHASE_MARGIN
    A, B = i[far & (b[i] < 0.5)], i[far & (b[i] >= 0.5)]
    if min(A.size, B.size) < int(round(5.0 / dt)):
        return None
    return A, B


def two_phase_gains(r, b, uf, ua, ub, frac: float, phases: tuple[slice, slice]):
    """One TV run's remnant gains ``(Kn1, Kn2)`` of the trace ``Kn1 (1 - b) + Kn2 b`` (arrays
    (N,)).

    ``uf``, ``ua``, ``ub``: the loop's responses to the forcing function, to ``(1 - b) r`` and to
    ``b r``. Returns ``((Kn1, Kn2), clipped)``."""
    ra, rb = (1.0 - b) * r, b * r
    A, B = phases
    fr = np.array([frac])
    # first guesses from the one-gain formula per phase, then exact: the remnant in A is
    # kn1 (1 - b) r + kn2 b r (b is small but not 0 there on the slow sigmoid), and so on
    kn1, c1 = solve_remnant_gain(r[None, A], uf[None, A], ua[None, A], fr)
    kn2, c2 = solve_remnant_gain(r[None, B], (uf + kn1[0] * ua)[None, B], ub[None, B], fr)
    k1, k2 = float(kn1[0]), float(kn2[0])
    target = [
        min(frac, REMNANT_CLIP * r[ph].var() / (ua if i == 0 else ub)[ph].var())
        for i, ph in enumerate((A, B))
    ]

    def phase_frac(x1, x2, ph):
        return (x1 * ra[ph] + x2 * rb[ph]).var() / (uf[ph] + x1 * ua[ph] + x2 * ub[ph]).var()

    for _ in range(3):  # the phases barely couple: a few fixed-point steps are exact to 1e-12
        k1 = _root(lambda x: phase_frac(x, k2, A) - target[0], k1)
        k2 = _root(lambda x: phase_frac(k1, x, B) - target[1], k2)
    return (k1, k2), bool(c1[0] or c2[0])


def _root(fun, x0: float) -> float:
    """The root of ``fun`` (increasing through 0) bracketed from ``x0``."""
    from scipy.optimize import brentq

    if x0 <= 0.0:
        return 0.0
    lo, hi = 0.5 * x0, 2.0 * x0
    while fun(lo) > 0.0 and lo > 1e-12:
        lo *= 0.5
    while fun(hi) < 0.0 and hi < 1e6 * x0:
        hi *= 2.0
    return float(brentq(fun, lo, hi, xtol=1e-14, rtol=1e-13))
