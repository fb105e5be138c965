"""The online monitor of one pilot stream: estimator (and detectors), fed one sample at a time.

The same object runs inside ``hoid-fsim run`` (in-process) and inside the bus monitor node; it
only moves data between the estimator, the detectors and its trace buffer (no numerics of its own).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..contracts import Detector, DetectorView, StreamEstimator
from ..detect.event import LoopSample
from ..detect.names import DEFAULT_NAMES
from ..ident.d2c import Status
from ..ident.estimator import Estimate
from ..ident.rls import FIELDS, NF
from ..ident.select import make_estimator
from ..ident.summary import summarize_traces
from ..params import PARAMS, TRUTH, nk_at

ESTIMATOR_MODELS = {"rls": "ARX(2,2) RLS", "iv": "ARX(2,2) recursive IV, forcing-function instruments"}


def parse_nk(nk) -> int | str | None:
    """``'auto'``, a positive integer (from a CLI string), or None (the paper's 0.27 s at the
    stream's rate, :func:`~hoid_fsim.params.nk_at`)."""
    if nk is None:
        return None
    if isinstance(nk, str) and nk.strip().lower() == "auto":
        return "auto"
    try:
        v = int(nk)
    except (TypeError, ValueError):
        raise ValueError(f"--nk must be a whole number of samples or 'auto', got {nk!r}") from None
    if v < 1:
        raise ValueError(f"--nk must be >= 1, got {v}")
    return v


class Monitor:
    """Estimator (+ detectors) for one stream with a growing trace of every estimate."""

    def __init__(
        self,
        nk=None,
        lam: float | None = None,
        dt: float = 0.01,
        detectors=(),
        keep: bool = True,
        t0: float = 0.0,
        reference: dict | None = None,
        estimator: str = "rls",
        freqs=None,
        settings: dict | None = None,
    ):
        """``detectors``: names from :mod:`hoid_fsim.detect.registry` (TICA needs
        ``reference``). ``nk``: the ARX delay in samples, ``"auto"`` for the delay bank, or
        None for the paper's 0.27 s at this ``dt`` (28 samples at 100 Hz). ``keep``: store every
        estimate (for :meth:`traces`); a long-running bus monitor does not. ``t0``: the time of
        the first sample (detection times count from it). ``estimator``: ``rls`` (the paper's) or
        ``iv`` (:mod:`hoid_fsim.ident.iv`, which needs the forcing function's frequencies
        ``freqs`` [rad/s]; default the paper's). ``lam``: the estimator's forgetting factor
        (None: its own default, :func:`~hoid_fsim.ident.select.default_lam`). The detectors read
        the RLS estimates they were tuned on (:func:`~hoid_fsim.detect.registry.source_lam`).
        ``settings``: changes to the detectors' registered configurations, ``{name: {field:
        value}}`` (:func:`~hoid_fsim.detect.registry.parse_settings`)."""
        from ..detect.registry import make_detector
        from ..ident.select import default_lam

        nk = parse_nk(nk)
        self.nk = nk_at(dt) if nk is None else nk
        self.settings = settings or {}
        self.dt = dt
        self.keep = keep
        self.t0 = float(t0)
        self.lam = default_lam(estimator, lam)
        self.estimator = estimator
        kw = {"freqs": freqs} if estimator == "iv" and freqs is not None else {}
        self.est: StreamEstimator = make_estimator(self.nk, self.lam, dt, estimator, **kw)
        self.detectors: list[Detector] = [
            make_detector(n, dt, reference, t0=self.t0, keep=keep, settings=settings) for n in detectors
        ]
        # each detector reads the RLS it was tuned on: the paper's (lam None) or one of its own
        # memory (``d.lam``, e.g. the projected CUSUM's slower detection estimator). It is run
        # next to the monitor's estimator unless that one is the same RLS.
        self.det_est: dict[float, StreamEstimator] = {}
        self._sources = [self._source(d) for d in self.detectors]
        for dl in self._sources:
            if dl is not None and dl not in self.det_est:
                self.det_est[dl] = make_estimator(self.nk, dl, dt)
        self._det_x: dict[float, Estimate] = {}
        self._sample = LoopSample()  # what a ``loop`` detector reads (the loop's e, u)
        self.det_states: list = [None] * len(self.detectors)  # each detector's last output
        self._rows = np.empty((4096 if keep else 1, NF))
        self._n = 0  # rows in the trace buffer (all since the start, or since the last drain)
        self.i = 0
        self.last: Estimate | None = None

    def update(self, e: float, u: float) -> Estimate:
        self._sample.e, self._sample.u = e, u
        for dl, est in self.det_est.items():
            self._det_x[dl] = est.update(e, u)
        x = self.est.update(e, u)
        self._advance(self.est.row, x)
        return x

    def _advance(self, row, x) -> None:
        if self.keep:
            if self._n == self._rows.shape[0]:
                self._rows = np.concatenate([self._rows, np.empty_like(self._rows)])
            self._rows[self._n] = row
            self._n += 1
        t = self.t0 + self.i * self.dt
        for j, (d, dl) in enumerate(zip(self.detectors, self._sources)):
            src = self._sample if d.loop else x if dl is None else self._det_x[dl]
            self.det_states[j] = d.update(t, src)
        self.i += 1
        self.last = x

    def _source(self, d: Detector) -> float | None:
        """The forgetting factor of the extra RLS detector ``d`` reads, or None for the
        monitor's own estimate (or for a detector of the loop's samples)."""
        from ..detect.registry import source_lam

        if d.loop:
            return None
        lam = source_lam(d.lam, self.estimator, self.lam)
        return None if (lam == self.lam and self.estimator == "rls") else lam

    def skip(self, k: int = 1) -> None:
        """``k`` samples that never arrived (or were rejected): the estimator refills its
        history before it updates again (theta and P kept); the detectors see no estimate, so
        their sample clock stays on the stream's."""
        self.est.gap(int(k))
        row = np.full(NF, np.nan)
        row[FIELDS.index("status")] = Status.WARMUP.value
        x = Estimate.from_row(row)
        for dl, est in self.det_est.items():
            est.gap(int(k))
            self._det_x[dl] = x
        self._sample.e = self._sample.u = np.nan
        for _ in range(int(k)):
            self._advance(row, x)

    @property
    def rejected(self) -> dict:
        """The estimator's rejected samples by reason."""
        return self.est.rejected

    def views(self) -> dict[str, DetectorView]:
        """Each detector's view after the last sample (what the bus publishes)."""
        return {d.name: d.view(st) for d, st in zip(self.detectors, self.det_states)}

    def traces(self) -> dict[str, np.ndarray]:
        """Every estimate since the start (or since the last :meth:`drain`), by field, with
        ``t``."""
        if not self.keep:
            raise RuntimeError("this Monitor keeps no traces (keep=False)")
        rows = self._rows[: self._n]
        tr: dict[str, np.ndarray] = {k: rows[:, j].copy() for j, k in enumerate(FIELDS)}
        tr["status"] = tr["status"].astype(int)
        tr["t"] = self.t0 + np.arange(self.i - self._n, self.i) * self.dt
        return tr

    def forget_history(self) -> None:
        """Keep no more per-sample statistics in the detectors (their events are kept): a
        streamed flight reads its estimates through :meth:`drain` and nothing else per sample."""
        for d in self.detectors:
            if hasattr(d, "keep"):
                d.keep = False

    def drain(self) -> dict[str, np.ndarray]:
        """:meth:`traces`, then forgets them: a long flight's estimates a chunk at a time."""
        tr = self.traces()
        self._n = 0
        return tr

    def finish(self, res, digest: TraceDigest) -> None:
        """Add the estimates' summary to a :class:`RunResult` from what ``digest`` kept of the
        run's columns (and the estimate traces, when it kept everything)."""
        tail = digest.tail
        s = summarize_traces(tail["t"], tail, counts=digest.counts)
        last = tail["t"] >= tail["t"][-1] - 20.0 + 1e-9
        s["truth_last_20s"] = {k: float(np.median(tail[v][last])) for k, v in TRUTH.items()}
        s["status_codes"] = {int(st): st.name for st in Status}  # the recording's status_est column
        s["estimator"] = {
            "model": ESTIMATOR_MODELS[self.estimator],
            "name": self.estimator,
            "nk": self.nk,
            "lam": self.lam,
            "tau_convention": "tau = (nk - 1) dt",
        }
        M = res.summary.get("M")
        if M is not None:  # what the estimator saw around the event / transition
            near = digest.window(0)
            s["around_M"] = around(near, near, M)
        res.summary["estimates"] = s
        if digest.parts is not None:
            kept = digest.everything()
            res.extra["estimate_traces"] = {k: kept[k] for k in (*FIELDS, "t")}
        if self.detectors:
            if self.settings:
                res.summary["detector_settings"] = self.settings
            res.summary["detections"] = {d.name: d.t_d for d in self.detectors}
            res.summary["alarms"] = {d.name: d.t_alarm for d in self.detectors}
            res.summary["detection_events"] = {d.name: detection_events(d) for d in self.detectors}


class TraceDigest:
    """What a run's summary reads of its per-sample columns, kept while a flight streams by a
    chunk at a time: the count of each estimate status, the last ``last`` s, the samples in
    each of ``windows`` ([s], a sample either side to spare) and, with ``keep``, everything.
    A chunk is a dict of equal-length columns with ``t`` and ``status``."""

    def __init__(self, dt: float, last: float = 20.0, windows=(), keep: bool = False):
        self.m = int(np.ceil(last / dt)) + 2
        self.windows = [(a - dt, b + dt) for a, b in windows]
        self.counts: dict[int, int] = {}
        self.tail: dict[str, np.ndarray] = {}
        self.near: list[list[dict]] = [[] for _ in self.windows]
        self.parts: list[dict] | None = [] if keep else None

    def add(self, cols: dict[str, np.ndarray]) -> None:
        for st, c in zip(*np.unique(np.asarray(cols["status"]).astype(int), return_counts=True)):
            self.counts[int(st)] = self.counts.get(int(st), 0) + int(c)
        self.tail = {k: np.concatenate([self.tail[k], v])[-self.m :] if self.tail else v[-self.m :]
                     for k, v in cols.items()}  # fmt: skip
        t = cols["t"]
        for kept, (a, b) in zip(self.near, self.windows):
            m = (t >= a) & (t < b)
            if m.any():
                kept.append({k: v[m] for k, v in cols.items()})
        if self.parts is not None:
            self.parts.append(cols)

    @staticmethod
    def _joined(parts: list[dict]) -> dict[str, np.ndarray]:
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]} if parts else {}

    def window(self, k: int) -> dict[str, np.ndarray]:
        """The samples kept of window ``k`` (none: empty columns)."""
        return self._joined(self.near[k]) or {k: v[:0] for k, v in self.tail.items()}

    def everything(self) -> dict[str, np.ndarray]:
        """Every column, whole (``keep`` only)."""
        if self.parts is None:
            raise RuntimeError("this digest keeps only what the summary reads (keep=False)")
        return self._joined(self.parts)


def around(tr: dict, columns: dict, M: float, before=(-20.0, 0.0), after=(10.0, 30.0)) -> dict:
    """Median estimates (status OK) and truth in a window before M and one after it."""
    t = tr["t"]
    ok = tr["status"] == 0
    out = {}
    for label, (a, b) in (("before", before), ("after", after)):
        m = (t >= M + a) & (t < M + b)
        w: dict[str, Any] = {"window": [M + a, M + b]}
        for k in PARAMS:
            truth = TRUTH[k]
            v = tr[k][m & ok]
            w[k] = float(np.median(v)) if v.size else None
            w[f"{k}_true"] = float(np.median(columns[truth][m])) if m.any() else None
        w["rms_e"] = float(np.sqrt(np.mean(columns["e"][m] ** 2))) if m.any() else None
        out[label] = w
    return out


@dataclass(frozen=True)
class MonitorSpec:
    """Every setting of a monitor, in one frozen value that travels from the command line to
    the station core (no loose arguments): what each run's :class:`Monitor` is built with, and
    how a station's stream is watched. Called, it builds a monitor: ``spec(t0=0.0, dt_=None,
    freqs=None) -> Monitor`` (``dt_`` defaults to ``dt``; ``freqs``: the run's forcing
    frequencies, which the IV estimator uses: a run without them gets the paper's RLS,
    :meth:`estimator_for`). Build one with :func:`monitor_factory`, which checks the names,
    the estimator and the settings; the station fields are checked whenever a spec is made,
    :meth:`with_` included. Frozen, not deep: ``settings`` and ``reference`` are shared by the
    monitors it builds and must not be changed in place.

    The batched monitor (:class:`hoid_fsim.monitoring.bank.MonitorBank`) builds its shared
    state from the same fields."""

    nk: int | str | None = None  # ARX delay [samples], "auto" (a delay bank) or None (0.27 s)
    lam: float | None = None  # forgetting factor (None: the estimator's default)
    detectors: tuple[str, ...] = DEFAULT_NAMES
    dt: float = 0.01  # [s] sample time of a run that announces none
    keep: bool = True  # keep per-sample traces (False for a long-running bus monitor)
    reference: dict | None = None  # TICA's reference traces
    estimator: str = "rls"
    settings: dict = field(default_factory=dict)  # --set: {detector: {field: value}}
    needs_freqs: bool = True  # False: an IV without frequencies assumes the paper's
    # how a station's stream is watched (hoid_fsim.monitoring.station.StationMonitor)
    timeout: float = 1.0  # [s] without a sample: stream_lost
    max_gap: int = 500  # [samples] a longer gap restarts the estimator
    health_after: float = 2.0  # [s] without a usable estimate: estimator_health
    estimate_every: int = 1  # publish every n-th sample's estimate

    def __post_init__(self):
        for k in ("timeout", "max_gap", "health_after", "estimate_every"):
            v = getattr(self, k)
            whole = k in ("max_gap", "estimate_every")
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not v > 0
                or (whole and (not np.isfinite(v) or v != int(v)))
            ):
                raise ValueError(f"monitor {k} = {v!r}: a positive {'whole ' if whole else ''}number")
            if whole:
                object.__setattr__(self, k, int(v))

    def with_(self, **changes) -> MonitorSpec:
        return replace(self, **changes)

    def estimator_for(self, freqs) -> str:
        """The estimator of a run whose forcing frequencies are ``freqs``: the IV needs them (its
        instruments), so a run that does not announce them gets the paper's RLS."""
        return "rls" if self.estimator == "iv" and freqs is None and self.needs_freqs else self.estimator

    def __call__(self, t0: float = 0.0, dt_: float | None = None, freqs=None) -> Monitor:
        est = self.estimator_for(freqs)
        return Monitor(
            nk=self.nk,
            lam=self.lam if est == self.estimator else None,
            dt=self.dt if dt_ is None else dt_,
            detectors=self.detectors,
            keep=self.keep,
            t0=t0,
            reference=self.reference,
            estimator=est,
            freqs=freqs,
            settings=self.settings,
        )


def monitor_factory(
    nk=None,
    lam: float | None = None,
    detectors=DEFAULT_NAMES,
    dt: float = 0.01,
    keep: bool = True,
    reference: dict | None = None,
    estimator: str = "rls",
    settings=(),
    **station,
) -> MonitorSpec:
    """The one way to build monitors: a checked :class:`MonitorSpec` with these settings.
    ``detectors``: names from :mod:`hoid_fsim.detect.registry`, checked now, so that a bad name
    fails before any run starts, as does a bad ``estimator`` or a bad ``settings`` entry (``--set``
    strings ``DETECTOR.FIELD=VALUE`` or a parsed ``{name: {field: value}}``, for detectors in
    ``detectors`` only); ``keep=False`` for a long-running bus monitor (no traces); ``station``:
    how a station's stream is watched (``timeout``, ``max_gap``, ``health_after``,
    ``estimate_every``; see :class:`MonitorSpec`)."""
    from ..detect.names import check_names
    from ..detect.registry import check_settings
    from ..ident.select import batch_class, default_lam

    nk = parse_nk(nk)
    names = check_names(detectors)
    batch_class(estimator)  # a ValueError naming the choices
    own = check_settings(settings, names, dt)
    unknown = set(station) - {"timeout", "max_gap", "health_after", "estimate_every"}
    if unknown:
        raise TypeError(f"monitor_factory: unknown setting(s) {', '.join(sorted(unknown))}")
    spec = MonitorSpec(nk, default_lam(estimator, lam), tuple(names), dt, keep, reference, estimator, own)
    return spec.with_(**station) if station else spec


def detection_events(d: Detector) -> list[dict]:
    """Every detection of a detector (a re-arming one's with the parameters before and after)."""
    return [e.asdict() for e in d.events]
