"""The seed paper's adaptation detectors (Sec. II.C): a reference band and a persistence window.

A parameter trace ``x`` (e.g. the estimated Kedot) is compared with a band ``center +- delta``.

- TICA: ``center`` is a reference trace, the per-subject average of the TI1 runs' traces,
  sample-aligned from the start of the measurement window.
- MA: ``center`` is the causal moving average of the trace itself over ``ns`` samples (Eq. 13),
  the current sample included; it is undefined until ``ns`` samples have been seen (and when
  fewer than half of them are valid).

Three levels, as in Figs. 11-12: *unfiltered* (outside the band now), *dT-filtered* (outside the
band continuously for longer than ``dT``), *step* (first occurrence, latched). The detection time
``t_d`` is the start of that dT window; ``t_alarm`` is when the online system knows (the sample at
which the run of outside samples first exceeds dT). A sample without an estimate (NaN: no ZOH
d2c existed) neither breaks nor extends a run of outside samples: it is held.

One compiled kernel serves the per-sample :class:`BandDetector` and the batch :func:`band_run`.
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from .event import DetectionEvent, latched
from .ragged import FIELD, Rows

#: the public names: the configuration, the per-sample and batched forms, the recorded-run
#: replay (everything else, the compiled kernels among them, is this module's own)
__all__ = ["BandDetector", "BandRagged", "BandResult", "BandState", "band_run", "n_persist"]

MODE_REF, MODE_MA = 0, 1


@njit(cache=True)
def _band_stream(k, x, ref, i0, T, mode, ns, delta, n_dT, dt, ring, ist, fst, center, level, o0):
    """Stream ``k`` over samples ``x[i0:i0+T]`` (and ``ref`` for MODE_REF); writes ``center`` and
    ``level`` (0 inside, 1 outside, 2 dT-filtered, -1 unknown) at ``o0:o0+T``.

    ist[k] = (i, run_start, t_d index, alarm index, ring head, ring valid count);
    fst[k] = (ring sum,).
    """
    i, run_start, i_d, i_alarm, head, nvalid = (
        ist[k, 0],
        ist[k, 1],
        ist[k, 2],
        ist[k, 3],
        ist[k, 4],
        ist[k, 5],
    )
    rsum = fst[k, 0]
    ringk = ring[k]
    for j in range(T):
        xi = x[i0 + j]
        valid = np.isfinite(xi)
        if mode == MODE_MA:
            old = ringk[head]
            if np.isfinite(old):
                rsum -= old
                nvalid -= 1
            ringk[head] = xi if valid else np.nan
            if valid:
                rsum += xi
                nvalid += 1
            head = head + 1 if head + 1 < ns else 0
            c = rsum / nvalid if (i >= ns - 1 and 2 * nvalid >= ns) else np.nan
        else:
            c = ref[i0 + j]
        center[o0 + j] = c
        if not (valid and np.isfinite(c)):
            lev = -1
        elif abs(xi - c) > delta:
            if run_start < 0:
                run_start = i
            lev = 1
            if i - run_start >= n_dT:  # outside for longer than dT
                lev = 2
                if i_alarm < 0:
                    i_alarm = i
                    i_d = run_start
        else:
            run_start = -1
            lev = 0
        level[o0 + j] = lev
        i += 1
    ist[k, 0], ist[k, 1], ist[k, 2], ist[k, 3], ist[k, 4], ist[k, 5] = (
        i,
        run_start,
        i_d,
        i_alarm,
        head,
        nvalid,
    )
    fst[k, 0] = rsum


@njit(cache=True, parallel=True)
def _band_batch(x, ref, mode, ns, delta, n_dT, dt, ring, ist, fst, center, level):
    n, T = x.shape
    xf = x.reshape(n * T)
    rf = ref.reshape(ref.shape[0] * ref.shape[1])
    cf = center.reshape(n * T)
    lf = level.reshape(n * T)
    for k in prange(n):  # ref is only read in MODE_REF, where it has the shape of x
        _band_stream(k, xf, rf, k * T, T, mode, ns, delta, n_dT, dt, ring, ist, fst, cf, lf, k * T)


@njit(cache=True)
def band_ragged(slot, off, cnt, x, mode, ns, delta, n_dT, dt, ring, ist, fst, center, level):
    """Blocks of several streams' samples in one call (the batched monitor; MA only: TICA's
    reference is indexed by the stream's own clock): block ``b`` is stream ``slot[b]``'s
    ``x[off[b]:off[b]+cnt[b]]``; the numbers of the per-sample detector."""
    for b in range(slot.shape[0]):
        o = off[b]
        _band_stream(slot[b], x, x, o, cnt[b], mode, ns, delta, n_dT, dt, ring, ist, fst, center, level, o)


def _state(n, ns):
    ist = np.zeros((n, 6), dtype=np.int64)
    ist[:, 1:4] = -1
    ring = np.full((n, max(ns, 1)), np.nan)
    return ring, ist, np.zeros((n, 1))


def n_persist(dT: float, dt: float) -> int:
    """Samples after the start of a run at which it is 'longer than dT'."""
    return int(np.floor(dT / dt + 1e-9))


@dataclass
class BandResult:
    """Batch result: arrays (n, T) and per-run indices (-1: none)."""

    center: np.ndarray
    level: np.ndarray  # 0 inside, 1 outside, 2 dT-filtered, -1 unknown
    i_d: np.ndarray
    i_alarm: np.ndarray
    dt: float

    @property
    def unfiltered(self) -> np.ndarray:
        return self.level >= 1

    @property
    def filtered(self) -> np.ndarray:
        return self.level == 2

    @property
    def step(self) -> np.ndarray:
        T = self.level.shape[1]
        idx = np.arange(T)[None, :]
        return (self.i_alarm[:, None] >= 0) & (idx >= self.i_alarm[:, None])

    def t_d(self, t0: float = 0.0) -> np.ndarray:
        return np.where(self.i_d >= 0, t0 + self.i_d * self.dt, np.nan)

    def t_alarm(self, t0: float = 0.0) -> np.ndarray:
        return np.where(self.i_alarm >= 0, t0 + self.i_alarm * self.dt, np.nan)


def band_run(x, delta: float, dT: float, dt: float = 0.01, ref=None, ns: int | None = None) -> BandResult:
    """Run TICA (``ref`` given, shape like x or (1, T)) or MA (``ns`` given) over traces x (n, T)."""
    x = np.ascontiguousarray(np.atleast_2d(x), dtype=float)
    n, T = x.shape
    if (ref is None) == (ns is None):
        raise ValueError("give either ref (TICA) or ns (MA)")
    if ref is not None:
        ref = np.ascontiguousarray(np.broadcast_to(np.atleast_2d(ref), (n, T)), dtype=float)
        mode, ns_ = MODE_REF, 1
    else:
        ref = np.zeros((1, 1))
        mode, ns_ = MODE_MA, int(ns or 0)
        if ns_ < 1:
            raise ValueError("ns must be >= 1")
    ring, ist, fst = _state(n, ns_)
    center = np.empty((n, T))
    level = np.empty((n, T), dtype=np.int8)
    _band_batch(x, ref, mode, ns_, float(delta), n_persist(dT, dt), dt, ring, ist, fst, center, level)
    return BandResult(center, level, ist[:, 2].copy(), ist[:, 3].copy(), dt)


@dataclass(frozen=True)
class BandState:
    """One sample of a detector: band, the three levels, and the first detection."""

    center: float
    delta: float
    unfiltered: bool
    filtered: bool
    step: bool
    t_d: float | None
    t_alarm: float | None


class BandDetector:
    """Per-sample TICA / MA detector on one parameter (``update(t, estimate)``).

    >>> det = BandDetector("Kedot", delta=0.012, dT=3.0, ns=1500, name="MA-Kedot")
    """

    lam = None  # reads the monitor's own estimator
    loop = False  # reads estimates (not the loop's samples)

    def __init__(
        self,
        param: str,
        delta: float,
        dT: float = 3.0,
        dt: float = 0.01,
        ref: np.ndarray | None = None,
        ns: int | None = None,
        name: str | None = None,
        t0: float = 0.0,
        keep: bool = True,
    ):
        if (ref is None) == (ns is None):
            raise ValueError("give either ref (TICA) or ns (MA)")
        self.param, self.delta, self.dT, self.dt, self.t0 = param, float(delta), float(dT), dt, t0
        self.name = name or f"{'TICA' if ref is not None else 'MA'}-{param}"
        self.mode = MODE_REF if ref is not None else MODE_MA
        self.ref = np.ascontiguousarray(ref, dtype=float) if ref is not None else None
        self.ns = int(ns) if ns is not None else 1
        self.ring, self.ist, self.fst = _state(1, self.ns)
        self._x = np.empty(1)
        self._r = np.empty(1)
        self._c = np.empty(1)
        self._l = np.empty(1, dtype=np.int8)
        self.n_dT = n_persist(dT, dt)
        self.keep = keep  # False: no per-sample history (a long-running monitor)
        self.levels: array[int] = array("b")  # per sample (compact)
        self.centers: array[float] = array("d")

    def ragged(self, n: int) -> BandRagged | None:
        """The batched form of ``n`` streams of this detector (:mod:`.ragged`); None for TICA,
        whose reference trace is per stream."""
        return BandRagged(self, n) if self.mode == MODE_MA else None

    def update(self, t: float, est) -> BandState:
        x = getattr(est, self.param) if not isinstance(est, (float, int)) else est
        i = int(self.ist[0, 0])
        self._x[0] = x
        if self.ref is not None:  # TICA: the reference trace at this sample
            self._r[0] = self.ref[i] if i < self.ref.size else np.nan
        _band_stream(
            0,
            self._x,
            self._r,
            0,
            1,
            self.mode,
            self.ns,
            self.delta,
            self.n_dT,
            self.dt,
            self.ring,
            self.ist,
            self.fst,
            self._c,
            self._l,
            0,
        )
        lev = int(self._l[0])
        if self.keep:
            self.levels.append(lev)
            self.centers.append(float(self._c[0]))
        i_d, i_a = int(self.ist[0, 2]), int(self.ist[0, 3])
        return BandState(
            float(self._c[0]),
            self.delta,
            lev >= 1,
            lev == 2,
            i_a >= 0,
            self.t0 + i_d * self.dt if i_d >= 0 else None,
            self.t0 + i_a * self.dt if i_a >= 0 else None,
        )

    @property
    def t_d(self) -> float | None:
        i = int(self.ist[0, 2])
        return self.t0 + i * self.dt if i >= 0 else None

    @property
    def t_alarm(self) -> float | None:
        i = int(self.ist[0, 3])
        return self.t0 + i * self.dt if i >= 0 else None

    @property
    def events(self) -> list[DetectionEvent]:
        return latched(self.t_d, self.t_alarm)

    def view(self, state: BandState | None) -> dict:
        """:class:`~hoid_fsim.contracts.BandView`: the band and the three levels of Figs. 11-12."""
        out = {"alarm": self.t_alarm is not None, "t_alarm": self.t_alarm, "t_d": self.t_d}
        if state is not None:
            out.update(
                center=state.center,
                delta=state.delta,
                level=2 if state.filtered else (1 if state.unfiltered else 0),
            )
        return out


class BandRagged(Rows):
    """Many streams' MA band detector in shared rows (:mod:`.ragged`): :func:`band_ragged` over each
    block of their estimates, the numbers of :class:`BandDetector` fed the same ones."""

    def __init__(self, d: BandDetector, n: int):
        self.d = d
        super().__init__([d.ring, d.ist, d.fst], n)

    def run(self, slot, off, cnt, rows_by_lam):
        d = self.d
        x = np.ascontiguousarray(rows_by_lam[d.lam][:, FIELD[d.param]])
        center = np.empty(x.size)
        level = np.empty(x.size, dtype=np.int8)
        ring, ist, fst = self.arrays
        band_ragged(slot, off, cnt, x, d.mode, d.ns, d.delta, d.n_dT, d.dt, ring, ist, fst, center, level)
        return center, level

    def clocks(self, slot):
        return self.arrays[1][slot][:, [0, 3, 2]]

    def view(self, out, r, alarm, t_alarm, t_d):
        center, level = out
        lev = int(level[r])
        return {
            "alarm": alarm,
            "t_alarm": t_alarm,
            "t_d": t_d,
            "center": float(center[r]),
            "delta": self.d.delta,
            "level": 2 if lev == 2 else (1 if lev >= 1 else 0),
        }
