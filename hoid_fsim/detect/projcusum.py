"""A projected multi-parameter CUSUM detector of pilot adaptation (beyond the paper).

The paper's conclusion asks for two things: use all four parameters at once, and use what the
estimator knows about its own uncertainty. This detector does both, online, per sample, with no
knowledge of M and no prior runs of the same pilot:

1. **A slower detection estimator.** The paper's RLS (lambda = 0.99609, a 2.6 s memory) is made
   for tracking; its estimates are noisy. The detector reads a second RLS-ARX with a longer memory
   (``lam``, 0.998-0.999: 5-10 s). Measured on the simulated experiment: the noise of log Kedot
   drops from 0.125 to 0.058 (lam 0.999) while the midpoint of a fast change comes about 0.9 s
   later. The monitor runs that estimator next to the paper's one (:attr:`ProjCusumDetector.lam`).

2. **All four parameters, projected on the direction of adaptation.** Each parameter is taken as
   ``y_p = log|x_p| / s_p``: relative changes, scaled by the estimate's own noise level ``s_p``
   (the standard deviation of ``log|x_p|`` on no-change data). The noise of the four is nearly
   uncorrelated (|r| < 0.2 except wnm-zeta_nm). One statistic is formed along a unit direction
   ``w``::

       s_t = sum_p w_p y_p            z_t = s_t - sum_p w_p m_p

   where ``m_p`` is the run's own baseline (the plain mean of ``init`` s of valid samples after
   ``skip`` s of estimator warm-up, then an exponentially weighted mean with time constant ``Tb``
   that stops learning while evidence accumulates, ``freeze``). ``s_p`` and ``w`` are learned on
   training subjects only (:func:`learn_scales`, :func:`learn_direction`: the median normalised
   change from before to after the transition, a linear discriminant with diagonal covariance).

3. **A two-sided CUSUM** on ``z_t`` with slack ``k`` (in noise units) and threshold ``h``, set for a
   chosen false-alarm rate on no-change data (:func:`calibrate_h`)::

       g+ = max(0, g+ + z - k)        g- = max(0, g- - z - k)       alarm: max(g+, g-) > h

   ``t_alarm`` is that sample. The onset ``t_d`` is found on the projected trace: scanning back
   from the alarm to the last zero of the winning CUSUM (or of a parallel CUSUM with the smaller
   slack ``k_onset``, whichever is earlier), the sample after the last one on the baseline's side
   of the level ``(1 - phi) * baseline + phi * (mean of the last 0.5 s)``.

A sample where any of the parameters has no estimate (NaN, e.g. a d2c status other than OK) is
skipped; the sample clock still advances.

>>> import numpy as np
>>> cfg = ProjCusumConfig(scales=(1.0, 1.0, 1.0, 1.0), weights=(0.0, 1.0, 0.0, 0.0), k=0.5, h=50.0)
>>> rng = np.random.default_rng(1)
>>> x = np.exp(0.05 * rng.normal(size=(4, 6000)))
>>> x[1, 4000:] *= np.e                      # Kedot: +1 in log units at 40 s
>>> r = projcusum_run({p: x[j] for j, p in enumerate(cfg.params)}, cfg)
>>> bool(40.0 <= r.t_d()[0] <= r.t_alarm()[0] < 41.0)
True
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

from ..params import PARAMS
from ..validate import (
    check_fields,
    finite,
    forgetting,
    in_range,
    nonneg,
    nonneg_finite,
    positive,
    positive_finite,
)
from .cusum import CusumResult
from .event import DetectionEvent, latched, statistic_view
from .metrics import no_change_peaks, threshold_for

#: the public names: the configuration, the per-sample and batched forms, the recorded-run
#: replay (everything else, the compiled kernels among them, is this module's own)
__all__ = [
    "ProjCusumConfig",
    "ProjCusumDetector",
    "ProjCusumResult",
    "projcusum_run",
    "features",
    "calibrate_h",
    "learn_scales",
    "learn_direction",
]

RING = 4000  # samples of the projected trace kept for the onset estimate (40 s at 100 Hz)
# integer state per stream: i, i_alarm, i_onset, n_init_seen, last zeros (g+, g-, g2+, g2-),
# events seen, the sample a re-armed baseline starts from
_I, _IA, _IO, _CNT, _LZP, _LZM, _LZP2, _LZM2, _NEV, _HOLD = range(10)
MAX_EVENTS = 1024  # per stream (a re-arming detector's detections kept)
# float state: g+, g-, g2+, g2-, then P baseline means, then P sums (initial baseline)
_GP, _GM, _GP2, _GM2 = range(4)


@njit(cache=True)
def _stream(
    k, Y, i0, T, w, kk, h, alpha, n_skip, n_init, freeze, phi, kon, wait, ist, fst, ring, ev, stat, o0
):
    """Stream ``k`` over ``T`` samples of ``Y`` (P, ...) from column ``i0``; stat out at ``o0``.
    ``wait`` < 0: the first alarm latches; else each alarm is an event in ``ev`` and the detector
    re-arms: new CUSUMs and a new baseline from ``wait`` samples after the alarm."""
    P = Y.shape[0]
    W = ring.shape[1]
    i = ist[k, _I]
    for j in range(T):
        ok = True
        s = 0.0
        for p in range(P):
            y = Y[p, i0 + j]
            if not np.isfinite(y):
                ok = False
            else:
                s += w[p] * y
        ring[k, i % W] = s if ok else np.nan
        gp, gm = fst[k, _GP], fst[k, _GM]
        if ok and i >= n_skip and i >= ist[k, _HOLD]:
            cnt = ist[k, _CNT]
            if cnt < n_init:  # initial baseline: the plain mean
                cnt += 1
                ist[k, _CNT] = cnt
                for p in range(P):
                    fst[k, 4 + P + p] += Y[p, i0 + j]
                    fst[k, 4 + p] = fst[k, 4 + P + p] / cnt
                ist[k, _LZP] = ist[k, _LZM] = ist[k, _LZP2] = ist[k, _LZM2] = i
            else:
                mb = 0.0
                for p in range(P):
                    mb += w[p] * fst[k, 4 + p]
                z = s - mb
                gp = gp + z - kk
                gm = gm - z - kk
                if gp <= 0.0:
                    gp = 0.0
                    ist[k, _LZP] = i
                if gm <= 0.0:
                    gm = 0.0
                    ist[k, _LZM] = i
                gp2 = fst[k, _GP2] + z - kon
                gm2 = fst[k, _GM2] - z - kon
                if gp2 <= 0.0:
                    gp2 = 0.0
                    ist[k, _LZP2] = i
                if gm2 <= 0.0:
                    gm2 = 0.0
                    ist[k, _LZM2] = i
                fst[k, _GP], fst[k, _GM], fst[k, _GP2], fst[k, _GM2] = gp, gm, gp2, gm2
                if gp < freeze and gm < freeze:  # learn the baseline only without evidence
                    for p in range(P):
                        fst[k, 4 + p] += alpha * (Y[p, i0 + j] - fst[k, 4 + p])
                if (ist[k, _IA] < 0 or wait >= 0) and (gp > h or gm > h):
                    up = gp > h
                    lz = min(ist[k, _LZP], ist[k, _LZP2]) if up else min(ist[k, _LZM], ist[k, _LZM2])
                    io = _onset(ring, k, i, lz + 1, mb, phi, 1.0 if up else -1.0)
                    if ist[k, _IA] < 0:
                        ist[k, _IA] = i
                        ist[k, _IO] = io
                    if wait >= 0:  # an event, then re-arm
                        ne = ist[k, _NEV]
                        if ne < ev.shape[1]:
                            ev[k, ne, 0] = io
                            ev[k, ne, 1] = i
                        ist[k, _NEV] = ne + 1
                        gp = gm = 0.0
                        fst[k, _GP] = fst[k, _GM] = fst[k, _GP2] = fst[k, _GM2] = 0.0
                        ist[k, _CNT] = 0
                        for p in range(P):
                            fst[k, 4 + P + p] = 0.0
                        ist[k, _HOLD] = i + 1 + wait
        stat[o0 + j] = max(gp, gm)
        i += 1
    ist[k, _I] = i


@njit(cache=True)
def _onset(ring, k, i, i_zero, base, phi, sg):
    W = ring.shape[1]
    lo = max(i_zero, i - W + 1)
    acc = 0.0
    c = 0
    for j in range(max(lo, i - 49), i + 1):
        v = ring[k, j % W]
        if np.isfinite(v):
            acc += v
            c += 1
    level = acc / c if c > 0 else base
    mid = (1.0 - phi) * base + phi * level
    for j in range(i, lo - 1, -1):
        v = ring[k, j % W]
        if np.isfinite(v) and sg * (v - mid) <= 0.0:
            return j + 1
    return lo


@njit(cache=True)
def _step(Y, w, par, ipar, ist, fst, ring, ev, stat):
    """One sample of stream 0 with the scalars packed (fewer arguments: a cheaper call)."""
    _stream(
        0,
        Y,
        0,
        1,
        w,
        par[0],
        par[1],
        par[2],
        ipar[0],
        ipar[1],
        par[3],
        par[4],
        par[5],
        ipar[2],
        ist,
        fst,
        ring,
        ev,
        stat,
        0,
    )


@njit(cache=True, parallel=True)
def _batch(Y, w, kk, h, alpha, n_skip, n_init, freeze, phi, kon, wait, ist, fst, ring, ev, stat):
    P, n, T = Y.shape
    Yf = Y.reshape(P, n * T)
    sf = stat.reshape(n * T)
    for k in prange(n):
        _stream(k, Yf, k * T, T, w, kk, h, alpha, n_skip, n_init, freeze, phi, kon, wait, ist, fst, ring, ev,
                sf, k * T)  # fmt: skip


@dataclass(frozen=True)
class ProjCusumConfig:
    params: tuple = PARAMS
    scales: tuple = (1.0, 1.0, 1.0, 1.0)  # s_p: noise std of log|x_p| on no-change data
    weights: tuple = (0.0, 1.0, 0.0, 0.0)  # the direction w (normalised to unit length)
    k: float = 5.0  # slack [noise units]
    h: float = 50.0  # threshold
    Tb: float = 40.0  # [s] baseline time constant
    skip: float = 6.0  # [s] ignored at the start (the detection estimator's warm-up)
    init: float = 7.0  # [s] of valid samples for the initial baseline
    freeze: float = 0.05  # the baseline stops learning while a CUSUM exceeds this
    k_onset: float = np.inf  # slack of the parallel onset CUSUM (inf: only the decision CUSUM)
    phi: float = 0.5  # the onset is where the trace crossed this fraction of the change
    lam: float = 0.999  # forgetting factor of the detection estimator this detector reads
    rearm: float = -1.0  # [s] < 0: the first alarm latches; else re-arm this long after each alarm

    def __post_init__(self):
        pf, nf = positive_finite, nonneg_finite
        check_fields(
            self,
            dict(
                scales=pf,
                weights=finite,
                k=nf,
                h=positive,
                Tb=pf,
                skip=nf,
                init=pf,
                freeze=pf,
                k_onset=nonneg,
                phi=in_range(0, 1, True, True),
                lam=forgetting,
                rearm=finite,
            ),
        )

    def with_(self, **kw) -> ProjCusumConfig:
        return ProjCusumConfig(**{**self.__dict__, **kw})

    def direction(self) -> np.ndarray:
        w = np.asarray(self.weights, float)
        n = np.linalg.norm(w)
        if w.size != len(self.params) or len(self.scales) != w.size or not n > 0:
            raise ValueError("weights and scales need one entry per parameter, weights not all 0")
        return w / n


def features(traces: dict, cfg: ProjCusumConfig) -> np.ndarray:
    """``(P, n, T)``: ``log|x_p| / s_p`` (NaN where there is no estimate)."""
    out = []
    for p, s in zip(cfg.params, cfg.scales):
        x = np.abs(np.atleast_2d(np.asarray(traces[p], float)))
        with np.errstate(divide="ignore", invalid="ignore"):
            out.append(np.where(x > 0, np.log(np.where(x > 0, x, 1.0)), np.nan) / float(s))
    return np.ascontiguousarray(np.stack(out))


def _prep(cfg: ProjCusumConfig, dt: float):
    return (
        cfg.direction(),
        float(1.0 - np.exp(-dt / cfg.Tb)),
        int(round(cfg.skip / dt)),
        max(2, int(round(cfg.init / dt))),
        int(round(cfg.rearm / dt)) if cfg.rearm >= 0 else -1,
    )


def _new_state(n: int, P: int):
    ist = np.zeros((n, 10), dtype=np.int64)
    ist[:, _IA] = ist[:, _IO] = -1
    return (
        ist,
        np.zeros((n, 4 + 2 * P)),
        np.full((n, RING), np.nan),
        np.full((n, MAX_EVENTS, 2), -1, np.int64),
    )


def _events(ist, ev, k: int, dt: float, t0: float = 0.0) -> list[DetectionEvent]:
    if ist[k, _NEV] == 0:  # latching (or no alarm yet): the first alarm, if any
        return latched(
            t0 + ist[k, _IO] * dt if ist[k, _IA] >= 0 else None,
            t0 + ist[k, _IA] * dt if ist[k, _IA] >= 0 else None,
        )
    m = min(int(ist[k, _NEV]), ev.shape[1])
    return [DetectionEvent(t0 + int(ev[k, j, 0]) * dt, t0 + int(ev[k, j, 1]) * dt) for j in range(m)]


@dataclass
class ProjCusumResult(CusumResult):
    """The result of a batch run: the log-Kedot CUSUM's fields (stat, i_onset, i_alarm, dt;
    ``t_d()`` and ``t_alarm()``: the first detection) and, per stream, every event."""

    events: list = field(default_factory=list)


def projcusum_run(traces: dict | None, cfg: ProjCusumConfig, dt: float = 0.01, Y=None) -> ProjCusumResult:
    """Run the detector over estimate traces (dict of (n, T) arrays by parameter name; they must
    come from an estimator with forgetting ``cfg.lam`` for the tuned numbers to hold)."""
    w, alpha, n_skip, n_init, wait = _prep(cfg, dt)
    if Y is None:
        if traces is None:
            raise ValueError("projcusum_run needs the estimate traces or their features Y")
        Y = features(traces, cfg)
    Y = np.ascontiguousarray(Y, dtype=float)
    P, n, T = Y.shape
    ist, fst, ring, ev = _new_state(n, P)
    stat = np.empty((n, T))
    _batch(
        Y,
        w,
        float(cfg.k),
        float(cfg.h),
        alpha,
        n_skip,
        n_init,
        float(cfg.freeze),
        float(cfg.phi),
        float(cfg.k_onset),
        wait,
        ist,
        fst,
        ring,
        ev,
        stat,
    )
    events = [_events(ist, ev, k, dt) for k in range(n)]
    return ProjCusumResult(stat, ist[:, _IO].copy(), ist[:, _IA].copy(), dt, events)


def calibrate_h(
    traces: dict,
    cfg: ProjCusumConfig,
    fa_rate: float,
    dt: float = 0.01,
    t_end: np.ndarray | None = None,
    Y=None,
) -> float:
    """The threshold for a false-alarm rate ``fa_rate`` per run on no-change data: the
    ``1 - fa_rate`` quantile of each run's largest statistic (up to ``t_end`` [s] per run)."""
    r = projcusum_run(traces, cfg.with_(h=np.inf), dt, Y=Y)
    return threshold_for(no_change_peaks(r.stat, dt, t_end), fa_rate)


def learn_scales(traces: dict, params=PARAMS, start: float = 10.0, dt: float = 0.01) -> tuple:
    """``s_p``: the median over runs of the std of ``log|x_p|`` from ``start`` s on (no-change
    runs, e.g. the training subjects' time-invariant runs)."""
    out = []
    i0 = int(round(start / dt))
    for p in params:
        x = np.abs(np.atleast_2d(np.asarray(traces[p], float)))[:, i0:]
        with np.errstate(divide="ignore", invalid="ignore"):
            y = np.where(x > 0, np.log(np.where(x > 0, x, 1.0)), np.nan)
        sd = np.array([np.nanstd(r) for r in y if np.isfinite(r).sum() > 10])
        if sd.size == 0:
            raise ValueError(f"no estimates of {p} to learn its noise scale from")
        out.append(float(np.median(sd)))
    return tuple(out)


def learn_direction(
    traces: dict, cfg: ProjCusumConfig, before: tuple, after: tuple, dt: float = 0.01
) -> tuple:
    """``w``: the median over runs of the normalised change ``median(y, after) - median(y, before)``
    (windows in s) on runs with a known change (training subjects only), as a unit vector."""
    Y = features(traces, cfg)
    sl = lambda a: slice(int(round(a[0] / dt)), int(round(a[1] / dt)))  # noqa: E731
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mu = np.nanmedian(np.nanmedian(Y[:, :, sl(after)], 2) - np.nanmedian(Y[:, :, sl(before)], 2), 1)
    if not np.all(np.isfinite(mu)) or not np.linalg.norm(mu) > 0:
        raise ValueError("no change to learn a direction from")
    return tuple(float(v) for v in mu / np.linalg.norm(mu))


class ProjCusumDetector:
    """Per-sample form: ``update(t, estimate)`` with an estimate from a ``cfg.lam`` estimator."""

    loop = False  # reads estimates (not the loop's samples)

    def __init__(
        self, cfg: ProjCusumConfig, dt: float = 0.01, name: str = "PCUSUM", t0: float = 0.0, keep: bool = True
    ):
        self.cfg, self.dt, self.name, self.t0 = cfg, dt, name, t0
        self.lam = cfg.lam
        self.w, self.alpha, self.n_skip, self.n_init, wait = _prep(cfg, dt)
        self.ist, self.fst, self.ring, self.ev = _new_state(1, len(cfg.params))
        self.Y = np.empty((len(cfg.params), 1))
        self.s = np.empty(1)
        self.par = np.array([cfg.k, cfg.h, self.alpha, cfg.freeze, cfg.phi, cfg.k_onset], float)
        self.ipar = np.array([self.n_skip, self.n_init, wait], np.int64)
        self._sc = [(p, float(sc)) for p, sc in zip(cfg.params, cfg.scales)]
        self.keep = keep
        self.stats: array[float] = array("d")  # per sample (compact: an hour is 360000)

    def update(self, t: float, est) -> float:
        Y = self.Y
        for j, (p, sc) in enumerate(self._sc):
            v = abs(float(getattr(est, p)))
            Y[j, 0] = math.log(v) / sc if 0.0 < v < math.inf else math.nan
        _step(Y, self.w, self.par, self.ipar, self.ist, self.fst, self.ring, self.ev, self.s)
        s = float(self.s[0])
        if self.keep:
            self.stats.append(s)
        return s

    @property
    def t_d(self) -> float | None:
        return self.t0 + int(self.ist[0, _IO]) * self.dt if self.ist[0, _IA] >= 0 else None

    @property
    def t_alarm(self) -> float | None:
        return self.t0 + int(self.ist[0, _IA]) * self.dt if self.ist[0, _IA] >= 0 else None

    @property
    def events(self) -> list[DetectionEvent]:
        return _events(self.ist, self.ev, 0, self.dt, self.t0)

    def view(self, state) -> dict:
        return statistic_view(self, state, self.cfg.h)
