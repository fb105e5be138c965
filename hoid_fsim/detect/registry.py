"""Named detectors for the online monitor and ``--detect NAME`` (no I/O).

``PCUSUM`` (the projected four-parameter CUSUM) and ``CUSUM`` (log Kedot only) use the
configurations that ``hoid-fsim experiment --seed 0`` tuned on its training subjects, with their
thresholds set for a false-alarm rate on those subjects' no-change data (CUSUM 5 %; PCUSUM's
tuning chose 2 %); ``GLR`` (any direction, its noise learned in flight, re-arming; see
:mod:`.glr`) and ``LOOP`` (the same, tested on the loop's e and u rather than on estimates; see
:mod:`.loop`) have their stated defaults and a threshold for one false alarm per hour on
training seeds; ``MA-Kedot`` / ``MA-Ke`` are the paper's tuned MA detectors. TICA needs
reference runs (``--reference``).

A detector whose ``lam`` is not None reads an estimator with that forgetting factor (PCUSUM's
and GLR's slower detection estimator); :class:`~hoid_fsim.monitoring.stream.Monitor`,
:func:`detect_on_traces` and the experiment's analysis run it next to the paper's estimator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..params import BAND_DT, MA_NS, PARAMS
from .band import BandDetector
from .cusum import CusumConfig, CusumDetector
from .event import LoopSample
from .glr import GlrConfig, GlrDetector
from .loop import LoopConfig, LoopDetector
from .names import NAMES
from .projcusum import ProjCusumConfig, ProjCusumDetector

CUSUM_DEFAULT = CusumConfig(params=("Kedot",), k=0.15, Tb=10.0, h=590.076, scale=1.0, freeze=0.05, log=True)
#: ``hoid-fsim experiment --seed 0`` (paper population): tuned on training subjects 1-4 (see its
#: report.md)
PCUSUM_DEFAULT = ProjCusumConfig(
    scales=(0.299607, 0.0878525, 0.0858609, 0.104466),
    weights=(-0.699112, 0.713182, 0.0039048, -0.0509837),
    k=4.0,
    h=373.293,
    Tb=80.0,
    skip=6.0,
    init=7.0,
    freeze=0.05,
    k_onset=np.inf,
    phi=0.5,
    lam=0.999,
)


#: ``python benchmarks/tune_glr.py``: the threshold for one false alarm per hour of no-change flight
#: on training seeds 11-15 (paper population); everything else is the detector's stated default
GLR_DEFAULT = GlrConfig(h=26.99)

#: the loop-data test's stated defaults; ``h`` for one false alarm per hour of no-change flight on
#: training seeds 11-12 (``benchmarks/continuous_detection.py --detect LOOP --per-hour 1``)
LOOP_DEFAULT = LoopConfig(h=10.8)
#: LOOP whose null is the pilot's own variation (``wander``, ``level``: measured on its
#: reference); ``h``, ``wait`` and ``group`` set on the sweep's training points, training seeds
#: only (``benchmarks/tune_loop_w.py``)
LOOP_W_DEFAULT = LoopConfig(wander=True, level=True, wait=15.0, group=3.0, h=10.0)

#: the paper's band detectors: (method, parameter, delta) with dT = 3 s and, for MA, ns = 1500
BANDS = {
    "MA-Kedot": ("MA", "Kedot", 0.012),
    "MA-Ke": ("MA", "Ke", 0.025),
    "TICA-Kedot": ("TICA", "Kedot", 0.02),
    "TICA-Ke": ("TICA", "Ke", 0.05),
}


@dataclass(frozen=True)
class Tuning:
    """What a registered detector's configuration was tuned on: ``seeds`` of the simulated
    experiment (any population variant: one seed draws related pilots in every variant) and the
    ``variant`` and ``subjects`` used. A benchmark must not score on those seeds."""

    by: str
    variant: str | None = None
    seeds: tuple[int, ...] = ()
    subjects: tuple[int, ...] = ()


_SEED0 = Tuning(
    "hoid-fsim experiment --seed 0 --population paper: leave-one-subject-out "
    "cross-validation on training subjects 1-4",
    "paper",
    (0,),
    (1, 2, 3, 4),
)
_GLR = Tuning(
    "benchmarks/tune_glr.py: the threshold for 1 false alarm per hour of no-change "
    "flight, seeds 11-15 --population paper, all subjects",
    "paper",
    tuple(range(11, 16)),
)
_LOOP = Tuning(
    "benchmarks/continuous_detection.py --detect LOOP --per-hour 1: the threshold for 1 false "
    "alarm per hour of TI1 and TI2 flight, seeds 11-12 --population paper, all subjects",
    "paper",
    (11, 12),
)
_LOOP_W = Tuning(
    "benchmarks/tune_loop_w.py: the threshold for at most 1 false alarm per hour of constant H_c1 and H_c2 "
    "flight on every training sweep point (the nine train-*), seeds 11-14, all subjects, with a margin (h 10 "
    "where 9 was the least, on the slow wander of train-ind-18-T12; groups of 3 s, where on the eight points "
    "before it 4 s groups found fewer changes and 6 s groups held at no h up to 11 on train-rem-tau05-o2)",
    "train-*",
    (11, 12, 13, 14),
)
_PAPER = Tuning("the paper's own tuning on its eight real pilots (Sec. IV.E.2); no simulated seed")


@dataclass(frozen=True)
class DetectorSpec:
    """A detector as the registry knows it: ``name``, a ``factory(dt, t0=0.0, keep=True) ->
    detector`` (a :class:`~hoid_fsim.contracts.Detector`), and what tuned it (``tuning``: the
    benchmark refuses its seeds). A shipped detector gives its class and registered
    configuration instead of a factory (``cls``, ``config``: what ``--set NAME.FIELD=VALUE``
    changes), or for a band detector its ``band`` (method, parameter, delta)."""

    name: str
    factory: Any = None
    tuning: Tuning = Tuning("not tuned on simulated seeds")
    config: Any = None
    cls: Any = None
    band: tuple[str, str, float] | None = None


#: every shipped detector, in the order of :data:`~hoid_fsim.detect.names.NAMES` (which the
#: command line reads without importing any numerics; a test holds the two together)
SHIPPED = (
    DetectorSpec("PCUSUM", tuning=_SEED0, config=PCUSUM_DEFAULT, cls=ProjCusumDetector),
    DetectorSpec("CUSUM", tuning=_SEED0, config=CUSUM_DEFAULT, cls=CusumDetector),
    DetectorSpec("GLR", tuning=_GLR, config=GLR_DEFAULT, cls=GlrDetector),
    DetectorSpec("LOOP", tuning=_LOOP, config=LOOP_DEFAULT, cls=LoopDetector),
    DetectorSpec("LOOP-W", tuning=_LOOP_W, config=LOOP_W_DEFAULT, cls=LoopDetector),
    *(DetectorSpec(name, tuning=_PAPER, band=band) for name, band in BANDS.items()),
)
#: what tuned each detector, by name (a user's registered ones join it)
TUNED_ON = {s.name: s.tuning for s in SHIPPED}
#: the detectors built from a configuration: their class and registered configuration
CONFIGURED: dict[str, tuple[Any, Any]] = {s.name: (s.cls, s.config) for s in SHIPPED if s.config is not None}


def settable(name: str) -> dict:
    """The numeric settings of detector ``name`` and their registered values."""
    return {
        f: v
        for f, v in CONFIGURED[name][1].__dict__.items()
        if isinstance(v, (int, float)) and not isinstance(v, bool)
    }


def parse_settings(items) -> dict[str, dict[str, float]]:
    """``--set`` values ``DETECTOR.FIELD=VALUE`` as ``{detector: {field: value}}``; a ValueError
    says what is wrong with the first bad one (its form, the detector, the field, the number).

    >>> parse_settings(["LOOP.skip=15", "LOOP.h=12", "GLR.n_init=10"])
    {'LOOP': {'skip': 15.0, 'h': 12.0}, 'GLR': {'n_init': 10}}
    """
    out: dict[str, dict[str, float]] = {}
    for item in items or ():
        key, eq, val = str(item).partition("=")
        name, dot, field = key.strip().rpartition(".")
        if not eq or not dot:
            raise ValueError(f"--set {item!r}: expected DETECTOR.FIELD=VALUE, e.g. LOOP.skip=15")
        if name not in CONFIGURED:
            raise ValueError(f"--set {item!r}: {name!r} has no settings (only {', '.join(CONFIGURED)} have)")
        fields = settable(name)
        if field not in fields:
            raise ValueError(
                f"--set {item!r}: {name} has no setting {field!r} (choose from {', '.join(fields)})"
            )
        try:
            v = float(val)
        except ValueError:
            raise ValueError(f"--set {item!r}: {val.strip()!r} is not a number") from None
        if not np.isfinite(v):
            raise ValueError(f"--set {item!r}: {v} is not a setting (a finite number is)")
        if isinstance(fields[field], int):
            if v != round(v):
                raise ValueError(f"--set {item!r}: {field} is a whole number")
            v = int(v)
        out.setdefault(name, {})[field] = v
    return out


def check_settings(settings, names, dt: float = 0.01) -> dict[str, dict[str, float]]:
    """``settings`` (``--set`` strings, or already ``{name: {field: value}}``) for the detectors
    ``names``, checked before anything runs: each must name a detector that is run, and each
    detector must accept its configuration."""
    own = dict(settings) if isinstance(settings, dict) else parse_settings(settings)
    for name in own:
        if name not in names:
            run = ", ".join(names) or "none: give them with --detect"
            raise ValueError(f"--set {name}.*: {name} is not among the detectors run ({run})")
        try:  # a configuration the detector refuses fails now
            make_detector(name, dt, settings=own)
        except (ValueError, TypeError) as exc:
            given = ", ".join(f"{name}.{k}={v:g}" for k, v in own[name].items())
            raise ValueError(f"--set {given}: {name} refuses it: {exc}") from None
    return own


#: detectors registered at run time, by name (:func:`register`)
EXTRA: dict[str, DetectorSpec] = {}


def register(spec: DetectorSpec) -> DetectorSpec:
    """Register a detector of one's own: from then on ``--detect``-style names, the monitor
    (:func:`~hoid_fsim.monitoring.stream.monitor_factory`), :func:`make_detector` and the recorded-run
    replay take ``spec.name`` like a shipped one (``examples/run_with_own_detector.py``). A name
    that is taken is refused."""
    from .names import REGISTERED, known

    if not spec.name or spec.name in known():
        raise ValueError(f"detector name {spec.name!r} is empty or taken ({', '.join(known())})")
    if not callable(spec.factory):
        raise ValueError(
            f"detector {spec.name!r}: its spec needs a factory(dt, t0=0.0, keep=True) -> detector "
            "(a class taking those arguments will do)"
        )
    EXTRA[spec.name] = spec
    REGISTERED.append(spec.name)
    TUNED_ON[spec.name] = spec.tuning
    return spec


def make_detector(
    name: str,
    dt: float = 0.01,
    reference: dict | None = None,
    t0: float = 0.0,
    keep: bool = True,
    settings: dict | None = None,
):
    """A fresh per-sample detector by name (a :class:`~hoid_fsim.contracts.Detector`); TICA
    needs ``reference[param]`` (a trace). ``t0``: the time of the stream's first sample;
    ``keep``: store the per-sample history (a long-running monitor does not); ``settings``:
    changes to the registered configurations (:func:`parse_settings`), by detector name."""
    kw: dict[str, Any] = dict(t0=t0, keep=keep)
    own = (settings or {}).get(name, {})
    if name in CONFIGURED:
        cls, cfg = CONFIGURED[name]
        return cls(cfg.with_(**own), dt, name=name, **kw)
    if own:
        raise ValueError(f"{name} has no settings (only {', '.join(CONFIGURED)} have)")
    if name in BANDS:
        method, p, delta = BANDS[name]
        if method == "MA":
            return BandDetector(p, delta, BAND_DT, dt, ns=MA_NS, name=name, **kw)
        if not reference or p not in reference:
            raise ValueError(f"{name} needs reference runs (--reference FILE...)")
        return BandDetector(p, delta, BAND_DT, dt, ref=np.asarray(reference[p], float), name=name, **kw)
    if name in EXTRA:
        return EXTRA[name].factory(dt, t0=t0, keep=keep)
    raise ValueError(f"unknown detector {name!r} (choose from {', '.join(NAMES)})")


class _Row:
    """One sample of estimate traces with attribute access (what detectors read)."""

    __slots__ = PARAMS


def reference_from_traces(traces: list[dict]) -> dict:
    """TICA reference: the sample-by-sample mean of time-invariant runs' Ke and Kedot traces."""
    import warnings

    n = min(t["Ke"].size for t in traces)
    with warnings.catch_warnings():  # a sample with no estimate in any run stays NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        return {p: np.nanmean(np.stack([t[p][:n] for t in traces]), axis=0) for p in ("Ke", "Kedot")}


def source_lam(d_lam: float | None, estimator: str, lam: float) -> float:
    """The forgetting factor of the RLS that a detector with memory ``d_lam`` reads, in a run
    whose estimator is ``estimator`` with forgetting ``lam``: its own memory, or else the paper's
    RLS (the run's own estimate when that is an RLS)."""
    from ..params import LAMBDA

    if d_lam is not None:
        return d_lam
    return lam if estimator == "rls" else LAMBDA


def run_on_traces(
    tr: dict,
    names: list[str],
    dt: float,
    reference: dict | None = None,
    signals: tuple | None = None,
    nk=None,
    lam: float | None = None,
    estimator: str = "rls",
    settings: dict | None = None,
):
    """Feed recorded estimate traces sample by sample through the named online detectors;
    returns them, run (``d.events``: every detection, times in s from the first sample).

    ``tr`` comes from estimator ``estimator`` with forgetting ``lam`` (default: the paper's
    RLS). Each detector reads the RLS estimate it was tuned on, as in the monitor: the paper's
    (``lam`` when ``tr`` is an RLS's) or its own memory ``d.lam``. When ``tr`` is not that
    estimate, the detector's is computed from ``signals = (e, u)`` with the same ``nk`` (None:
    the paper's 0.27 s at this ``dt``). A ``loop`` detector (LOOP) reads ``signals`` itself.
    ``settings``: changes to the registered configurations (:func:`make_detector`)."""
    from ..ident.replay import identify_arrays
    from ..params import LAMBDA

    own = LAMBDA if lam is None else lam  # the forgetting of tr
    dets = [make_detector(n, dt, reference, settings=settings) for n in names]
    sources: list[dict | None] = []
    rls: dict[float, dict] = {}
    for d in dets:
        if d.loop:  # the loop's own samples
            if signals is None:
                raise ValueError(f"{d.name} tests the loop's data: it needs the recorded e, u")
            sources.append(None)
            continue
        dl = source_lam(d.lam, estimator, own)
        if estimator == "rls" and dl == own:
            sources.append(tr)
            continue
        if signals is None:
            raise ValueError(f"{d.name} reads a lambda = {dl} RLS: it needs the recorded e, u")
        if dl not in rls:
            t = np.arange(np.asarray(signals[0]).size) * dt
            rls[dl] = identify_arrays(t, signals[0], signals[1], nk=nk, lam=dl, dt=dt)[0]
        sources.append(rls[dl])
    rows = [_Row() for _ in dets]
    sample = LoopSample()
    for i in range(tr["Ke"].size):
        if signals is not None:
            sample.e, sample.u = float(signals[0][i]), float(signals[1][i])
        for d, src, row in zip(dets, sources, rows):
            if src is None:
                d.update(i * dt, sample)
                continue
            for k in _Row.__slots__:
                setattr(row, k, float(src[k][i]))
            d.update(i * dt, row)
    return dets


def detect_on_traces(tr: dict, names: list[str], dt: float, reference=None, signals=None, **kw):
    """:func:`run_on_traces`'s first detections: ``(detections, alarms)``, t_d and t_alarm [s
    from the first sample] or None per detector name."""
    dets = run_on_traces(tr, names, dt, reference, signals, **kw)
    return ({d.name: d.t_d for d in dets}, {d.name: d.t_alarm for d in dets})
