"""The detector benchmark (``hoid-fsim benchmark``): every registered detector, frozen as the
monitor runs it, scored by the paper's rules over a fixed suite of population variants, on seeds
that no tuning or calibration ever used (no I/O; the files are written by
:mod:`.benchmark_report`).

One job is one (variant, seed): the paper's whole simulated experiment (8 subjects x 24 runs),
identified online, then each detector's batch form (:func:`.analysis.registered`). Jobs return
only counts and lag lists, so a suite of thousands of runs stays small in memory and jobs can run
in worker processes.

Leakage guard: :func:`check_seeds` refuses a seed that a registered detector was tuned on
(:data:`hoid_fsim.detect.registry.TUNED_ON`) or that the ``paper`` variant was calibrated on
(:data:`hoid_fsim.pilot.population.CALIBRATION_SEEDS`), unless told to score them anyway, and
then the result says so in every output.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from ..detect.metrics import T_MAX, classify
from ..detect.names import NAMES, check_names
from ..pilot.names import BENCHMARK_SEEDS as SEEDS
from ..pilot.names import CALIBRATION_SEEDS
from ..pilot.names import VARIANT_NAMES as SUITE  # the suite: every population variant

#: the reference for paired lags
PAIR_WITH = "MA-Kedot"


class LeakError(ValueError):
    """A benchmark seed that tuned or calibrated something."""


def leaked_seeds(seeds, names) -> dict[int, list[str]]:
    """For each seed in ``seeds`` that tuned a detector in ``names`` or calibrated the
    population, what it tuned."""
    from ..detect.registry import TUNED_ON

    out: dict[int, list[str]] = {}
    for s in seeds:
        why = [f"{n} ({TUNED_ON[n].by})" for n in names if s in TUNED_ON[n].seeds]
        if s in CALIBRATION_SEEDS:
            why.append("the paper population variant (benchmarks/calibrate_population.py)")
        if why:
            out[int(s)] = why
    return out


def check_seeds(seeds, names, allow: bool = False) -> dict[int, list[str]]:
    """Raise :class:`LeakError` for a seed that tuned something (see :func:`leaked_seeds`);
    with ``allow`` return them instead, for the outputs to flag."""
    leaks = leaked_seeds(seeds, names)
    if leaks and not allow:
        lines = "; ".join(f"seed {s} tuned {', '.join(w)}" for s, w in leaks.items())
        raise LeakError(
            f"refusing to score on tuning seeds: {lines}. Pick other seeds "
            f"(default {','.join(map(str, SEEDS))}), or pass --allow-tuned-seeds to "
            "score them with a warning in every output"
        )
    return leaks


@dataclass
class Tally:
    """Counts and lag samples of one detector on some runs (adds up over jobs)."""

    TP: int = 0
    FP: int = 0
    FN: int = 0
    TN: int = 0
    ti_fp: int = 0
    ti_n: int = 0
    fp_before: int = 0  # time-varying runs: onset at or before M
    fp_after: int = 0  # time-varying runs: onset at or after 60 s
    by_cond: dict = field(default_factory=dict)  # condition -> [correct, n]
    lag: list = field(default_factory=list)  # onset lag t_d - M of true positives [s]
    alarm: list = field(default_factory=list)  # alarm latency t_alarm - M of true positives
    onset_err: list = field(default_factory=list)  # t_d - the pilot's own adaptation centre
    paired: list = field(default_factory=list)  # (lag, lag of PAIR_WITH, alarm, its alarm)

    @property
    def n(self) -> int:
        return self.TP + self.FP + self.FN + self.TN

    def add(self, o: Tally) -> Tally:
        for k in ("TP", "FP", "FN", "TN", "ti_fp", "ti_n", "fp_before", "fp_after"):
            setattr(self, k, getattr(self, k) + getattr(o, k))
        for c, (ok, n) in o.by_cond.items():
            a = self.by_cond.setdefault(c, [0, 0])
            a[0] += ok
            a[1] += n
        for k in ("lag", "alarm", "onset_err", "paired"):
            getattr(self, k).extend(getattr(o, k))
        return self

    def summary(self) -> dict:
        n = self.n
        p = (self.TP + self.TN) / n if n else float("nan")
        med = lambda x: float(np.median(x)) if len(x) else None  # noqa: E731
        pr = np.array(self.paired, float).reshape(-1, 4)
        return {
            "runs": n,
            "acc": 100 * p,
            "acc_se": 100 * float(np.sqrt(p * (1 - p) / n)) if n else None,
            **{k: getattr(self, k) for k in ("TP", "FP", "FN", "TN", "fp_before", "fp_after")},
            "ti_false_alarms": self.ti_fp,
            "ti_runs": self.ti_n,
            "ti_false_alarm_pct": 100 * self.ti_fp / self.ti_n if self.ti_n else None,
            "acc_by_condition": {c: 100 * ok / m for c, (ok, m) in sorted(self.by_cond.items())},
            "lag_median": med(self.lag),
            "alarm_latency_median": med(self.alarm),
            "onset_error_median": med(self.onset_err),
            "onset_error_median_abs": med(np.abs(self.onset_err)),
            "paired_n": int(pr.shape[0]),
            "paired_lag": med(pr[:, 0]),
            "paired_lag_ref": med(pr[:, 1]),
            "paired_alarm": med(pr[:, 2]),
            "paired_alarm_ref": med(pr[:, 3]),
        }


def tally(d, t_d: np.ndarray, t_alarm: np.ndarray, ref: tuple | None) -> Tally:
    """Score one detector's detections on an experiment by the paper's rules (Sec. III.E):
    TP for ``M < t_d < 60 s`` on a time-varying run, any detection on a time-invariant run an FP;
    ``ref = (t_d, t_alarm)`` of :data:`PAIR_WITH` for the paired lags."""
    tv = d.tv
    lab = classify(t_d, tv, d.M)
    cond = d.col("condition")
    T = Tally()
    for k in ("TP", "FP", "FN", "TN"):
        setattr(T, k, int(np.sum(lab == k)))
    T.ti_n = int(np.sum(~tv))
    T.ti_fp = int(np.sum((lab == "FP") & ~tv))
    fp_tv = (lab == "FP") & tv
    T.fp_before = int(np.sum(fp_tv & (t_d <= d.M)))
    T.fp_after = int(np.sum(fp_tv & (t_d >= T_MAX)))
    for c in np.unique(cond):
        m = cond == c
        T.by_cond[str(c)] = [int(np.sum(np.isin(lab[m], ("TP", "TN")))), int(m.sum())]
    tp = lab == "TP"
    T.lag = list(t_d[tp] - d.M)
    T.alarm = list(t_alarm[tp] - d.M)
    lag_of = {s.id: s.lag for s in d.subjects}
    centre = d.M + np.array([lag_of[m["subject"]] for m in d.meta])
    det = tv & np.isfinite(t_d)
    T.onset_err = list(t_d[det] - centre[det])
    if ref is not None:
        both = tp & (classify(ref[0], tv, d.M) == "TP")
        T.paired = [
            tuple(x)
            for x in np.c_[t_d[both] - d.M, ref[0][both] - d.M, t_alarm[both] - d.M, ref[1][both] - d.M]
        ]
    return T


def run_job(job: tuple[str, int, tuple[str, ...]]) -> dict:
    """One (variant, seed, detector names): simulate, identify, detect, tally. Picklable, for
    worker processes."""
    variant, seed, names = job
    from .analysis import registered
    from .protocol import run_experiment

    with warnings.catch_warnings():  # NaN estimates in warm-up / no continuous equivalent
        warnings.simplefilter("ignore", RuntimeWarning)
        d = run_experiment(seed=seed, variant=variant)
        res = {n: registered(d, n) for n in dict.fromkeys((*names, PAIR_WITH))}
        ref = res[PAIR_WITH]
        tallies = {n: tally(d, *res[n], ref if n != PAIR_WITH else None) for n in names}
    return {
        "variant": variant,
        "seed": seed,
        "tallies": tallies,
        "max_abs_e": float(d.extra["max_abs_e"].max()),
        "rms_e_median": float(np.median(d.rms_e)),
    }


@dataclass
class BenchmarkResult:
    variants: tuple[str, ...]
    seeds: tuple[int, ...]
    names: tuple[str, ...]
    jobs: list[dict]
    leaks: dict[int, list[str]]
    wall_s: float = 0.0

    def tally(self, name: str, variant: str | None = None) -> Tally:
        """Pooled over seeds (and over variants with ``variant=None``)."""
        T = Tally()
        for j in self.jobs:
            if variant is None or j["variant"] == variant:
                T.add(j["tallies"][name])
        return T

    def table(self) -> dict:
        """``{detector: {variant | 'overall': summary}}``, plus the mean and worst variant."""
        out = {}
        for n in self.names:
            row = {v: self.tally(n, v).summary() for v in self.variants}
            accs = [row[v]["acc"] for v in self.variants]
            row["overall"] = {
                **self.tally(n).summary(),
                "acc_mean_of_variants": float(np.mean(accs)),
                "acc_worst_variant": float(np.min(accs)),
                "worst_variant": self.variants[int(np.argmin(accs))],
            }
            out[n] = row
        return out

    def loop_health(self) -> dict:
        return {
            v: {
                "max_abs_e": max(j["max_abs_e"] for j in self.jobs if j["variant"] == v),
                "rms_e_median": float(np.median([j["rms_e_median"] for j in self.jobs if j["variant"] == v])),
            }
            for v in self.variants
        }


def run_benchmark(
    variants=SUITE, seeds=SEEDS, names=NAMES, jobs: int = 1, allow_tuned=False, progress=None
) -> BenchmarkResult:
    """Score ``names`` on every (variant, seed); ``progress(done, total)`` after each job."""
    import time
    from concurrent.futures import ProcessPoolExecutor

    from ..pilot.population import get_variant

    for v in variants:
        get_variant(v)  # an unknown name fails before any work
    check_names(names)  # shipped and registered ones (a worker process sees a registration
    # made before the pool starts: Linux forks it)
    leaks = check_seeds(seeds, names, allow_tuned)
    work = [(v, int(s), tuple(names)) for v in variants for s in seeds]
    t0 = time.perf_counter()
    out = []
    if jobs <= 1:
        for w in work:
            out.append(run_job(w))
            if progress:
                progress(len(out), len(work))
    else:
        with ProcessPoolExecutor(jobs) as ex:
            for r in ex.map(run_job, work):
                out.append(r)
                if progress:
                    progress(len(out), len(work))
    return BenchmarkResult(
        tuple(variants), tuple(int(s) for s in seeds), tuple(names), out, leaks, time.perf_counter() - t0
    )


# ---------------------------------------------------------------- whole flights (the headline)
#: the detectors a whole flight scores by default: the re-arming ones and the oracle
FLIGHT_NAMES = ("LOOP-W", "LOOP", "GLR", "PCUSUM", "oracle")


@dataclass
class FlightsResult:
    """Whole flights over population variants and sweep points (:mod:`.flights`)."""

    variants: tuple[str, ...]
    seeds: tuple[int, ...]
    names: tuple[str, ...]
    kinds: tuple[str, ...]
    jobs: list[dict]
    leaks: dict[int, list[str]]
    wall_s: float = 0.0

    def score(self, name: str, variant: str | None = None):
        from .flights import FlightScore

        S = FlightScore()
        for j in self.jobs:
            if variant is None or j["variant"] == variant:
                S.add(j["scores"][name])
        return S

    def bounds(self, variant: str | None = None) -> dict:
        out: dict = {}
        for j in self.jobs:
            if variant is None or j["variant"] == variant:
                for k, v in j["bounds"].items():
                    out.setdefault(k, []).extend(v)
        return {k: float(np.median(v)) if v else None for k, v in out.items()}

    def table(self) -> dict:
        """``{detector: {variant | 'overall': summary}}``: each summary with the ratio of the
        median delay of fast changes to the median Lai bound of the same pilots' fast changes
        (as simulated, and with the remnant's level held equal)."""
        out: dict = {}
        for n in self.names:
            row = {}
            for v in (*self.variants, None):
                s = self.score(n, v).summary()
                b = self.bounds(v)
                d = s["delay_median_fast"]
                s["bound_fast"], s["bound_fast_equal"] = b.get("fast"), b.get("fast_equal")
                s["ratio_to_bound"] = d / b["fast"] if d is not None and b.get("fast") else None
                s["ratio_to_bound_equal"] = (
                    d / b["fast_equal"] if d is not None and b.get("fast_equal") else None
                )
                fa = [
                    s[f"false_per_hour_{k}"]
                    for k in ("H_c1", "H_c2", "c172-steady")
                    if s[f"false_per_hour_{k}"] is not None
                ]
                s["false_per_hour_worst_constant"] = max(fa) if fa else None
                row[v or "overall"] = s
            out[n] = row
        return out

    def loop_health(self) -> dict:
        return {
            v: max(max(j["loop_health"].values()) for j in self.jobs if j["variant"] == v)
            for v in self.variants
        }


def run_flights_benchmark(
    variants, seeds, names=FLIGHT_NAMES, kinds=None, jobs: int = 1, allow_tuned=False, progress=None
) -> FlightsResult:
    """Whole flights of every (variant, seed) for ``names`` (:mod:`.flights`)."""
    import time
    from concurrent.futures import ProcessPoolExecutor

    from ..pilot.population import get_variant
    from .flights import FLIGHTS, ORACLE, run_flights

    kinds = tuple(kinds or FLIGHTS)
    for v in variants:
        get_variant(v)
    leaks = check_seeds(seeds, [n for n in names if n != ORACLE], allow_tuned)
    work = [(v, int(s), tuple(names), kinds) for v in variants for s in seeds]
    t0 = time.perf_counter()
    out = []
    if jobs <= 1:
        for w in work:
            out.append(run_flights(w))
            if progress:
                progress(len(out), len(work))
    else:
        with ProcessPoolExecutor(jobs) as ex:
            for r in ex.map(run_flights, work):
                out.append(r)
                if progress:
                    progress(len(out), len(work))
    return FlightsResult(tuple(variants), tuple(int(s) for s in seeds), tuple(names), kinds, out, leaks,
                         time.perf_counter() - t0)  # fmt: skip
