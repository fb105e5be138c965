"""A self-calibrating multi-parameter CUSUM detector of pilot adaptation (beyond the paper).

Online, per sample, with no knowledge of M and no prior runs of the same pilot. For each
parameter trace ``x_p`` (any of Ke, Kedot, wnm, zeta_nm) it keeps a baseline from the run itself:
an exponentially weighted mean ``m_p`` and variance ``v_p`` (time constant ``Tb``; started from the
plain mean and variance of the first seconds after the estimator's own warm-up), which stops
learning while evidence of a change accumulates (so a slow change is not absorbed). The
standardised deviation ``z_p = (x_p - m_p) / sqrt(v_p)`` -- the scale is the estimate's own observed
variability -- drives two one-sided CUSUMs::

    g+_p = max(0, g+_p + z_p - k)          g-_p = max(0, g-_p - z_p - k)

An alarm is raised when the largest of them exceeds ``h``; ``t_alarm`` is that sample. The onset
estimate ``t_d`` is the *midpoint* of the observed change: scanning back from the alarm to the
last zero of the winning CUSUM, where the trace last crossed the level halfway between the
(frozen) baseline and its mean over the last 0.5 s. (Measured: a forward first-crossing rule and
one ignoring short dips were both worse on the training subjects.) (The classical last-zero
estimate marks where a gradual change *starts*, which for the slow sigmoid lies before M; the
midpoint is the natural onset of a sigmoid.) ``sign_p`` may restrict a parameter to one
direction. ``h`` is set for a chosen false-alarm rate on no-change data (:func:`calibrate_h`).

A sample without an estimate (NaN) is skipped for that parameter. With ``log = True`` the
detector runs on ``log(x)`` with a fixed ``scale``: relative changes, no variance to estimate
(the tuned default: the run's own variance made the standardisation unreliable).
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from ..validate import check_fields, nonneg_finite, positive, positive_finite
from .event import DetectionEvent, latched, statistic_view
from .metrics import no_change_peaks, threshold_for
from .ragged import FIELD, Rows

#: the public names: the configuration, the per-sample and batched forms, the recorded-run
#: replay (everything else, the compiled kernels among them, is this module's own)
__all__ = ["CusumConfig", "CusumDetector", "CusumRagged", "CusumResult", "cusum_run", "calibrate_h"]


@njit(cache=True)
def _cusum_stream(
    k, X, i0, T, P, kk, h, alpha, n_skip, n_init, freeze, scale, signs, ist, fst, ring, stat, o0
):
    """Stream ``k``: X (P, n*T) flat per parameter; stat out (n*T,).

    ist[k] = (i, i_alarm, i_onset, count...) ; fst[k] = per parameter (m, v, g+, g-, lz+, lz-, s, s2).
    """
    i = ist[k, 0]
    i_alarm = ist[k, 1]
    i_on = ist[k, 2]
    W = ring.shape[2]
    for j in range(T):
        best = 0.0
        for p in range(P):
            x = X[p, i0 + j]
            base = 8 * p
            ring[k, p, i % W] = x
            if not np.isfinite(x):
                continue
            if i < n_skip:
                continue
            cnt = ist[k, 3 + p]
            if cnt < n_init:  # initial baseline: plain mean and variance
                fst[k, base + 6] += x
                fst[k, base + 7] += x * x
                cnt += 1
                ist[k, 3 + p] = cnt
                mu = fst[k, base + 6] / cnt
                fst[k, base + 0] = mu
                fst[k, base + 1] = max(fst[k, base + 7] / cnt - mu * mu, 0.0)
                fst[k, base + 4] = i
                fst[k, base + 5] = i
                continue
            m = fst[k, base + 0]
            v = fst[k, base + 1]
            sd = scale if scale > 0 else (np.sqrt(v) if v > 0 else 1e-12)
            z = (x - m) / sd
            gp = fst[k, base + 2] + z - kk
            gm = fst[k, base + 3] - z - kk
            if gp <= 0.0 or signs[p] < 0:
                gp = 0.0
                fst[k, base + 4] = i
            if gm <= 0.0 or signs[p] > 0:
                gm = 0.0
                fst[k, base + 5] = i
            fst[k, base + 2] = gp
            fst[k, base + 3] = gm
            if gp < freeze and gm < freeze:  # learn the baseline only while there is no evidence
                d = x - m
                m += alpha * d
                v = (1.0 - alpha) * (v + alpha * d * d)
                fst[k, base + 0] = m
                fst[k, base + 1] = v
            if gp > best:
                best = gp
                if gp > h and i_alarm < 0:
                    i_alarm = i
                    i_on = _midpoint(ring, k, p, i, int(fst[k, base + 4]) + 1, m)
            if gm > best:
                best = gm
                if gm > h and i_alarm < 0:
                    i_alarm = i
                    i_on = _midpoint(ring, k, p, i, int(fst[k, base + 5]) + 1, m)
        stat[o0 + j] = best
        i += 1
    ist[k, 0] = i
    ist[k, 1] = i_alarm
    ist[k, 2] = i_on


@njit(cache=True)
def _midpoint(ring, k, p, i, i_zero, base):
    """Onset: scanning back from the alarm to the CUSUM's last zero, the sample after the last one
    on the baseline's side of the level halfway between the baseline and the trace's mean over
    the last 0.5 s."""
    W = ring.shape[2]
    lo = max(i_zero, i - W + 1)
    acc = 0.0
    cnt = 0
    for j in range(max(lo, i - 49), i + 1):
        v = ring[k, p, j % W]
        if np.isfinite(v):
            acc += v
            cnt += 1
    if cnt == 0:
        return lo
    level = acc / cnt
    mid = 0.5 * (base + level)
    s = 1.0 if level > base else -1.0
    for j in range(i, lo - 1, -1):
        v = ring[k, p, j % W]
        if np.isfinite(v) and s * (v - mid) <= 0.0:
            return j + 1
    return lo


@njit(cache=True, parallel=True)
def _cusum_batch(X, kk, h, alpha, n_skip, n_init, freeze, scale, signs, ist, fst, ring, stat):
    P, n, T = X.shape
    Xf = X.reshape(P, n * T)
    sf = stat.reshape(n * T)
    for k in prange(n):
        _cusum_stream(
            k, Xf, k * T, T, P, kk, h, alpha, n_skip, n_init, freeze, scale, signs, ist, fst, ring, sf, k * T
        )


@njit(cache=True)
def cusum_ragged(slot, off, cnt, X, kk, h, alpha, n_skip, n_init, freeze, scale, signs, ist, fst, ring, stat):
    """Blocks of several streams in one call (the batched monitor): block ``b`` is stream
    ``slot[b]``'s samples ``X[:, off[b]:off[b]+cnt[b]]``, its statistic to the same entries of
    ``stat``; the numbers of the per-sample detector."""
    P = X.shape[0]
    for b in range(slot.shape[0]):
        _cusum_stream(
            slot[b], X, off[b], cnt[b], P, kk, h, alpha, n_skip, n_init, freeze, scale, signs, ist, fst,
            ring, stat, off[b]
        )  # fmt: skip


@dataclass(frozen=True)
class CusumConfig:
    params: tuple = ("Kedot",)
    signs: tuple = ()  # per parameter +1 / -1 / 0 (two-sided, the default)
    k: float = 1.0  # slack, in units of the baseline std
    h: float = 40.0  # threshold
    Tb: float = 15.0  # [s] baseline time constant
    skip: float = 3.0  # [s] ignored at the start (the estimator's own warm-up)
    init: float = 7.0  # [s] of valid samples for the initial baseline
    freeze: float = 2.0  # the baseline stops learning while a CUSUM exceeds this
    scale: float = 0.0  # > 0: a fixed scale of z (e.g. on log traces); 0: the baseline's own std
    log: bool = False  # run on log(x) (relative changes; for positive parameters)

    def __post_init__(self):
        pf, nf = positive_finite, nonneg_finite
        check_fields(self, dict(k=nf, h=positive, Tb=pf, skip=nf, init=pf, freeze=pf, scale=nf))

    def with_(self, **kw) -> CusumConfig:
        d = {**self.__dict__, **kw}
        return CusumConfig(**d)


@dataclass
class CusumResult:
    stat: np.ndarray  # (n, T) the largest CUSUM per sample
    i_onset: np.ndarray  # (n,) -1: none
    i_alarm: np.ndarray
    dt: float

    def t_d(self, t0: float = 0.0) -> np.ndarray:
        return np.where(self.i_alarm >= 0, t0 + self.i_onset * self.dt, np.nan)

    def t_alarm(self, t0: float = 0.0) -> np.ndarray:
        return np.where(self.i_alarm >= 0, t0 + self.i_alarm * self.dt, np.nan)


def _prep(cfg: CusumConfig, dt: float):
    P = len(cfg.params)
    signs = np.array(cfg.signs if cfg.signs else (0,) * P, dtype=np.int64)
    if signs.size != P:
        raise ValueError("signs must have one entry per parameter")
    alpha = 1.0 - np.exp(-dt / cfg.Tb)
    return (P, signs, float(alpha), int(round(cfg.skip / dt)), max(2, int(round(cfg.init / dt))))


RING = 4000  # samples of history kept for the onset estimate (40 s at 100 Hz)


def _new_state(n, P):
    ist = np.zeros((n, 3 + P), dtype=np.int64)
    ist[:, 1:3] = -1
    return ist, np.zeros((n, 8 * P)), np.full((n, P, RING), np.nan)


def transform(cfg, x):
    """A parameter trace as the detector reads it: log(x) where x > 0 (else NaN) with ``cfg.log``,
    else x."""
    x = np.asarray(x, dtype=float)
    if cfg.log:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(x > 0, np.log(np.where(x > 0, x, 1.0)), np.nan)
    return x


def cusum_run(traces: dict, cfg: CusumConfig, dt: float = 0.01) -> CusumResult:
    """Run the detector over estimate traces (dict of (n, T) arrays by parameter name)."""
    P, signs, alpha, n_skip, n_init = _prep(cfg, dt)
    X = np.ascontiguousarray(
        np.stack([transform(cfg, np.atleast_2d(traces[p])) for p in cfg.params]), dtype=float
    )
    _, n, T = X.shape
    ist, fst, ring = _new_state(n, P)
    stat = np.empty((n, T))
    _cusum_batch(
        X,
        float(cfg.k),
        float(cfg.h),
        alpha,
        n_skip,
        n_init,
        float(cfg.freeze),
        float(cfg.scale),
        signs,
        ist,
        fst,
        ring,
        stat,
    )
    return CusumResult(stat, ist[:, 2].copy(), ist[:, 1].copy(), dt)


def calibrate_h(
    traces: dict, cfg: CusumConfig, fa_rate: float, dt: float = 0.01, t_end: np.ndarray | None = None
) -> float:
    """The threshold for a false-alarm rate ``fa_rate`` per run on no-change data.

    Runs the detector with an infinite threshold and takes the (1 - fa_rate) quantile of each
    run's largest statistic (up to ``t_end`` per run [s], e.g. some seconds before a known change
    in training runs)."""
    r = cusum_run(traces, cfg.with_(h=np.inf), dt)
    return threshold_for(no_change_peaks(r.stat, dt, t_end), fa_rate)


class CusumDetector:
    """Per-sample form: ``update(t, estimate)`` with an :class:`~hoid_fsim.ident.estimator.Estimate`."""

    lam = None  # reads the monitor's own estimator
    loop = False  # reads estimates (not the loop's samples)

    def __init__(
        self, cfg: CusumConfig, dt: float = 0.01, name: str = "CUSUM", t0: float = 0.0, keep: bool = True
    ):
        self.cfg, self.dt, self.name, self.t0 = cfg, dt, name, t0
        self.P, self.signs, self.alpha, self.n_skip, self.n_init = _prep(cfg, dt)
        self.ist, self.fst, self.ring = _new_state(1, self.P)
        self.X = np.empty((self.P, 1))
        self.s = np.empty(1)
        self.keep = keep  # False: no per-sample history (a long-running monitor)
        self.stats: array[float] = array("d")  # per sample (compact: an hour is 360000)

    def ragged(self, n: int) -> CusumRagged:
        """The batched form of ``n`` streams of this detector (:mod:`.ragged`)."""
        return CusumRagged(self, n)

    def update(self, t: float, est) -> float:
        log = self.cfg.log
        for j, p in enumerate(self.cfg.params):
            v = float(getattr(est, p))
            # the scalar form of transform (same ufunc, same numbers; a tenth of the cost)
            self.X[j, 0] = (np.log(v) if v > 0 else np.nan) if log else v
        _cusum_stream(
            0,
            self.X,
            0,
            1,
            self.P,
            float(self.cfg.k),
            float(self.cfg.h),
            self.alpha,
            self.n_skip,
            self.n_init,
            float(self.cfg.freeze),
            float(self.cfg.scale),
            self.signs,
            self.ist,
            self.fst,
            self.ring,
            self.s,
            0,
        )
        if self.keep:
            self.stats.append(float(self.s[0]))
        return float(self.s[0])

    @property
    def t_d(self) -> float | None:
        return self.t0 + int(self.ist[0, 2]) * self.dt if self.ist[0, 1] >= 0 else None

    @property
    def t_alarm(self) -> float | None:
        return self.t0 + int(self.ist[0, 1]) * self.dt if self.ist[0, 1] >= 0 else None

    @property
    def events(self) -> list[DetectionEvent]:
        return latched(self.t_d, self.t_alarm)

    def view(self, state) -> dict:
        return statistic_view(self, state, self.cfg.h)


class CusumRagged(Rows):
    """Many streams' CUSUM in shared rows (:mod:`.ragged`): :func:`cusum_ragged` over each block of
    their estimates, the numbers of :class:`CusumDetector` fed the same ones."""

    def __init__(self, d: CusumDetector, n: int):
        self.d = d
        super().__init__([d.ist, d.fst, d.ring], n)
        c = d.cfg
        self.args = (
            float(c.k),
            float(c.h),
            d.alpha,
            d.n_skip,
            d.n_init,
            float(c.freeze),
            float(c.scale),
            d.signs,
        )
        self.h = float(c.h)

    def run(self, slot, off, cnt, rows_by_lam):
        c = self.d.cfg
        rows = rows_by_lam[self.d.lam]
        X = np.empty((len(c.params), rows.shape[0]))
        for j, p in enumerate(c.params):
            X[j] = transform(c, rows[:, FIELD[p]])
        stat = np.empty(rows.shape[0])
        ist, fst, ring = self.arrays
        cusum_ragged(slot, off, cnt, X, *self.args, ist, fst, ring, stat)
        return stat

    def clocks(self, slot):  # (sample count, alarm index, onset index) per slot
        return self.arrays[0][slot, :3]

    def view(self, out, r, alarm, t_alarm, t_d):
        return {"alarm": alarm, "t_alarm": t_alarm, "t_d": t_d, "stat": float(out[r]), "h": self.h}
