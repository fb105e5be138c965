"""Online estimators of the pilot's parameters: per sample, in batches, and with a delay bank.

>>> import numpy as np
>>> from hoid_fsim.ident.estimator import OnlineEstimator
>>> est = OnlineEstimator(nk=28)
>>> rng = np.random.default_rng(0)
>>> e = rng.normal(size=3000)
>>> u = np.zeros(3000)                        # an exact ARX(2,2) with nk = 28
>>> for i in range(30, 3000):
...     u[i] = 1.5 * u[i - 1] - 0.6 * u[i - 2] + 0.05 * e[i - 28] + 0.03 * e[i - 29]
>>> for ei, ui in zip(e, u):
...     x = est.update(ei, ui)                # returns the current Estimate
>>> x.status.name, round(x.tau, 2), round(x.Ke, 6)   # Ke = (b0 + b1) / (1 + a1 + a2)
('OK', 0.27, 0.8)

All three forms run the same compiled step (:mod:`hoid_fsim.ident.rls`), so the per-sample
:class:`OnlineEstimator`, the many-stream :class:`BatchEstimator` and the :class:`DelayBank`
give the same numbers on the same data, bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..params import DELAY_RANGE, E_MAX, LAMBDA, U_MAX, nk_at
from .d2c import Status
from .rls import F_MSPE, F_STATUS, FIELDS, NF, rls_run, rls_update

_STATUS = tuple(Status)


@dataclass(frozen=True)
class Estimate:
    """One stream's estimate after one sample. Parameters are NaN unless ``status`` is OK
    (``Ke`` is kept as the DC gain whenever it exists); ``tau = (nk - 1) dt``."""

    Ke: float
    Kedot: float
    wnm: float
    zeta_nm: float
    a1: float
    a2: float
    b0: float
    b1: float
    pe: float  # a priori one-step prediction error
    mspe: float  # its exponentially weighted mean square (delay-selection criterion)
    vaf: float  # exponentially weighted variance accounted for, 1 - sum(pe^2) / sum(u^2)
    status: Status
    tau: float

    @classmethod
    def from_row(cls, row: np.ndarray) -> Estimate:
        vals = row.tolist()
        vals[F_STATUS] = Status(int(vals[F_STATUS]))
        return cls(*vals)

    def asdict(self) -> dict:
        d = {k: getattr(self, k) for k in FIELDS}
        d["status"] = self.status.name
        return d


class BatchEstimator:
    """RLS-ARX estimators for ``n`` independent streams (one nk per stream): the paper's.

    Parameters
    ----------
    n : number of streams.
    nk : ARX delay in samples (scalar or one per stream); continuous delay ``(nk - 1) dt``.
        None: the paper's 0.27 s at this ``dt`` (:func:`~hoid_fsim.params.nk_at`; 28 at 100 Hz).
    lam : forgetting factor (0.99609: a time constant of about 2.6 s at 100 Hz).
    p0 : initial covariance ``P = p0 I``; ``p_max`` bounds ``tr(P)`` (default ``4 p0``).
    e_max, u_max : samples beyond these magnitudes are rejected as absurd.
    du_idle : a stick whose last three samples differ by no more than this is idle (held).
    lam_sel : forgetting of the mean squared prediction error (delay selection; ~10 s).
    """

    def __init__(
        self,
        n: int = 1,
        nk=None,
        lam: float = LAMBDA,
        dt: float = 0.01,
        p0: float = 1e4,
        p_max: float | None = None,
        e_max: float = E_MAX,
        u_max: float = U_MAX,
        du_idle: float = 1e-9,
        lam_sel: float = 0.999,
    ):
        if not 0.0 < lam <= 1.0:
            raise ValueError(f"lam must be in (0, 1], got {lam}")
        if not 0.0 < lam_sel < 1.0:
            raise ValueError(f"lam_sel must be in (0, 1), got {lam_sel}")
        self.n = int(n)
        nk = nk_at(dt) if nk is None else nk
        self.nk = np.broadcast_to(np.asarray(nk, dtype=np.int64), (self.n,)).copy()
        if np.any(self.nk < 1):
            raise ValueError("nk must be >= 1")
        self.lam, self.dt, self.p0 = float(lam), float(dt), float(p0)
        self.p_max = float(p_max) if p_max is not None else 4.0 * p0
        self.e_max, self.u_max, self.lam_sel = float(e_max), float(u_max), float(lam_sel)
        self.du_idle = float(du_idle)
        self.reset()

    name = "rls"
    # the compiled kernels, called as kernel(e, u, *self.args, out) (a subclass brings its own)
    _kernel_update: Callable[..., None] = staticmethod(rls_update)
    _kernel_run: Callable[..., None] = staticmethod(rls_run)
    cfg: tuple
    args: tuple

    def reset(self) -> None:
        """Forget everything: theta = 0, P = p0 I, empty history, counters zero."""
        n, L = self.n, int(self.nk.max()) + 2
        self.theta = np.zeros((n, 4))
        self.P = np.tile(np.eye(4) * self.p0, (n, 1, 1))
        self.he = np.zeros((n, 2 * L))  # mirrored history rings (see rls._run_stream)
        self.hu = np.zeros((n, 2 * L))
        self.ist = np.zeros((n, 3), dtype=np.int64)  # pos (samples seen), head, valid history
        self.fst = np.zeros((n, 3))  # EW sums: pe^2, u^2, selection criterion
        self.samples = 0
        self.rejected = {Status.REJECTED_NONFINITE.name: 0, Status.REJECTED_RANGE.name: 0}
        self._out = np.empty((n, NF))
        self.cfg = (self.lam, self.p_max, self.e_max, self.u_max, self.du_idle, self.dt, self.lam_sel)
        self.args = (self.cfg, self.nk, self.theta, self.P, self.he, self.hu, self.ist, self.fst)

    def _count(self, status: np.ndarray) -> None:
        self.samples += status.size
        for st in (Status.REJECTED_NONFINITE, Status.REJECTED_RANGE):
            c = int(np.count_nonzero(status == st))
            if c:
                self.rejected[st.name] += c

    def update(self, e, u) -> np.ndarray:
        """One sample per stream (arrays of length n). Returns the estimates, array (n, NF);
        column names in :data:`FIELDS` (a view, overwritten by the next call)."""
        e = np.ascontiguousarray(e, dtype=float).reshape(self.n)
        u = np.ascontiguousarray(u, dtype=float).reshape(self.n)
        self._kernel_update(e, u, *self.args, self._out)
        self._count(self._out[:, F_STATUS])
        return self._out

    def run(self, e, u) -> dict[str, np.ndarray]:
        """Many samples per stream: ``e``, ``u`` of shape (n, T). Returns traces, dict of (n, T)
        arrays by field name (``status`` as int)."""
        e = np.ascontiguousarray(np.atleast_2d(e), dtype=float)
        u = np.ascontiguousarray(np.atleast_2d(u), dtype=float)
        if e.shape != u.shape or e.shape[0] != self.n:
            raise ValueError(f"e and u must both have shape ({self.n}, T); got {e.shape}, {u.shape}")
        out = np.empty(e.shape + (NF,))
        self._kernel_run(e, u, *self.args, out)
        self._count(out[..., F_STATUS])
        tr = {k: out[..., j] for j, k in enumerate(FIELDS)}
        tr["status"] = tr["status"].astype(np.int8)
        return tr

    def gap(self, streams=None, samples: int = 1) -> None:
        """Declare a gap of ``samples`` lost samples: the history is refilled before updates
        resume; theta and P are kept."""
        rows = slice(None) if streams is None else np.atleast_1d(streams)
        self.ist[rows, 2] = 0


class OnlineEstimator:
    """The per-sample estimator of one stream: ``update(e, u) -> Estimate``.

    Same parameters as :class:`BatchEstimator` (with ``n = 1``).
    """

    def __init__(self, nk: int | None = None, lam: float | None = None, dt: float = 0.01, batch=None, **kw):
        """``lam`` None: the estimator's own default (the paper's for the RLS)."""
        if lam is not None:
            kw["lam"] = lam
        self.batch = (batch or BatchEstimator)(1, nk=nk, dt=dt, **kw)
        self._e = np.empty(1)
        self._u = np.empty(1)

    def update(self, e: float, u: float) -> Estimate:
        """Feed one sample; returns the current estimate (a rejected sample: status says why)."""
        b = self.batch
        self._e[0] = e
        self._u[0] = u
        b._kernel_update(self._e, self._u, *b.args, b._out)
        vals = b._out[0].tolist()
        st = _STATUS[int(vals[F_STATUS])]
        vals[F_STATUS] = st
        b.samples += 1
        if st is Status.REJECTED_NONFINITE or st is Status.REJECTED_RANGE:
            b.rejected[st.name] += 1
        return Estimate(*vals)

    def reset(self) -> None:
        self.batch.reset()

    def gap(self, samples: int = 1) -> None:
        self.batch.gap(samples=samples)

    @property
    def row(self) -> np.ndarray:
        """The last estimate as a row of :data:`~hoid_fsim.ident.rls.FIELDS` (a view)."""
        return self.batch._out[0]

    @property
    def lam(self) -> float:
        return self.batch.lam

    @property
    def theta(self) -> np.ndarray:
        return self.batch.theta[0]

    @property
    def P(self) -> np.ndarray:
        return self.batch.P[0]

    @property
    def nk(self) -> int:
        return int(self.batch.nk[0])

    @property
    def rejected(self) -> dict:
        return self.batch.rejected


class DelayBank:
    """Online delay estimation: a bank of RLS-ARX models over a range of nk, run in parallel
    on the same data; the output is the model with the smallest recent mean squared one-step
    prediction error (exponential window ``lam_sel``), its ``tau = (nk - 1) dt`` the delay.

    ``n`` streams x ``len(nks)`` delays run as one :class:`BatchEstimator`; ``nks`` None: the
    delays of :data:`~hoid_fsim.params.DELAY_RANGE` at this ``dt`` (21 .. 39 at 100 Hz).
    """

    def __init__(
        self,
        n: int = 1,
        nks=None,
        lam: float | None = None,
        dt: float = 0.01,
        lam_sel: float | None = None,
        batch=None,
        **kw,
    ):
        """``batch``: the estimator class of every delay (default the RLS, :class:`BatchEstimator`;
        :class:`~hoid_fsim.ident.iv.IVBatch` for the IV); ``lam``, ``lam_sel`` None: that class's
        defaults."""
        if nks is None:
            nks = range(nk_at(dt, DELAY_RANGE[0]), nk_at(dt, DELAY_RANGE[1]) + 1)
        self.nks = np.asarray(list(nks), dtype=np.int64)
        self.n, self.D = int(n), self.nks.size
        kw.update({k: v for k, v in (("lam", lam), ("lam_sel", lam_sel)) if v is not None})
        self.est = (batch or BatchEstimator)(self.n * self.D, nk=np.tile(self.nks, self.n), dt=dt, **kw)
        self.choice = np.full(self.n, self.D // 2)

    def _select(self, mspe: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Index of the chosen delay per stream from the criterion, array (n, D) or (n, T, D)."""
        bad = ~np.isfinite(mspe) | (mspe <= 0)
        crit = np.where(bad, np.inf, mspe)
        j = np.argmin(crit, axis=-1)
        none = np.all(bad, axis=-1)
        return j, none

    def update(self, e, u) -> np.ndarray:
        """One sample per stream; returns the chosen models' estimates, array (n, NF)."""
        out = self.est.update(
            np.repeat(np.asarray(e, float), self.D), np.repeat(np.asarray(u, float), self.D)
        ).reshape(self.n, self.D, NF)
        j, none = self._select(out[:, :, F_MSPE])
        self.choice = np.where(none, self.choice, j)
        return out[np.arange(self.n), self.choice]

    def run(self, e, u) -> dict[str, np.ndarray]:
        """Many samples: ``e``, ``u`` (n, T) -> traces of the chosen models, (n, T) arrays."""
        e = np.atleast_2d(np.asarray(e, float))
        u = np.atleast_2d(np.asarray(u, float))
        tr = self.est.run(np.repeat(e, self.D, axis=0), np.repeat(u, self.D, axis=0))
        T = e.shape[1]
        mspe = tr["mspe"].reshape(self.n, self.D, T).transpose(0, 2, 1)
        j, none = self._select(mspe)
        # hold the last choice through samples where no model has a criterion yet
        for i in range(T):
            self.choice = np.where(none[:, i], self.choice, j[:, i])
            j[:, i] = self.choice
        rows = np.arange(self.n)[:, None] * self.D + j  # (n, T) row in the bank
        cols = np.arange(T)[None, :]
        return {k: v[rows, cols] for k, v in tr.items()}

    @property
    def rejected(self) -> dict:
        return {k: v // self.D for k, v in self.est.rejected.items()}


class OnlineDelayBank:
    """The per-sample form of a :class:`DelayBank` for one stream (``nk = "auto"``): the same
    interface as :class:`OnlineEstimator`."""

    nk = "auto"

    def __init__(self, lam: float | None = None, dt: float = 0.01, batch=None, **kw):
        self.bank = DelayBank(1, lam=lam, dt=dt, batch=batch, **kw)
        self.lam = self.bank.est.lam
        self._row = np.full(NF, np.nan)

    def update(self, e: float, u: float) -> Estimate:
        self._row = self.bank.update(np.array([e]), np.array([u]))[0]
        return Estimate.from_row(self._row)

    def gap(self, samples: int = 1) -> None:
        self.bank.est.gap(samples=samples)

    @property
    def row(self) -> np.ndarray:
        return self._row

    @property
    def rejected(self) -> dict:
        return self.bank.rejected
