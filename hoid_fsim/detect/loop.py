"""A change test on the loop's own data: the Chow (score) test of the pilot's ARX regression
between adjacent windows, re-arming after each alarm (beyond the paper; no I/O).

Why. Read by the GLR (:mod:`.glr`), the pilots' true parameters reveal most changes of an
hour's flight within 10 s and the RLS's estimates few (README, "Whole flights"): the limit is the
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
       V       = sigma_R^2 (M_L + M_L M_R^-1 M_L)          its covariance (white equation error)
       g_L     = z' V^-1 z / 4,    g = max_L g_L

   ``sigma_R^2`` is the reference fit's residual variance. The equation error is not white (the
   remnant is coloured, the pilot wanders within a run), which inflates the score's variance
   over ``sigma^2 M`` by a factor that depends on the pilot and on ``dt``. The detector measures
   it on the reference's own blocks, from their scores ``z_b = c_b - M_b theta_R``::

       kappa = max(1, sum_b z_b' (sigma_R^2 M_b)^-1 z_b / (4 (n_blocks - 1)))
             = max(1, (sum_b c_b' M_b^-1 c_b - c_R' theta_R) / (4 (n_blocks - 1) sigma_R^2))

   (1 for a white error; blocks of 1 s are far longer than the remnant's correlation time), and
   divides ``g_L`` by it. This is the local approach's score
   test (Benveniste, Basseville & Moustakides 1987) for the least-squares criterion, and equals
   the Chow test of a structural break between the two windows. The equation-error fit is biased
   by the remnant (the reason for :mod:`hoid_fsim.ident.iv`), but a change of the pilot moves its
   pseudo-true parameter, and that is what the test sees: no unbiased estimate is needed. Why the
   ARX coefficients and not the four pilot parameters: the test then needs no d2c (undefined for
   a part of the coefficient space) and its covariance is the regression's own, known in closed
   form from the data, so nothing is learned of the pilot's noise but ``sigma^2``. The equation
   error is not white (the remnant is coloured and the pilot wanders), so ``g`` is not F(4, .)
   distributed even with ``kappa`` (its tail comes from the pilots' wander and lapses): ``h`` is
   set empirically for a false-alarm rate per hour on training pilots.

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

One implementation: :class:`LoopState` steps one stream by one block's statistics;
:func:`block_stats` computes them from a block of samples and the history before it; the
per-sample :class:`LoopDetector` buffers a block and :func:`loop_run` runs recorded ``(e, u)``
arrays (the same calls, so the same decisions).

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

from dataclasses import dataclass

import numpy as np

from ..ident.d2c import d2c_arx
from ..params import PARAMS
from .event import DetectionEvent, statistic_view

E_MAX, U_MAX, DU_IDLE = 180.0, 100.0, 1e-9  # the estimator's bounds and idle rule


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
    delay: float = 0.27  # [s] the ARX delay (nk - 1) dt
    h: float = 10.4  # threshold on the statistic (the registry's: 1 false alarm per hour, seeds 11-12)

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
            "nk": int(round(self.delay / dt)) + 1,
            "R": nb(self.ref),
            "R_min": nb(self.ref_min),
            "L_min": nb(self.L_min),
            "L_max": nb(self.L_max),
            "skip": nb(self.skip),
            "wait": int(round(self.wait / self.block)),
        }


def block_stats(e, u, nk: int, n_hist: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    """``(M, c, s, n)`` of the regression rows of samples ``n_hist ..`` of ``e``, ``u`` (the
    ``n_hist = nk + 1`` samples before them are history). Rows with a non-finite or out-of-bounds
    sample, or with an idle stick or display, do not count."""
    e = np.asarray(e, float)
    u = np.asarray(u, float)
    i = np.arange(n_hist, e.size)
    with np.errstate(invalid="ignore"):
        oke = np.isfinite(e) & (np.abs(e) <= E_MAX)
        oku = np.isfinite(u) & (np.abs(u) <= U_MAX)
        e0 = np.where(oke, e, 0.0)
        u0 = np.where(oku, u, 0.0)
        ok = oku[i] & oku[i - 1] & oku[i - 2] & oke[i - nk] & oke[i - nk - 1] & oke[i - nk + 1]
        idle_u = (np.abs(u0[i] - u0[i - 1]) <= DU_IDLE) & (np.abs(u0[i - 1] - u0[i - 2]) <= DU_IDLE)
        idle_e = (np.abs(e0[i - nk + 1] - e0[i - nk]) <= DU_IDLE) & (
            np.abs(e0[i - nk] - e0[i - nk - 1]) <= DU_IDLE
        )
    r = i[ok & ~idle_u & ~idle_e]
    phi = np.stack([-u0[r - 1], -u0[r - 2], e0[r - nk], e0[r - nk - 1]], axis=1)
    y = u0[r]
    return phi.T @ phi, phi.T @ y, float(y @ y), float(r.size)


def _params(th: np.ndarray, dt: float) -> dict:
    ke, kd, wn, z, _ = d2c_arx(float(th[0]), float(th[1]), float(th[2]), float(th[3]), dt)
    return {p: float(v) for p, v in zip(PARAMS, (ke, kd, wn, z))}


class LoopState:
    """One stream's test, stepped one block's statistics at a time (:meth:`block`)."""

    def __init__(self, cfg: LoopConfig, dt: float):
        self.cfg, self.dt = cfg, dt
        b = cfg.blocks(dt)
        self.B, self.nk = b["B"], b["nk"]
        self.R, self.R_min, self.L_min, self.L_max = b["R"], b["R_min"], b["L_min"], b["L_max"]
        self.n_skip, self.wait = b["skip"], b["wait"]
        self.W = self.R + self.L_max  # blocks kept
        self.M = np.zeros((self.W, 4, 4))
        self.c = np.zeros((self.W, 4))
        self.s = np.zeros(self.W)
        self.n = np.zeros(self.W)
        self.alpha = np.zeros(self.W)  # c_b' M_b^-1 c_b (the block's own fit)
        self.full = np.zeros(self.W)  # 1 for a block with at least 4 rows (a fit of its own)
        self.k = 0  # blocks stepped
        self.armed_at = self.n_skip  # first block of the current reference
        self.stat = 0.0
        self.kappa = 1.0  # the variance inflation of the last best window (1: a white error)
        self.events: list[DetectionEvent] = []

    def block(self, M, c, s, n, i_end: int) -> float:
        """Step by one block's statistics, whose last sample is ``i_end``; returns ``g``."""
        j = self.k % self.W
        self.M[j], self.c[j], self.s[j], self.n[j] = M, c, s, n
        self.full[j] = float(n >= 4)
        self.alpha[j] = float(c @ np.linalg.pinv(M) @ c) if n >= 4 else 0.0
        self.k += 1
        if n < self.cfg.min_rows * self.B:
            # a broken loop (a gap, a held stick, rejected samples): what comes after it is not
            # compared with what came before; the reference starts again after this block
            self.armed_at = max(self.armed_at, self.k)
        since = self.k - self.armed_at
        self.stat = 0.0
        if since >= self.R_min + self.L_min:
            g, L, thR, thL = self._scan(since, self.L_min)
            self.stat = max(g, 0.0)
            if g > self.cfg.h:
                _, L, thR, thL = self._scan(since, 1)  # the onset: the best split of any length
                self.events.append(
                    DetectionEvent(
                        (i_end + 1 - L * self.B) * self.dt,
                        i_end * self.dt,
                        _params(thR, self.dt),
                        _params(thL, self.dt),
                        g,
                    )
                )
                self.armed_at = self.k + self.wait
        return self.stat

    def _scan(self, since: int, L_lo: int):
        """``(g, L, theta_R, theta_L)`` of the best test window of at least ``L_lo`` blocks."""
        Ls = np.arange(L_lo, min(self.L_max, since - self.R_min) + 1)
        if Ls.size == 0:
            return (-1.0, 0, None, None)
        Rs = np.minimum(self.R, since - Ls)
        nw = int((Ls + Rs).max())
        idx = np.arange(self.k - nw, self.k) % self.W  # oldest first
        cum = lambda a: np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a[idx], axis=0)])  # noqa: E731
        PM, Pc, Ps, Pn = cum(self.M), cum(self.c), cum(self.s), cum(self.n)
        Pa, Pf = cum(self.alpha), cum(self.full)
        a, b = nw - Ls, nw - Ls - Rs  # where each test / reference window starts
        ML, cL, nL = PM[nw] - PM[a], Pc[nw] - Pc[a], Pn[nw] - Pn[a]
        MR, cR, sR, nR = PM[a] - PM[b], Pc[a] - Pc[b], Ps[a] - Ps[b], Pn[a] - Pn[b]
        aR, fR = Pa[a] - Pa[b], Pf[a] - Pf[b]
        ok = (fR >= 2) & (nL >= self.cfg.min_rows * Ls * self.B) & (nR >= self.cfg.min_rows * Rs * self.B)
        ok &= np.linalg.cond(MR) < 1e12
        ok &= np.linalg.cond(ML) < 1e12
        g = np.full(Ls.size, -1.0)
        q = np.flatnonzero(ok)
        if q.size == 0:
            return (-1.0, 0, None, None)
        MRq, MLq = MR[q], ML[q]
        thR = np.linalg.solve(MRq, cR[q][:, :, None])[:, :, 0]
        fit = np.einsum("ij,ij->i", cR[q], thR)
        sig2 = (sR[q] - fit) / (nR[q] - 4.0)
        kappa = np.maximum(1.0, (aR[q] - fit) / (4.0 * (fR[q] - 1.0) * sig2))
        z = cL[q] - np.einsum("ijk,ik->ij", MLq, thR)
        V = (kappa * sig2)[:, None, None] * (MLq + MLq @ np.linalg.solve(MRq, MLq))
        with np.errstate(invalid="ignore", divide="ignore"):
            g[q] = np.einsum("ij,ij->i", z, np.linalg.solve(V, z[:, :, None])[:, :, 0]) / 4.0
        g = np.where(np.isfinite(g), g, -1.0)
        i = int(np.argmax(g))
        if g[i] < 0.0:
            return (-1.0, 0, None, None)
        thL = np.linalg.solve(ML[i], cL[i])
        iq = int(np.searchsorted(q, i))
        self.kappa = float(kappa[iq])
        return (float(g[i]), int(Ls[i]), thR[iq], thL)


@dataclass
class LoopResult:
    """A recorded run: its events, the statistic per block end and the first event's times."""

    events: list[DetectionEvent]
    stat: np.ndarray  # (n_blocks,) statistic at each block end
    block_end: np.ndarray  # (n_blocks,) sample index of each block end
    dt: float

    @property
    def t_d(self) -> float | None:
        return self.events[0].t_d if self.events else None

    @property
    def t_alarm(self) -> float | None:
        return self.events[0].t_alarm if self.events else None


def loop_run(e, u, cfg: LoopConfig, dt: float = 0.01) -> LoopResult:
    """Run the detector over one stream's recorded display error ``e`` and stick ``u``."""
    e = np.asarray(e, float)
    u = np.asarray(u, float)
    if e.shape != u.shape or e.ndim != 1:
        raise ValueError(f"e and u must be 1-D arrays of one length, got {e.shape} and {u.shape}")
    st = LoopState(cfg, dt)
    h = st.nk + 1
    pad = lambda x: np.r_[np.full(h, np.nan), x]  # noqa: E731  (no history before the start)
    ep, up = pad(e), pad(u)
    nb = e.size // st.B
    stat = np.zeros(nb)
    ends = np.arange(1, nb + 1) * st.B - 1
    for b in range(nb):
        sl = slice(b * st.B, (b + 1) * st.B + h)
        stat[b] = st.block(*block_stats(ep[sl], up[sl], st.nk, h), int(ends[b]))
    return LoopResult(st.events, stat, ends, dt)


class LoopDetector:
    """Per-sample form: ``update(t, sample)`` with a loop sample (attributes ``e``, ``u``);
    returns the statistic of the last finished block."""

    loop = True  # reads the loop's samples, not an estimate
    lam = None

    def __init__(
        self, cfg: LoopConfig, dt: float = 0.01, name: str = "LOOP", t0: float = 0.0, keep: bool = True
    ):
        self.cfg, self.dt, self.name, self.t0 = cfg, dt, name, t0
        self.st = LoopState(cfg, dt)
        self.hn = self.st.nk + 1
        self.e = np.full(self.hn + self.st.B, np.nan)  # the history, then the block
        self.u = np.full(self.hn + self.st.B, np.nan)
        self.i = 0
        self.keep = keep
        self.stats: list[float] = []

    def update(self, t: float, x) -> float:
        j = self.hn + self.i % self.st.B
        self.e[j], self.u[j] = float(x.e), float(x.u)
        if j == self.e.size - 1:
            self.st.block(*block_stats(self.e, self.u, self.st.nk, self.hn), self.i)
            self.e[: self.hn] = self.e[-self.hn :]  # the block's tail is the next one's history
            self.u[: self.hn] = self.u[-self.hn :]
        self.i += 1
        s = float(self.st.stat)
        if self.keep:
            self.stats.append(s)
        return s

    @property
    def events(self) -> list[DetectionEvent]:
        return [
            DetectionEvent(e.t_d + self.t0, e.t_alarm + self.t0, e.before, e.after, e.stat)
            for e in self.st.events
        ]

    @property
    def t_d(self) -> float | None:
        ev = self.st.events
        return self.t0 + ev[0].t_d if ev else None

    @property
    def t_alarm(self) -> float | None:
        ev = self.st.events
        return self.t0 + ev[0].t_alarm if ev else None

    def view(self, state) -> dict:
        return statistic_view(self, state, self.cfg.h)
