"""A chi-square GLR detector of a change of the pilot's parameter vector in any direction, which
learns the pilot's own noise online and re-arms after each alarm (beyond the paper).

PCUSUM projects the four parameters on the direction of the H_c1 -> H_c2 adaptation learned on
training pilots: it sees a change in another direction (an elevator loss: both gains up) only
in part, and its noise scales are the training pilots'. This detector needs neither:

1. **Features and decimation.** ``y = log|x_p|`` for Ke, Kedot, wnm, zeta_nm (relative changes;
   NaN where there is no estimate), from a detection estimator with forgetting ``lam`` (as
   PCUSUM: a 10 s memory). The trace is averaged over blocks of ``block`` s; a parameter's
   block with fewer than ``min_valid`` of its samples valid is missing for that parameter (Kedot,
   wnm and zeta_nm have no value where the estimate has no continuous equivalent; Ke always has
   one), and a test uses the parameters that have values in both of its windows.

2. **Autocorrelation.** An exponentially forgetting RLS estimate is, to first order, white
   estimation noise through a first-order filter with pole ``lam`` per sample, so block means
   follow an AR(1) process with coefficient ``rho = lam ** (block / dt)`` (0.90 for lam 0.999 and
   1 s blocks at 100 Hz; it follows dt). Everything below uses that model instead of treating
   the trace as i.i.d. (which is what makes i.i.d. detectors false-alarm on it).

3. **Noise, learned online.** The covariance ``S`` of successive block differences
   ``d_k = y_k - y_(k-1)`` needs no baseline mean (a mean cancels), and for an AR(1) process
   ``Cov(y) = E[d d'] / (2 (1 - rho))``. It is the plain mean of the first ``n_init`` differences,
   then an exponentially weighted mean with time constant ``Tn``. A change must not teach the
   detector that the pilot is noisy: each difference is clipped to ``clip`` standard deviations
   before it is learned, and nothing is learned while the statistic is above ``freeze``.
   Off-diagonal correlations are shrunk by ``shrink``.

4. **The test** (Basseville & Nikiforov 1993, Sec. 7.2: GLR for a change of unknown magnitude
   and direction; here against a reference window rather than a known mean). At the end of each
   block, for every test window of the last ``L`` blocks (``L_min`` .. ``L_max`` s) against the
   reference of the up-to ``ref`` s before it (``L_min`` is the persistence an adaptation must
   have: the paper's dT plays that part for TICA / MA; the simulated pilots' lapses last about a
   second and are real, short changes, not adaptations)::

       D_L = soft(mean(y, test) - mean(y, reference), min_change)
       g_L = D_L' Cov(y)^-1 D_L / v(L, R)

   with ``v(L, R)`` the exact variance factor of the difference of two adjacent AR(1) means of
   ``L`` and ``R`` blocks. Without the dead zone ``soft(d, c) = sign(d) max(|d| - c, 0)`` this is
   chi-square with 4 d.o.f. on no-change data; the dead zone states the smallest adaptation
   worth an alert (``min_change``, in log units: 0.22 is 25 %). Real pilots wander by tens of
   percent within a run (the paper's Sec. V; the ``paper`` population); an adaptation to new
   dynamics changes a gain by a factor of 2-3 (Kedot x 2.3 from H_c1 to H_c2, the airframe
   events x 2-3), so the dead zone removes the wander, not the adaptations. The statistic is
   ``g = max_L g_L``; an alarm when ``g > h``. ``h`` is set for a false-alarm rate per hour of
   no-change flight on training pilots (:func:`threshold_per_hour`).

5. **Events and re-arming.** An alarm is an event: ``t_alarm`` (the end of the block), the onset
   ``t_d`` (the start of the best test window of any length from one block: the change-point
   estimate, which may be shorter than ``L_min``), and the parameters before (reference mean)
   and after (mean from the onset on). The detector then forgets its reference and, after ``wait``
   s (one time constant of its 10 s-memory estimator, which is still following the change: a
   reference built at once sees the rest of the same change as a second one), builds a new one
   (``ref_min`` s of blocks), so the new behaviour becomes the baseline and the next change can
   be detected; nothing is learned of the noise while it waits. ``t_d`` / ``t_alarm`` are the
   first event (the paper's per-run scoring); ``events`` lists them all.

One implementation: :class:`GlrState` steps a batch of streams one block at a time; the
per-sample :class:`GlrDetector` buffers a block and calls it with one stream, and
:func:`glr_run` calls it for a batch of recorded traces (bit for bit the same decisions).

>>> import numpy as np
>>> rng = np.random.default_rng(1)
>>> x = np.exp(0.03 * rng.normal(size=(4, 9000)))
>>> x[:2, 5000:] *= 1.3                      # Ke and Kedot up 30 % at 50 s (elevator loss-like)
>>> r = glr_run({p: x[j] for j, p in enumerate(PARAMS)}, GlrConfig(h=40.0, lam=0.99))
>>> [(round(e.t_d, 1), round(e.t_alarm, 1)) for e in r.events[0]]
[(50.0, 56.0)]
"""

from __future__ import annotations

import math
import warnings
from array import array
from dataclasses import dataclass

import numpy as np

from ..params import PARAMS
from ..validate import check_fields, forgetting, in_range, nonneg_finite, positive, positive_finite, unit
from .event import DetectionEvent, statistic_view
from .metrics import threshold_for

#: the public names: the configuration, the per-sample and batched forms, the recorded-run
#: replay (everything else, the compiled kernels among them, is this module's own)
__all__ = [
    "GlrConfig",
    "GlrDetector",
    "GlrResult",
    "GlrState",
    "glr_run",
    "features",
    "no_change_alarms",
    "threshold_per_hour",
    "variance_factor",
]


@dataclass(frozen=True)
class GlrConfig:
    params: tuple = PARAMS
    block: float = 1.0  # [s] one block mean per block
    ref: float = 30.0  # [s] longest reference window
    ref_min: float = 10.0  # [s] of reference before testing (at the start and after an alarm)
    L_min: float = 6.0  # [s] shortest test window: a change must persist (a lapse is shorter)
    L_max: float = 20.0  # [s] longest test window
    skip: float = 6.0  # [s] ignored at the start (the detection estimator's warm-up)
    wait: float = 10.0  # [s] after an alarm before the new reference starts (the estimator settles)
    Tn: float = 60.0  # [s] time constant of the noise covariance
    n_init: int = 8  # block differences before the noise is trusted
    shrink: float = 0.5  # factor on the off-diagonal noise correlations
    min_change: float = 0.22  # [log units] dead zone: smaller relative changes are ignored
    clip: float = 3.0  # [std] a block difference is clipped to this before it is learned
    freeze: float = 10.0  # the noise is not learned while the statistic is above this
    min_valid: float = 0.5  # share of valid samples a block needs
    median: bool = False  # block medians instead of means (robust to an estimator's spikes)
    h: float = 40.0  # threshold on the statistic
    lam: float = 0.999  # forgetting factor of the detection estimator this detector reads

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
                Tn=pf,
                n_init=pf,
                shrink=in_range(0, 1),
                min_change=nf,
                clip=pf,
                freeze=pf,
                min_valid=unit,
                h=positive,
                lam=forgetting,
            ),
        )

    def with_(self, **kw) -> GlrConfig:
        return GlrConfig(**{**self.__dict__, **kw})

    def blocks(self, dt: float) -> dict:
        """The configuration in samples per block and blocks."""
        B = int(round(self.block / dt))
        nb = lambda s: max(1, int(round(s / self.block)))  # noqa: E731
        if B < 1 or nb(self.L_max) < nb(self.L_min) or nb(self.ref) < nb(self.ref_min):
            raise ValueError("block must be >= dt, L_min <= L_max and ref_min <= ref")
        return {
            "B": B,
            "R": nb(self.ref),
            "R_min": nb(self.ref_min),
            "L_min": nb(self.L_min),
            "L_max": nb(self.L_max),
            "n_skip": int(round(self.skip / dt)),
            "wait": int(round(self.wait / self.block)),
            "rho": float(self.lam**B),
            "alpha": min(1.0, self.block / self.Tn),
        }


def variance_factor(L: int, R: int, rho: float) -> float:
    """``Var(mean of the last L - mean of the R before) / Var(y)`` for a stationary AR(1) ``y``
    with coefficient ``rho`` (exact, by summing the autocorrelation over both windows)."""
    idx = np.arange(L + R)
    lag = np.abs(idx[:, None] - idx[None, :])
    c = rho**lag
    a = np.r_[-np.full(R, 1.0 / R), np.full(L, 1.0 / L)]
    return float(a @ c @ a)


class GlrState:
    """The detector's state for ``n`` streams, stepped one block at a time (:meth:`block`)."""

    def __init__(self, n: int, cfg: GlrConfig, dt: float):
        self.cfg, self.dt, self.n = cfg, dt, n
        b = cfg.blocks(dt)
        self.B, self.R, self.R_min = b["B"], b["R"], b["R_min"]
        self.L_min, self.L_max, self.n_skip, self.wait = b["L_min"], b["L_max"], b["n_skip"], b["wait"]
        self.rho, self.alpha = b["rho"], b["alpha"]
        P = len(cfg.params)
        self.P = P
        self.W = self.R + self.L_max  # block history kept
        self.hist = np.full((n, self.W, P), np.nan)
        self.k = 0  # blocks stepped
        self.armed_at = np.zeros(n, np.int64)  # first block of the current reference
        self.prev = np.full((n, P), np.nan)
        self.S = np.zeros((n, P, P))  # covariance of block differences
        self.n_diff = np.zeros((n, P), np.int64)  # differences learned, per parameter
        self.stat = np.zeros(n)
        self.events: list[list[DetectionEvent]] = [[] for _ in range(n)]
        # v(L, R) for every window pair a test can use
        self.vf = np.array(
            [
                [variance_factor(L, R, self.rho) if min(L, R) >= 1 else np.inf for R in range(self.R + 1)]
                for L in range(self.L_max + 1)
            ]
        )
        self.cov_scale = 1.0 / (2.0 * (1.0 - self.rho))

    def block_means(self, Yb: np.ndarray) -> np.ndarray:
        """``(n, P)`` means of a block ``Yb`` (P, n, B); NaN where too few samples are valid."""
        ok = np.isfinite(Yb)
        cnt = ok.sum(axis=2)
        if self.cfg.median:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # a block with no value
                m = np.nanmedian(Yb, axis=2)
        else:
            s = np.where(ok, Yb, 0.0).sum(axis=2)
            with np.errstate(invalid="ignore", divide="ignore"):
                m = s / cnt
        return np.where(cnt >= self.cfg.min_valid * Yb.shape[2], m, np.nan).T

    def block(self, Yb: np.ndarray, i_end: int) -> None:
        """Step every stream by one block ``Yb`` (P, n, B) whose last sample is ``i_end``."""
        cfg = self.cfg
        x = self.block_means(Yb)
        self.hist[:, self.k % self.W] = x
        # noise: covariance of successive differences, per pair of parameters with values in both
        # blocks, frozen while evidence builds up and while the estimator follows a change
        d = x - self.prev
        ok = np.isfinite(d)
        learn = ok.any(axis=1) & (self.stat <= cfg.freeze) & (self.k >= self.armed_at)
        for j in np.flatnonzero(learn).tolist():
            m = ok[j]
            c = self.n_diff[j]
            dj = d[j]
            if np.all(c[m] >= cfg.n_init):  # robust: a change is not noise
                lim = cfg.clip * np.sqrt(np.diag(self.S[j]))
                dj = np.clip(dj, -lim, lim)
            pair = m[:, None] & m[None, :]
            cc = np.minimum(c[:, None], c[None, :])
            w = np.where(cc < cfg.n_init, 1.0 / (cc + 1.0), self.alpha)
            self.S[j] = np.where(pair, self.S[j] + w * (np.outer(dj, dj) - self.S[j]), self.S[j])
            self.n_diff[j] = c + m
        self.prev = x
        self.k += 1
        since = self.k - self.armed_at
        for j in range(self.n):
            self.stat[j] = 0.0
            if since[j] >= self.R_min + self.L_min and np.isfinite(x[j, 0]):
                self._test(j, int(since[j]), i_end)

    def _cov_inv(self, j: int, m: np.ndarray) -> np.ndarray:
        """The inverse covariance of the block means of parameters ``m`` (a mask)."""
        S = self.S[j][np.ix_(m, m)] * self.cov_scale
        sd = np.sqrt(np.clip(np.diag(S), 1e-300, None))
        C = S / np.outer(sd, sd)
        C = self.cfg.shrink * C + (1.0 - self.cfg.shrink) * np.eye(int(m.sum()))
        return np.linalg.inv(C) / np.outer(sd, sd)

    def _window(self, j: int, first: int, last: int) -> np.ndarray:
        """Blocks ``first`` .. ``last`` (inclusive, counted from 0 at the first block) of stream
        ``j``, from the ring."""
        idx = np.arange(first, last + 1) % self.W
        return self.hist[j, idx]

    def _scan(self, j: int, since: int, L_lo: int):
        """``(g, L, reference, test)`` of the best test window of at least ``L_lo`` blocks (the
        shortest of equals). Every window length at once: the test window is the last ``L``
        blocks, the reference the ``R = min(ref, since - L)`` before it, their means from prefix
        sums over the blocks they cover."""
        Ls = np.arange(L_lo, min(self.L_max, since - self.R_min) + 1)
        if Ls.size == 0:
            return (-1.0, 0, None, None)
        Rs = np.minimum(self.R, since - Ls)
        n = int((Ls + Rs).max())
        H = self._window(j, self.k - n, self.k - 1)  # (n, P), oldest first
        ok = np.isfinite(H)
        zero = np.zeros((1, self.P))
        cs = np.vstack([zero, np.cumsum(np.where(ok, H, 0.0), axis=0)])
        cn = np.vstack([zero, np.cumsum(ok, axis=0)])
        a, b = n - Ls, n - Ls - Rs  # rows where each test / reference window starts
        t_sum, t_cnt = cs[n] - cs[a], cn[n] - cn[a]
        r_sum, r_cnt = cs[a] - cs[b], cn[a] - cn[b]
        # a parameter takes part where it has values in at least half of each window
        m = (self.n_diff[j] >= self.cfg.n_init) & (t_cnt * 2 >= Ls[:, None]) & (r_cnt * 2 >= Rs[:, None])
        with np.errstate(invalid="ignore", divide="ignore"):
            D = t_sum / t_cnt - r_sum / r_cnt
        D = np.sign(D) * np.maximum(np.abs(D) - self.cfg.min_change, 0.0)
        g = np.full(Ls.size, -1.0)
        for key in np.unique(m, axis=0):
            if not key.any():
                continue
            rows = np.flatnonzero((m == key).all(axis=1))
            Dm = D[np.ix_(rows, np.flatnonzero(key))]
            q = np.einsum("ij,jk,ik->i", Dm, self._cov_inv(j, key), Dm)
            g[rows] = q / self.vf[Ls[rows], Rs[rows]]
        i = int(np.argmax(g))
        if g[i] < 0.0:
            return (-1.0, 0, None, None)
        L, R = int(Ls[i]), int(Rs[i])
        return (float(g[i]), L, H[n - L - R : n - L], H[n - L :])

    def _test(self, j: int, since: int, i_end: int) -> None:
        g, _, _, _ = self._scan(j, since, self.L_min)
        self.stat[j] = max(g, 0.0)
        if g <= self.cfg.h:
            return
        # the decision needs L_min blocks of persistence; the onset is the best split over every
        # window length (a change that has not yet filled L_min blocks when the alarm comes)
        _, L, ref, test = self._scan(j, since, 1)
        i_onset = i_end + 1 - L * self.B
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # NaN: no value in the window
            mb, ma = np.exp(np.nanmean(ref, axis=0)), np.exp(np.nanmean(test, axis=0))
        params = self.cfg.params
        self.events[j].append(
            DetectionEvent(
                i_onset * self.dt,
                i_end * self.dt,
                {p: float(v) for p, v in zip(params, mb)},
                {p: float(v) for p, v in zip(params, ma)},
                g,
            )
        )
        # re-arm: a new reference from the next block on, or once the estimator has had ``wait``
        # s to follow the change (a reference built while it still moves sees a second change)
        self.armed_at[j] = self.k + self.wait


def features(traces: dict, cfg: GlrConfig) -> np.ndarray:
    """``(P, n, T)``: ``log|x_p|`` (NaN where there is no estimate)."""
    out = []
    for p in cfg.params:
        x = np.abs(np.atleast_2d(np.asarray(traces[p], float)))
        with np.errstate(divide="ignore", invalid="ignore"):
            out.append(np.where((x > 0) & np.isfinite(x), np.log(np.where(x > 0, x, 1.0)), np.nan))
    return np.stack(out)


@dataclass
class GlrResult:
    """A batch run: every stream's events, the statistic per block end, and (like the CUSUMs'
    results) the first event's ``t_d()`` / ``t_alarm()``."""

    events: list[list[DetectionEvent]]
    stat: np.ndarray  # (n, n_blocks) statistic at each block end
    block_end: np.ndarray  # (n_blocks,) sample index of each block end
    dt: float

    def t_d(self, t0: float = 0.0) -> np.ndarray:
        return np.array([t0 + e[0].t_d if e else np.nan for e in self.events])

    def t_alarm(self, t0: float = 0.0) -> np.ndarray:
        return np.array([t0 + e[0].t_alarm if e else np.nan for e in self.events])


def glr_run(traces: dict, cfg: GlrConfig, dt: float = 0.01, Y=None) -> GlrResult:
    """Run the detector over estimate traces (dict of (n, T) arrays by parameter name, from an
    estimator with forgetting ``cfg.lam``)."""
    Y = features(traces, cfg) if Y is None else np.asarray(Y, float)
    P, n, T = Y.shape
    st = GlrState(n, cfg, dt)
    Y = Y.copy()
    Y[:, :, : st.n_skip] = np.nan
    nb = T // st.B
    stat = np.zeros((n, nb))
    ends = np.arange(1, nb + 1) * st.B - 1
    for b in range(nb):
        st.block(Y[:, :, b * st.B : (b + 1) * st.B], int(ends[b]))
        stat[:, b] = st.stat
    return GlrResult(st.events, stat, ends, dt)


def no_change_alarms(res: GlrResult, t_end: np.ndarray) -> np.ndarray:
    """Per run, the largest statistic at block ends before ``t_end`` [s] (for the threshold)."""
    t = (res.block_end + 1) * res.dt
    m = t[None, :] <= np.asarray(t_end, float)[:, None]
    return np.where(m, res.stat, 0.0).max(axis=1)


def threshold_per_hour(peaks: np.ndarray, seconds: np.ndarray, per_hour: float) -> float:
    """The threshold for ``per_hour`` false alarms per hour of no-change flight, from each
    run's largest no-change statistic ``peaks`` over ``seconds`` of tested flight: the per-run
    false-alarm rate is ``per_hour * median(seconds) / 3600``."""
    fa = per_hour * float(np.median(seconds)) / 3600.0
    return threshold_for(np.asarray(peaks, float), fa)


class GlrDetector:
    """Per-sample form: ``update(t, estimate)`` with an estimate from a ``cfg.lam`` estimator;
    returns the statistic of the last finished block."""

    loop = False  # reads estimates (not the loop's samples)

    def __init__(
        self, cfg: GlrConfig, dt: float = 0.01, name: str = "GLR", t0: float = 0.0, keep: bool = True
    ):
        self.cfg, self.dt, self.name, self.t0 = cfg, dt, name, t0
        self.lam = cfg.lam
        self.st = GlrState(1, cfg, dt)
        self.buf = np.full((len(cfg.params), 1, self.st.B), np.nan)
        self.i = 0
        self.keep = keep
        self.stats: array[float] = array("d")  # per sample (compact: an hour is 360000)

    def update(self, t: float, est) -> float:
        j = self.i % self.st.B
        if self.i >= self.st.n_skip:
            for p, name in enumerate(self.cfg.params):
                v = abs(float(getattr(est, name)))
                self.buf[p, 0, j] = math.log(v) if 0.0 < v < math.inf else math.nan
        else:
            self.buf[:, 0, j] = math.nan
        if j == self.st.B - 1:
            self.st.block(self.buf, self.i)
        self.i += 1
        s = float(self.st.stat[0])
        if self.keep:
            self.stats.append(s)
        return s

    @property
    def events(self) -> list[DetectionEvent]:
        return [
            DetectionEvent(e.t_d + self.t0, e.t_alarm + self.t0, e.before, e.after, e.stat)
            for e in self.st.events[0]
        ]

    @property
    def t_d(self) -> float | None:
        ev = self.st.events[0]
        return self.t0 + ev[0].t_d if ev else None

    @property
    def t_alarm(self) -> float | None:
        ev = self.st.events[0]
        return self.t0 + ev[0].t_alarm if ev else None

    def view(self, state) -> dict:
        return statistic_view(self, state, self.cfg.h)
