"""A change test on the loop's own data: the Chow (score) test of the pilot's ARX regression
between adjacent windows, re-arming after each alarm (beyond the paper; no I/O).

Why. Read by the GLR (:mod:`.glr`), the pilots' true parameters reveal most changes of an
hour's flight within 10 s and the RLS's estimates few (docs/results.md, "Whole flights"): the limit is the
estimate's window noise and lag, not the pilot. This detector therefore puts no estimator
between the data and the test. It works on the regression of the paper's ARX(2,2) model (Eq. 8,
the same regressor and delay as the RLS), per window rather than recursively::

    phi_i = [-u[i-1], -u[i-2], e[i-nk], e[i-nk-1]],   y_i = u[i]

1. **Blocks.** Per block of ``block`` s the sufficient statistics ``M = sum phi phi'``,
   ``c = sum phi y``, ``s = sum y^2`` and the row count. A row counts when its samples are
   finite and within the estimator's bounds and the stick or the delayed error moves (the RLS's
   idle rule: a stick let go says nothing about the pilot). A NaN sample, a gap or a rejected
   sample only removes the rows that need it; nothing else changes.

2. **The test.** At each block end, for every test window of the last ``L`` blocks (``L_min`` ..
   ``L_max`` s) against the reference of up to ``ref`` s before it (at least ``ref_min`` s)::

       theta_R = M_R^-1 c_R                               batch least squares on the reference
       z       = c_L - M_L theta_R                        the test window's score at theta_R
       V       = sigma^2 (M_L + M_L M_R^-1 M_L)            its covariance (white equation error)
       g_L     = z' V^-1 z / 4,    g = max_L g_L

   ``sigma^2 = min(sigma_R^2, sigma_L^2)``, the residual variances of the reference's and the test
   window's own fits: ``g_L`` is the larger of two tests, one at the reference's noise level and
   one at the test window's. An adapting pilot's equation error changes with his behaviour (the
   simulated pilots have more of it with the lead that H_c2 needs), and a test at the
   reference's level alone is weak against a change towards less of it. With no change the two
   levels agree, so the union costs almost nothing in ``h`` (docs/results.md, "Whole flights", has the
   variants compared on training seeds). A change of the remnant's level alone also moves the
   fit's pseudo-true parameter when the remnant is coloured (the equation-error bias depends on
   it), so a large one is alarmed, at either level.

   The equation error is not white (the remnant is coloured, the pilot wanders within a run),
   which inflates the score's variance over ``sigma^2 M`` by a factor that depends on the pilot
   and on ``dt``. The detector measures it on the reference's own blocks, from their scores
   ``z_b = c_b - M_b theta_R``::

       kappa = max(1, sum_b z_b' (sigma_R^2 M_b)^-1 z_b / (4 (n_blocks - 1)))      (a ratio)
             = max(1, (sum_b c_b' M_b^-1 c_b - c_R' theta_R) / (4 (n_blocks - 1) sigma_R^2))

   (1 for a white error; blocks of 1 s are far longer than the remnant's correlation time), and
   divides ``g_L`` by it. This is the local approach's score
   test (Benveniste, Basseville & Moustakides 1987) for the least-squares criterion, and equals
   the Chow test of a structural break between the two windows. The equation-error fit is biased
   by the remnant (the reason for :mod:`hoid_fsim.ident.iv`), but a change of the pilot moves its
   pseudo-true parameter, and that is what the test sees: no unbiased estimate is needed. Why the
   ARX coefficients and not the four pilot parameters: the test then needs no d2c (undefined for
   a part of the coefficient space) and its covariance is the regression's own, known in closed
   form from the data, so nothing is learned of the pilot's noise but its level. The equation
   error is not white (the remnant is coloured and the pilot wanders), so ``g`` is not F(4, .)
   distributed even with ``kappa`` (its tail comes from the pilots' wander and lapses): ``h`` is
   set empirically for a false-alarm rate per hour on training pilots.

2b. **The pilot's own variation as the null** (``wander``, ``level``; the registry's ``LOOP-W``).
   The test above assumes constant parameters and a coloured error; a pilot's gains wander
   around a constant mean (tens of percent, over seconds), and a threshold set on one
   population's wander false-alarms on pilots who wander more. So the detector measures the
   wander on its own reference: per group of ``group`` s of the reference its own fit
   ``theta_g`` and equation-error level ``ln sigma_g^2``, and from them (``min_groups`` at least;
   else the last measurement is kept, across re-arms)::

       Omega  = mean_g (theta_g - theta_R)(theta_g - theta_R)' - kappa sigma_R^2 (mean_g M_g^-1 - M_R^-1)
       V     += M_L Omega M_L                            (negative directions of Omega clipped)
       vard   = max(var_g ln sigma_g^2, 0.01) (1 + 1 / m)

   a random-coefficient model (Swamy 1970): the groups' spread beyond their noise is the
   wander, at the groups' scale (conservative for longer windows, where it averages). With
   ``level`` the statistic also tests the equation error's level, ``d = ln(sigma_L^2 /
   sigma_R^2)``, against that variation: ``g_L = (z' V^-1 z + d^2 / vard) / 5``. The level
   follows the adaptation when the remnant is a share of the control activity (the simulator's
   rule; Levison's observation-noise model makes it so too): a detector that leans on it says so,
   and the benchmark shows it also on pilots whose level does not follow
   (``sweep-level-constant``).

3. **A broken loop.** A block with fewer than ``min_rows`` of its samples as regression rows (a
   gap, a stick let go or held by a stalled transport, rejected samples) restarts the reference
   after it, without an alarm: the loop's behaviour around an interruption is not the pilot's
   adaptation (a simulator that stalls and holds the stick for seconds leaves a transient that a
   test across it would read as one).

4. **Events and re-arming.** An alarm is an event: ``t_alarm`` (the block end), the onset ``t_d``
   (the start of the best test window of any length from one block: the change-point estimate)
   and the pilot parameters (d2c) of the reference and of the test window from the onset on. The
   reference is then dropped and a new one starts ``wait`` s later (the pilot settles into the
   new behaviour), so the next change can be detected.

It follows ``dt``: blocks, windows and the delay are in seconds; ``delay`` is the ARX delay
``(nk - 1) dt`` (the paper's 0.27 s: nk = 28 at 100 Hz).

One implementation, compiled (numba): :func:`_block_stats` computes a block's statistics from
its samples and the history before them, :func:`_step_block` steps one stream's test by one
block and :func:`_push` takes one sample (and steps at a block's end). Over the state of many
streams in shared arrays (:func:`fresh_state`), :func:`loop_ragged` runs blocks of samples of
several streams in one call (the batched monitor); the per-sample :class:`LoopDetector`,
:func:`loop_run` over recorded ``(e, u)`` arrays and :class:`LoopState` (one block at a time)
are one-stream views of the same calls, so they make the same decisions, bit for bit.

Examples
--------
>>> import numpy as np
>>> rng = np.random.default_rng(2)
>>> e = rng.normal(size=12000)
>>> u = np.zeros_like(e)
>>> for i in range(30, e.size):  # an ARX pilot whose gain doubles at 60 s
...     g = 2.0 if i >= 6000 else 1.0
...     u[i] = 1.2 * u[i - 1] - 0.5 * u[i - 2] + g * 0.05 * e[i - 28] + 0.01 * rng.normal()
>>> r = loop_run(e, u, LoopConfig(h=30.0), dt=0.01)
>>> [(round(ev.t_d), round(ev.t_alarm)) for ev in r.events]
[(60, 61)]
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..ident.d2c import d2c_arx
from ..params import DELAY, E_MAX, PARAMS, U_MAX, nk_at
from ..validate import check_fields, in_range, nonneg_finite, positive, positive_finite, unit
from .event import DetectionEvent, statistic_view
from .ragged import Rows

#: the public names: the configuration, the per-sample and batched forms, the recorded-run
#: replay (everything else, the compiled kernels among them, is this module's own)
__all__ = ["LoopConfig", "LoopDetector", "LoopRagged", "LoopResult", "LoopState", "loop_run", "block_stats"]

DU_IDLE = 1e-9  # the estimator's idle rule (its bounds: params.E_MAX, U_MAX)
PIVOT = 1e-12  # a window's M is singular when a Cholesky pivot falls below PIVOT * its diagonal

# one block's statistics in a row of 24: M (16, row-major), c (4), s, n, alpha = c' M^-1 c (the
# block's own fit), full (1 for a block with a fit of its own: at least 4 rows, M regular)
_M, _C, _S, _N, _A, _F, NB = 0, 16, 20, 21, 22, 23, 24
# a stream's integer state: samples taken, samples of the current block, blocks stepped, first
# block of the current reference; its float state: the statistic, kappa of the last best window
I_I, I_J, I_K, I_ARM = 0, 1, 2, 3
# ... and the pilot's own variation last measured on a reference (``wander``, ``level``): the
# wander covariance of theta (16), the variance of the log equation-error level (1), whether set
F_STAT, F_KAPPA, F_OMEGA, F_VARD, F_NULL, NF_LOOP = 0, 1, 2, 18, 19, 20
# the configuration in samples and blocks, as the kernels read it
C_B, C_NK, C_R, C_RMIN, C_LMIN, C_LMAX, C_W, C_WAIT, C_SKIP, C_G, C_MG, C_WANDER, C_LEVEL = range(13)
# one detection: stream, index of the block's last sample, test-window blocks of the onset, the
# statistic, theta of the reference and of the test window
EV = 12


@dataclass(frozen=True)
class LoopConfig:
    block: float = 1.0  # [s] one set of sufficient statistics per block
    ref: float = 60.0  # [s] longest reference window
    ref_min: float = 10.0  # [s] of reference before testing (at the start and after an alarm)
    L_min: float = 6.0  # [s] shortest test window: a change must persist (a lapse is shorter)
    L_max: float = 40.0  # [s] longest test window
    skip: float = 6.0  # [s] ignored at the start (the pilot's run-in)
    wait: float = 5.0  # [s] after an alarm before the new reference starts
    min_rows: float = 0.5  # share of a window's samples that must be regression rows
    delay: float = DELAY  # [s] the ARX delay (nk - 1) dt
    h: float = 10.8  # threshold on the statistic (the registry's: 1 false alarm per hour, seeds 11-12)
    # the null of a pilot whose behaviour wanders around a constant mean (step 2b of the docstring)
    wander: bool = False  # add the wander of theta measured on the reference's groups
    level: bool = False  # also test the equation error's level against its own variation
    group: float = 6.0  # [s] the reference's groups those are measured on
    min_groups: int = 3  # groups needed for a measurement (else the last one is used)

    def __post_init__(self):
        pf, nf = positive_finite, nonneg_finite
        check_fields(
            self,
            dict(
                block=pf,
                ref=pf,
                ref_min=pf,
                L_min=pf,
                L_max=pf,
                skip=nf,
                wait=nf,
                min_rows=unit,
                delay=nf,
                h=positive,
                group=pf,
                min_groups=in_range(2, 1000),
            ),
        )

    def with_(self, **kw) -> LoopConfig:
        return LoopConfig(**{**self.__dict__, **kw})

    def blocks(self, dt: float) -> dict:
        """The configuration in samples and blocks."""
        B = int(round(self.block / dt))
        nb = lambda s: max(1, int(round(s / self.block)))  # noqa: E731
        if B < 8 or nb(self.L_max) < nb(self.L_min) or nb(self.ref) < nb(self.ref_min):
            raise ValueError("block must be >= 8 dt, L_min <= L_max and ref_min <= ref")
        return {
            "B": B,
            "nk": nk_at(dt, self.delay),
            "R": nb(self.ref),
            "R_min": nb(self.ref_min),
            "L_min": nb(self.L_min),
            "L_max": nb(self.L_max),
            "skip": nb(self.skip),
            "wait": int(round(self.wait / self.block)),
            "G": nb(self.group),
        }

    def kernel_args(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(ci, cf)``: the configuration as the kernels read it."""
        b = self.blocks(dt)
        ci = np.zeros(13, np.int64)
        ci[C_B], ci[C_NK], ci[C_R], ci[C_RMIN] = b["B"], b["nk"], b["R"], b["R_min"]
        ci[C_LMIN], ci[C_LMAX], ci[C_W] = b["L_min"], b["L_max"], b["R"] + b["L_max"]
        ci[C_WAIT], ci[C_SKIP], ci[C_G], ci[C_MG] = b["wait"], b["skip"], b["G"], self.min_groups
        ci[C_WANDER], ci[C_LEVEL] = int(self.wander), int(self.level)
        return ci, np.array([self.min_rows, self.h])


def fresh_state(cfg: LoopConfig, dt: float, n: int = 1) -> list[np.ndarray]:
    """The state of ``n`` fresh streams: ``[ist, fst, buf, blk]`` (history samples NaN: nothing
    before the start)."""
    ci, _ = cfg.kernel_args(dt)
    hn = int(ci[C_NK]) + 1
    ist = np.zeros((n, 4), np.int64)
    ist[:, I_ARM] = ci[C_SKIP]
    fst = np.zeros((n, NF_LOOP))
    fst[:, F_KAPPA] = 1.0
    buf = np.full((n, 2, hn + int(ci[C_B])), np.nan)
    blk = np.zeros((n, int(ci[C_W]), NB))
    return [ist, fst, buf, blk]


@njit(cache=True, error_model="numpy")
def _chol(A, Lw) -> bool:
    """Cholesky factor of the 4x4 ``A`` into ``Lw`` (lower); False if a pivot is not above
    ``PIVOT`` times its diagonal entry (a singular or indefinite matrix)."""
    for i in range(4):
        for j in range(i + 1):
            v = A[i, j]
            for m in range(j):
                v -= Lw[i, m] * Lw[j, m]
            if i == j:
                if not (v > PIVOT * A[i, i]) or not (A[i, i] > 0.0):
                    return False
                Lw[i, i] = np.sqrt(v)
            else:
                Lw[i, j] = v / Lw[j, j]
        for j in range(i + 1, 4):
            Lw[i, j] = 0.0
    return True


@njit(cache=True, error_model="numpy")
def _cho_solve(Lw, b, x) -> None:
    """``x = A^-1 b`` from ``A``'s Cholesky factor."""
    for i in range(4):
        v = b[i]
        for m in range(i):
            v -= Lw[i, m] * x[m]
        x[i] = v / Lw[i, i]
    for i in range(3, -1, -1):
        v = x[i]
        for m in range(i + 1, 4):
            v -= Lw[m, i] * x[m]
        x[i] = v / Lw[i, i]


@njit(cache=True, error_model="numpy")
def _block_stats(e, u, lo, hi, nk, out) -> None:
    """The statistics (a row of ``NB``, without alpha and full) of the regression rows ``lo ..
    hi - 1`` of ``e``, ``u`` (at least ``nk + 1`` samples of history before ``lo``). A row counts
    when its samples are finite and within the estimator's bounds and neither the stick nor the
    delayed error is idle."""
    out[:] = 0.0
    for r in range(lo, hi):
        ok = True
        for q in (r, r - 1, r - 2):
            if not (np.abs(u[q]) <= U_MAX):  # False for NaN and inf
                ok = False
        for q in (r - nk + 1, r - nk, r - nk - 1):
            if not (np.abs(e[q]) <= E_MAX):
                ok = False
        if not ok:
            continue
        if np.abs(u[r] - u[r - 1]) <= DU_IDLE and np.abs(u[r - 1] - u[r - 2]) <= DU_IDLE:
            continue
        if np.abs(e[r - nk + 1] - e[r - nk]) <= DU_IDLE and np.abs(e[r - nk] - e[r - nk - 1]) <= DU_IDLE:
            continue
        p0, p1, p2, p3, y = -u[r - 1], -u[r - 2], e[r - nk], e[r - nk - 1], u[r]
        ph = (p0, p1, p2, p3)
        for i in range(4):
            for j in range(4):
                out[_M + 4 * i + j] += ph[i] * ph[j]
            out[_C + i] += ph[i] * y
        out[_S] += y * y
        out[_N] += 1.0


@njit(cache=True, error_model="numpy")
def _measure_null(ci, cf, blk, k_blocks, since, nul) -> None:
    """The pilot's own variation on the reference of the shortest test window, into ``nul``
    (``[Omega (16), vard, set]``), when it holds ``min_groups`` groups (else ``nul`` keeps the
    last measurement). The groups are the reference's last ``G``-block stretches; per group its
    own fit ``theta_g`` and equation-error level ``ln sigma_g^2``; over them the wander
    covariance ``Omega = mean (theta_g - theta_R)(theta_g - theta_R)' - kappa sigma_R^2 (mean
    M_g^-1 - M_R^-1)`` (the noise's share removed, negative directions clipped) and the level's
    variance ``max(var ln sigma_g^2, 0.01) (1 + 1 / m)``."""
    R, L_min, W, B, G, MG = ci[C_R], ci[C_LMIN], ci[C_W], ci[C_B], ci[C_G], ci[C_MG]
    min_rows = cf[0]
    Rs = min(R, since - L_min)
    ng = Rs // G
    if ng < MG:
        return
    a = k_blocks - L_min  # the reference's end (exclusive) and its groups' start
    b = a - ng * G
    MR, LR, Mg, Lg, X = (
        np.zeros((4, 4)),
        np.empty((4, 4)),
        np.empty((4, 4)),
        np.empty((4, 4)),
        np.empty((4, 4)),
    )
    cR, thR, cg, thg, col, sol = np.zeros(4), np.empty(4), np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    sR = nR = aR = fR = 0.0
    for t in range(b, a):
        j = t % W
        for i in range(4):
            for m in range(4):
                MR[i, m] += blk[j, _M + 4 * i + m]
            cR[i] += blk[j, _C + i]
        sR += blk[j, _S]
        nR += blk[j, _N]
        aR += blk[j, _A]
        fR += blk[j, _F]
    if fR < 2.0 or nR < min_rows * ng * G * B or not _chol(MR, LR):
        return
    _cho_solve(LR, cR, thR)
    fit = cR[0] * thR[0] + cR[1] * thR[1] + cR[2] * thR[2] + cR[3] * thR[3]
    sig2 = (sR - fit) / (nR - 4.0)
    if not sig2 > 0.0:
        return
    kappa = max(1.0, (aR - fit) / (4.0 * (fR - 1.0) * sig2))
    D = np.zeros((4, 4))  # sum of (theta_g - theta_R)(...)'
    Ninv = np.zeros((4, 4))  # sum of M_g^-1
    lv = np.empty(ng)
    m_ok = 0
    for g in range(ng):
        Mg[:, :] = 0.0
        cg[:] = 0.0
        sg = n_g = 0.0
        for t in range(b + g * G, b + (g + 1) * G):
            j = t % W
            for i in range(4):
                for m in range(4):
                    Mg[i, m] += blk[j, _M + 4 * i + m]
                cg[i] += blk[j, _C + i]
            sg += blk[j, _S]
            n_g += blk[j, _N]
        if n_g < max(min_rows * G * B, 8.0) or not _chol(Mg, Lg):
            continue
        _cho_solve(Lg, cg, thg)
        s2g = (sg - (cg[0] * thg[0] + cg[1] * thg[1] + cg[2] * thg[2] + cg[3] * thg[3])) / (n_g - 4.0)
        if not s2g > 0.0:
            continue
        for i in range(4):
            for m in range(4):
                D[i, m] += (thg[i] - thR[i]) * (thg[m] - thR[m])
        for jc in range(4):  # M_g^-1, column by column
            for i in range(4):
                col[i] = 1.0 if i == jc else 0.0
            _cho_solve(Lg, col, sol)
            for i in range(4):
                Ninv[i, jc] += sol[i]
        lv[m_ok] = np.log(s2g)
        m_ok += 1
    if m_ok < MG:
        return
    for jc in range(4):  # M_R^-1
        for i in range(4):
            col[i] = 1.0 if i == jc else 0.0
        _cho_solve(LR, col, sol)
        for i in range(4):
            X[i, jc] = sol[i]
    Om = D / m_ok - kappa * sig2 * (Ninv / m_ok - X)
    Om = 0.5 * (Om + Om.T)
    w, Q = np.linalg.eigh(Om)
    for i in range(4):
        for m in range(4):
            v = 0.0
            for q in range(4):
                v += Q[i, q] * max(w[q], 0.0) * Q[m, q]
            nul[4 * i + m] = v
    mu = 0.0
    for g in range(m_ok):
        mu += lv[g]
    mu /= m_ok
    var = 0.0
    for g in range(m_ok):
        var += (lv[g] - mu) ** 2
    var /= m_ok - 1.0
    nul[16] = max(var, 0.01) * (1.0 + 1.0 / m_ok)
    nul[17] = 1.0


@njit(cache=True, error_model="numpy")
def _scan(ci, cf, blk, k_blocks, since, L_lo, res, nul):
    """The best test window of at least ``L_lo`` blocks at this block end: its statistic ``g``
    (-1 when no window pair can be tested) and, in ``res``, ``[L, kappa, theta_R (4), theta_L
    (4)]``."""
    R, R_min, L_max, W, B = ci[C_R], ci[C_RMIN], ci[C_LMAX], ci[C_W], ci[C_B]
    min_rows = cf[0]
    have = nul[17] > 0.0  # a measurement of the pilot's own variation exists
    wander = ci[C_WANDER] == 1 and have
    level = ci[C_LEVEL] == 1 and have
    L_hi = min(L_max, since - R_min)
    if L_hi < L_lo:
        return -1.0
    nw = 0
    for L in range(L_lo, L_hi + 1):
        nw = max(nw, L + min(R, since - L))
    P = np.zeros((nw + 1, NB))  # prefix sums of the last nw blocks, oldest first
    for t in range(nw):
        j = (k_blocks - nw + t) % W
        for q in range(NB):
            P[t + 1, q] = P[t, q] + blk[j, q]
    MR, ML, LR, LL = np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4))
    LV, V, X = np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4))
    cR, cL, thR, thL, z = np.empty(4), np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    w, col, sol = np.empty(4), np.empty(4), np.empty(4)
    best = -1.0
    for L in range(L_lo, L_hi + 1):
        Rs = min(R, since - L)
        a = nw - L
        b = a - Rs
        nL = P[nw, _N] - P[a, _N]
        nR = P[a, _N] - P[b, _N]
        fR = P[a, _F] - P[b, _F]
        if fR < 2.0 or nL < min_rows * L * B or nR < min_rows * Rs * B:
            continue
        for i in range(4):
            for j in range(4):
                ML[i, j] = P[nw, _M + 4 * i + j] - P[a, _M + 4 * i + j]
                MR[i, j] = P[a, _M + 4 * i + j] - P[b, _M + 4 * i + j]
            cL[i] = P[nw, _C + i] - P[a, _C + i]
            cR[i] = P[a, _C + i] - P[b, _C + i]
        if not _chol(MR, LR) or not _chol(ML, LL):
            continue
        _cho_solve(LR, cR, thR)
        fit = cR[0] * thR[0] + cR[1] * thR[1] + cR[2] * thR[2] + cR[3] * thR[3]
        sig2 = (P[a, _S] - P[b, _S] - fit) / (nR - 4.0)
        kappa = max(1.0, (P[a, _A] - P[b, _A] - fit) / (4.0 * (fR - 1.0) * sig2))
        _cho_solve(LL, cL, thL)
        fitL = cL[0] * thL[0] + cL[1] * thL[1] + cL[2] * thL[2] + cL[3] * thL[3]
        sig2L = (P[nw, _S] - P[a, _S] - fitL) / (nL - 4.0)
        s2 = min(sig2, sig2L) if sig2L > 0.0 else sig2  # the two tests' larger statistic
        for i in range(4):
            v = cL[i]
            for j in range(4):
                v -= ML[i, j] * thR[j]
            z[i] = v
        for j in range(4):  # X = MR^-1 ML, column by column
            for i in range(4):
                col[i] = ML[i, j]
            _cho_solve(LR, col, sol)
            for i in range(4):
                X[i, j] = sol[i]
        for i in range(4):  # V = kappa s2 (ML + ML X)
            for j in range(4):
                v = ML[i, j]
                for m in range(4):
                    v += ML[i, m] * X[m, j]
                V[i, j] = kappa * s2 * v
        if wander:  # + ML Omega ML: the pilot's own wander of theta, at the groups' scale
            for i in range(4):
                for j in range(4):
                    v = 0.0
                    for m in range(4):
                        for q in range(4):
                            v += ML[i, m] * nul[4 * m + q] * ML[q, j]
                    V[i, j] += v
        if not _chol(V, LV):
            continue
        _cho_solve(LV, z, w)
        g = (z[0] * w[0] + z[1] * w[1] + z[2] * w[2] + z[3] * w[3]) / 4.0
        if level and sig2L > 0.0:  # and the level of the equation error against its own variation
            d = np.log(sig2L / sig2)
            g = (4.0 * g + d * d / nul[16]) / 5.0
        if np.isfinite(g) and g > best:
            best = g
            res[0], res[1] = L, kappa
            for i in range(4):
                res[2 + i] = thR[i]
                res[6 + i] = thL[i]
    return best


@njit(cache=True, error_model="numpy")
def _step_block(ci, cf, k, ist, fst, blk, row, i_end, ev, n_ev) -> int:
    """Step stream ``k`` by one block's statistics ``row`` (``NB``), whose last sample is
    ``i_end``; an alarm is written to ``ev[n_ev]``. Returns the new event count."""
    W, B, R_min, L_min = ci[C_W], ci[C_B], ci[C_RMIN], ci[C_LMIN]
    kb = ist[k, I_K]
    j = kb % W
    for q in range(NB):
        blk[k, j, q] = row[q]
    full = 0.0
    alpha = 0.0
    if row[_N] >= 4.0:
        Mb = np.empty((4, 4))
        Lw = np.empty((4, 4))
        cb = np.empty(4)
        xb = np.empty(4)
        for i in range(4):
            cb[i] = row[_C + i]
            for m in range(4):
                Mb[i, m] = row[_M + 4 * i + m]
        if _chol(Mb, Lw):
            _cho_solve(Lw, cb, xb)
            alpha = cb[0] * xb[0] + cb[1] * xb[1] + cb[2] * xb[2] + cb[3] * xb[3]
            full = 1.0
    blk[k, j, _A] = alpha
    blk[k, j, _F] = full
    kb += 1
    ist[k, I_K] = kb
    if row[_N] < cf[0] * B:
        # a broken loop (a gap, a held stick, rejected samples): what comes after it is not
        # compared with what came before; the reference starts again after this block
        ist[k, I_ARM] = max(ist[k, I_ARM], kb)
    since = kb - ist[k, I_ARM]
    fst[k, F_STAT] = 0.0
    if since >= R_min + L_min:
        res = np.empty(10)
        nul = fst[k, F_OMEGA:NF_LOOP]
        if ci[C_WANDER] == 1 or ci[C_LEVEL] == 1:
            _measure_null(ci, cf, blk[k], kb, since, nul)
        g = _scan(ci, cf, blk[k], kb, since, L_min, res, nul)
        if g >= 0.0:
            fst[k, F_KAPPA] = res[1]
        fst[k, F_STAT] = max(g, 0.0)
        if g > cf[1]:
            _scan(ci, cf, blk[k], kb, since, 1, res, nul)  # the onset: the best split of any length
            fst[k, F_KAPPA] = res[1]
            ev[n_ev, 0], ev[n_ev, 1], ev[n_ev, 2], ev[n_ev, 3] = k, i_end, res[0], g
            for i in range(8):
                ev[n_ev, 4 + i] = res[2 + i]
            n_ev += 1
            ist[k, I_ARM] = kb + ci[C_WAIT]
    return n_ev


@njit(cache=True, error_model="numpy")
def _push(ci, cf, k, e, u, ist, fst, buf, blk, row, ev, n_ev) -> int:
    """Stream ``k`` takes one sample (NaN: none); at a block's end its statistics step the
    test. Returns the new event count."""
    hn = ci[C_NK] + 1
    B = ci[C_B]
    j = ist[k, I_J]
    buf[k, 0, hn + j] = e
    buf[k, 1, hn + j] = u
    j += 1
    if j == B:
        _block_stats(buf[k, 0], buf[k, 1], hn, hn + B, ci[C_NK], row)
        n_ev = _step_block(ci, cf, k, ist, fst, blk, row, ist[k, I_I], ev, n_ev)
        for q in range(hn):  # the block's tail is the next one's history
            buf[k, 0, q] = buf[k, 0, B + q]
            buf[k, 1, q] = buf[k, 1, B + q]
        j = 0
    ist[k, I_J] = j
    ist[k, I_I] += 1
    return n_ev


@njit(cache=True, error_model="numpy")
def loop_ragged(slot, off, cnt, e, u, ci, cf, ist, fst, buf, blk, stat, ev) -> int:
    """Blocks of several streams in one call (the batched monitor): block ``b`` is stream
    ``slot[b]``'s samples ``e, u[off[b]:off[b]+cnt[b]]``; the statistic after each sample to the
    same entries of ``stat``, detections to ``ev`` (rows of ``EV``: stream, sample index of the
    alarm, onset blocks, statistic, theta_R, theta_L; room for one per block end). Returns the
    number of detections."""
    row = np.empty(NB)
    n_ev = 0
    for b in range(slot.shape[0]):
        k = slot[b]
        for t in range(off[b], off[b] + cnt[b]):
            n_ev = _push(ci, cf, k, e[t], u[t], ist, fst, buf, blk, row, ev, n_ev)
            stat[t] = fst[k, F_STAT]
    return n_ev


def ev_room(cnt, B: int) -> np.ndarray:
    """An event buffer for a call of :func:`loop_ragged` over blocks of ``cnt`` samples."""
    return np.empty((int(np.sum(cnt)) // B + len(cnt) + 1, EV))


def block_stats(e, u, nk: int, n_hist: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    """``(M, c, s, n)`` of the regression rows of samples ``n_hist ..`` of ``e``, ``u`` (the
    ``n_hist = nk + 1`` samples before them are history). Rows with a non-finite or out-of-bounds
    sample, or with an idle stick or display, do not count."""
    e = np.ascontiguousarray(e, float)
    u = np.ascontiguousarray(u, float)
    row = np.empty(NB)
    _block_stats(e, u, int(n_hist), e.size, int(nk), row)
    return row[_M:_C].reshape(4, 4).copy(), row[_C:_S].copy(), float(row[_S]), float(row[_N])


def _params(th: np.ndarray, dt: float) -> dict:
    ke, kd, wn, z, _ = d2c_arx(float(th[0]), float(th[1]), float(th[2]), float(th[3]), dt)
    return {p: float(v) for p, v in zip(PARAMS, (ke, kd, wn, z))}


def to_event(r: np.ndarray, B: int, dt: float, t0: float = 0.0) -> DetectionEvent:
    """A row of ``ev`` as a :class:`DetectionEvent` (times from ``t0``)."""
    i_end, L = int(r[1]), int(r[2])
    return DetectionEvent(
        t0 + (i_end + 1 - L * B) * dt, t0 + i_end * dt, _params(r[4:8], dt), _params(r[8:12], dt), float(r[3])
    )


class LoopState:
    """One stream's test, stepped one block's statistics at a time (:meth:`block`)."""

    def __init__(self, cfg: LoopConfig, dt: float):
        self.cfg, self.dt = cfg, dt
        b = cfg.blocks(dt)
        self.B, self.nk = b["B"], b["nk"]
        self.R, self.R_min, self.L_min, self.L_max = b["R"], b["R_min"], b["L_min"], b["L_max"]
        self.n_skip, self.wait = b["skip"], b["wait"]
        self.ci, self.cf = cfg.kernel_args(dt)
        self.ist, self.fst, self.buf, self.blk = fresh_state(cfg, dt)
        self._row = np.zeros(NB)
        self._ev = np.empty((1, EV))
        self.events: list[DetectionEvent] = []

    @property
    def stat(self) -> float:
        return float(self.fst[0, F_STAT])

    @property
    def kappa(self) -> float:
        """The variance inflation of the last best window (1: a white error)."""
        return float(self.fst[0, F_KAPPA])

    def block(self, M, c, s, n, i_end: int) -> float:
        """Step by one block's statistics, whose last sample is ``i_end``; returns ``g``."""
        r = self._row
        r[_M:_C], r[_C:_S], r[_S], r[_N] = np.ravel(M), c, s, n
        if _step_block(self.ci, self.cf, 0, self.ist, self.fst, self.blk, r, int(i_end), self._ev, 0):
            self.events.append(to_event(self._ev[0], self.B, self.dt))
        return self.stat


class _FirstEvent:
    """``t_d`` and ``t_alarm`` of the first of ``events`` (None before there is one)."""

    events: list[DetectionEvent]

    @property
    def t_d(self) -> float | None:
        return self.events[0].t_d if self.events else None

    @property
    def t_alarm(self) -> float | None:
        return self.events[0].t_alarm if self.events else None


@dataclass
class LoopResult(_FirstEvent):
    """A recorded run: its events, the statistic per block end and the first event's times."""

    events: list[DetectionEvent]
    stat: np.ndarray  # (n_blocks,) statistic at each block end
    block_end: np.ndarray  # (n_blocks,) sample index of each block end
    dt: float


def loop_run(e, u, cfg: LoopConfig, dt: float = 0.01) -> LoopResult:
    """Run the detector over one stream's recorded display error ``e`` and stick ``u``."""
    e = np.ascontiguousarray(e, float)
    u = np.ascontiguousarray(u, float)
    if e.shape != u.shape or e.ndim != 1:
        raise ValueError(f"e and u must be 1-D arrays of one length, got {e.shape} and {u.shape}")
    ci, cf = cfg.kernel_args(dt)
    B = int(ci[C_B])
    stat = np.empty(e.size)
    cnt = np.array([e.size], np.int64)
    ev = ev_room(cnt, B)
    ist, fst, buf, blk = fresh_state(cfg, dt)
    zero = np.zeros(1, np.int64)  # one stream (slot 0), one block of samples from offset 0
    n = loop_ragged(zero, zero, cnt, e, u, ci, cf, ist, fst, buf, blk, stat, ev)
    ends = np.arange(1, e.size // B + 1) * B - 1
    return LoopResult([to_event(r, B, dt) for r in ev[:n]], stat[ends], ends, dt)


class LoopDetector(_FirstEvent):
    """Per-sample form: ``update(t, sample)`` with a loop sample (attributes ``e``, ``u``);
    returns the statistic of the last finished block."""

    loop = True  # reads the loop's samples, not an estimate
    lam = None

    def __init__(
        self, cfg: LoopConfig, dt: float = 0.01, name: str = "LOOP", t0: float = 0.0, keep: bool = True
    ):
        self.cfg, self.dt, self.name, self.t0 = cfg, dt, name, t0
        self.ci, self.cf = cfg.kernel_args(dt)
        self.B = int(self.ci[C_B])
        self.state = fresh_state(cfg, dt)
        self._row = np.empty(NB)
        self._ev = np.empty((1, EV))
        self.keep = keep
        self.stats: array[float] = array("d")  # per sample (compact: an hour is 360000)
        self.events: list[DetectionEvent] = []

    def ragged(self, n: int) -> LoopRagged:
        """The batched form of ``n`` streams of this detector (:mod:`.ragged`)."""
        return LoopRagged(self, n)

    def update(self, t: float, x) -> float:
        ist, fst, buf, blk = self.state
        if _push(self.ci, self.cf, 0, float(x.e), float(x.u), ist, fst, buf, blk, self._row, self._ev, 0):
            self.events.append(to_event(self._ev[0], self.B, self.dt, self.t0))
        s = float(fst[0, F_STAT])
        if self.keep:
            self.stats.append(s)
        return s

    def view(self, state) -> dict:
        return statistic_view(self, state, self.cfg.h)


class LoopRagged(Rows):
    """Many streams' LOOP in shared rows (:mod:`.ragged`): :func:`loop_ragged` over each block of
    their samples, the numbers of :class:`LoopDetector` fed the same ones."""

    def __init__(self, d: LoopDetector, n: int):
        self.ci, self.cf, self.B, self.h = d.ci, d.cf, d.B, float(d.cfg.h)
        super().__init__(fresh_state(d.cfg, d.dt), n)

    def run(self, slot, off, cnt, e, u) -> tuple[np.ndarray, dict[int, list[np.ndarray]]]:
        """The statistic after each sample, and each slot's detections (rows of ``ev``)."""
        stat = np.empty(e.size)
        ev = ev_room(cnt, self.B)
        ist, fst, buf, blk = self.arrays
        n = loop_ragged(slot, off, cnt, e, u, self.ci, self.cf, ist, fst, buf, blk, stat, ev)
        by_slot: dict[int, list[np.ndarray]] = {}
        for r in ev[:n]:
            by_slot.setdefault(int(r[0]), []).append(r)
        return stat, by_slot

    def event(self, r: np.ndarray, dt: float, t0: float = 0.0) -> DetectionEvent:
        """One detection row of :meth:`run` as an event."""
        return to_event(r, self.B, dt, t0)
