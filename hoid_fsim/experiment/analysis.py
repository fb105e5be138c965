"""Analysis of the simulated experiment (no I/O): the paper's detectors, sensitivity, a
training / validation split by subject, and the CUSUM detector tuned on training subjects only.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from ..detect import projcusum as pc
from ..detect.band import band_run
from ..detect.cusum import CusumConfig, cusum_run
from ..detect.glr import GlrConfig, glr_run, no_change_alarms, threshold_per_hour
from ..detect.loop import loop_run
from ..detect.metrics import classify, counts, lags, mse, no_change_peaks, threshold_for
from ..ident.estimator import BatchEstimator
from ..params import NK
from .protocol import ExperimentData

#: The paper's hyperparameters: initial (Sec. IV.E.1) and after tuning (Sec. IV.E.2).
PAPER_INITIAL = {"Ke": 0.06, "Kedot": 0.022}
PAPER_TICA = {"Ke": 0.05, "Kedot": 0.02}
PAPER_MA = {"Ke": 0.025, "Kedot": 0.012}
DT_PAPER = 3.0
NS_PAPER = 1500
TRAIN_SUBJECTS = (1, 2, 3, 4)
FA_TARGET = 0.05
CUSUM_GRID = {"k": (0.05, 0.1, 0.15, 0.2, 0.3), "Tb": (10.0, 20.0, 40.0)}
CUSUM_BASE = CusumConfig(params=("Kedot",), Tb=20.0, scale=1.0, freeze=0.05, log=True)
#: The projected CUSUM's grid: detection estimator memory, warm-up, slack, baseline time constant,
#: onset rule (k_onset, phi).
PCUSUM_GRID = {
    "fa": (0.05, 0.02, 0.01),
    "lam": (0.998, 0.999),
    "skip": (6.0, 10.0),
    "k": (4.0, 6.0, 8.0, 10.0, 12.0),
    "Tb": (20.0, 40.0, 80.0),
    "onset": ((np.inf, 0.5), (4.0, 0.8)),
}
#: windows [s from the window start] for learning the direction of adaptation on training runs
PCUSUM_BEFORE, PCUSUM_AFTER = (10.0, 30.0), (50.0, 65.0)


def tica_reference(d: ExperimentData, param: str) -> np.ndarray:
    """Per run, the average trace of its subject's TI1 runs (sample-aligned)."""
    x = d.est[param]
    subj, cond = d.col("subject"), d.col("condition")
    ref = np.full_like(x, np.nan)
    import warnings

    for s in np.unique(subj):
        m = (subj == s) & (cond == "TI1")
        with warnings.catch_warnings():  # a sample where no TI1 run had an estimate stays NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            ref[subj == s] = np.nanmean(x[m], axis=0)
    return ref


def detect_band(
    d: ExperimentData, method: str, param: str, delta: float, dT: float = DT_PAPER, ns: int = NS_PAPER
):
    x = d.est[param]
    if method == "TICA":
        return band_run(x, delta, dT, d.dt, ref=tica_reference(d, param))
    return band_run(x, delta, dT, d.dt, ns=ns)


def score(d: ExperimentData, t_d, t_alarm=None, mask=None) -> dict:
    """Counts per condition group, accuracy, MSE and lags (medians) for detections t_d."""
    tv = d.tv
    lab = classify(t_d, tv, d.M)
    cond = d.col("condition")
    mask = np.ones(d.n, bool) if mask is None else mask
    out: dict = {}
    for name, m in (
        ("TV12F", cond == "TV12F"),
        ("TV12S", cond == "TV12S"),
        ("TI", ~tv),
        ("TV", tv),
        ("all", np.ones(d.n, bool)),
    ):
        m = m & mask
        c = counts(lab[m])
        L = lags(t_d[m], lab[m], d.M)
        c["lag_median"] = float(np.median(L)) if L.size else None
        if t_alarm is not None:
            La = lags(t_alarm[m], lab[m], d.M)
            c["alarm_latency_median"] = float(np.median(La)) if La.size else None
        if name in ("TV12F", "TV12S", "TV"):
            c["mse"] = mse(t_d[m], d.M)
        out[name] = c
    out["labels"] = lab
    return out


def paper_detectors(d: ExperimentData, deltas_tica=PAPER_TICA, deltas_ma=PAPER_MA) -> dict:
    """TICA and MA on Ke and Kedot (Table 5 analogue)."""
    res = {}
    for method, deltas in (("TICA", deltas_tica), ("MA", deltas_ma)):
        for p in ("Ke", "Kedot"):
            r = detect_band(d, method, p, deltas[p])
            res[f"{method}-{p}"] = {
                "delta": deltas[p],
                "result": r,
                "score": score(d, r.t_d(), r.t_alarm()),
                "t_d": r.t_d(),
                "t_alarm": r.t_alarm(),
            }
    return res


def sensitivity(d: ExperimentData, param: str = "Kedot") -> dict:
    """One hyperparameter at a time around the paper's initial values (Sec. II.C.2): MSE and
    accuracy over the time-varying runs."""
    d0 = PAPER_INITIAL[param]
    grids = {
        "delta": np.round(d0 * np.array([0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5]), 4),
        "dT": (1.0, 2.0, 3.0, 4.0, 5.0, 6.0),
        "ns": (500, 1000, 1500, 2000, 3000),
    }
    out = {}
    for method in ("TICA", "MA"):
        for hp, values in grids.items():
            if hp == "ns" and method == "TICA":
                continue
            rows = []
            for v in values:
                kw = {"delta": d0, "dT": DT_PAPER, "ns": NS_PAPER, hp: v}
                r = detect_band(d, method, param, kw["delta"], kw["dT"], int(kw["ns"]))
                s = score(d, r.t_d())
                rows.append((float(v), s["TV"]["mse"], s["TV"]["acc"], s["all"]["acc"]))
            out[(method, hp)] = rows
    return out


def split(d: ExperimentData, train_subjects=TRAIN_SUBJECTS):
    train = np.isin(d.col("subject"), train_subjects)
    return train, ~train


def tune_band(d: ExperimentData, method: str, param: str, train) -> dict:
    """delta by minimum MSE (Eq. 14) on the training subjects' time-varying runs."""
    d0 = PAPER_INITIAL[param]
    best: Any = None
    for f in (0.25, 0.4, 0.5, 0.6, 0.75, 0.9, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0):
        delta = d0 * f
        r = detect_band(d, method, param, delta)
        m = train & d.tv
        e = mse(r.t_d()[m], d.M)
        if best is None or e < best[0]:
            best = (e, delta, r)
    e, delta, r = best
    return {"delta": delta, "train_mse": e, "t_d": r.t_d(), "t_alarm": r.t_alarm(), "result": r}


def no_change_end(d: ExperimentData, margin: float = 10.0) -> np.ndarray:
    """Per run, the end [s] of the data known to hold no change: the whole TI run, and a TV run
    up to ``margin`` s before M (used only for the threshold on training subjects)."""
    return np.where(d.tv, d.M - margin, np.inf)


def _peaks(d: ExperimentData, train, stat) -> np.ndarray:
    """Per run (NaN off ``train``): the largest statistic on its no-change data."""
    peaks = np.full(d.n, np.nan)
    peaks[train] = no_change_peaks(stat, d.dt, no_change_end(d)[train])
    return peaks


def cross_validate(d: ExperimentData, train, peaks, fa: float, run) -> tuple[float, float]:
    """Leave-one-subject-out within the training subjects: the threshold for false-alarm rate
    ``fa`` from the other subjects' no-change ``peaks``, accuracy and TP onset lags on the held-out
    subject's runs. ``run(h, rows) -> t_d`` of those rows. Returns (accuracy %, median lag)."""
    subj = d.col("subject")
    ok, lags_ = 0, []
    for s in np.unique(subj[train]):
        held = train & (subj == s)
        h = threshold_for(peaks[train & ~held], fa)
        t_d = np.full(d.n, np.nan)
        t_d[held] = run(h, held)
        sc = score(d, t_d, mask=held)
        ok += sc["all"]["TP"] + sc["all"]["TN"]
        lags_.extend((t_d[held] - d.M)[sc["labels"][held] == "TP"])
    return 100.0 * ok / int(train.sum()), (float(np.median(lags_)) if lags_ else np.inf)


def tune_cusum(
    d: ExperimentData, train, fa: float = FA_TARGET, base: CusumConfig = CUSUM_BASE, grid=CUSUM_GRID
) -> dict:
    """Grid over (k, Tb), each scored by leave-one-subject-out cross-validation within the
    training subjects (:func:`cross_validate`, threshold for a false-alarm rate ``fa``); the
    best held-out accuracy wins and takes its threshold from all training subjects."""
    X = {p: d.est[p] for p in base.params}
    best: Any = None
    for k in grid["k"]:
        for Tb in grid["Tb"]:
            cfg = base.with_(k=k, Tb=Tb)
            peaks = _peaks(
                d, train, cusum_run({p: x[train] for p, x in X.items()}, cfg.with_(h=np.inf), d.dt).stat
            )
            acc, lag = cross_validate(
                d,
                train,
                peaks,
                fa,
                lambda h, rows: cusum_run({p: x[rows] for p, x in X.items()}, cfg.with_(h=h), d.dt).t_d(),
            )
            if best is None or (acc, -lag) > best[0]:
                h = threshold_for(peaks[train], fa)
                best = ((acc, -lag), cfg.with_(h=h))
    key, cfg = best
    r = cusum_run(X, cfg, d.dt)
    return {
        "config": cfg,
        "cv_acc": key[0],
        "train_acc": score(d, r.t_d(), mask=train)["all"]["acc"],
        "t_d": r.t_d(),
        "t_alarm": r.t_alarm(),
        "result": r,
    }


def detection_estimates(d: ExperimentData, lam: float) -> dict:
    """The estimates of a detection estimator with forgetting ``lam`` on every run (cached)."""
    cache = d.extra.setdefault("detection_estimates", {})
    if lam not in cache:
        cache[lam] = BatchEstimator(d.n, nk=NK, lam=lam, dt=d.dt).run(d.signals["e"], d.signals["u"])
    return cache[lam]


def tune_projcusum(d: ExperimentData, train, grid=PCUSUM_GRID) -> dict:
    """The projected CUSUM, everything learned on the training subjects only: per detection
    estimator, the noise scales (their TI runs) and the direction (their TV runs, before vs
    after); then each grid point (including the false-alarm rate ``fa`` the threshold is set
    for) is scored by leave-one-subject-out cross-validation within the training subjects
    (:func:`cross_validate`). The best held-out accuracy wins (ties: the shorter held-out lag,
    then the larger fa); its threshold comes from all training subjects. (Plain training
    accuracy saturated at 100 % for many configurations and picked one whose threshold did not
    carry over to new pilots.)"""
    best: Any = None
    for lam in grid["lam"]:
        est = detection_estimates(d, lam)
        sub = lambda m: {p: est[p][m] for p in pc.PARAMS}  # noqa: E731
        base = pc.ProjCusumConfig(lam=lam, scales=pc.learn_scales(sub(train & ~d.tv), dt=d.dt))
        base = base.with_(
            weights=pc.learn_direction(sub(train & d.tv), base, PCUSUM_BEFORE, PCUSUM_AFTER, d.dt)
        )
        Y = pc.features(est, base)
        for skip, k, Tb, (kon, phi) in itertools.product(grid["skip"], grid["k"], grid["Tb"], grid["onset"]):
            cfg = base.with_(skip=skip, k=k, Tb=Tb, k_onset=kon, phi=phi)
            peaks = _peaks(d, train, pc.projcusum_run(None, cfg.with_(h=np.inf), d.dt, Y=Y[:, train]).stat)
            for fa in grid["fa"]:
                acc, lag = cross_validate(
                    d,
                    train,
                    peaks,
                    fa,
                    lambda h, rows: pc.projcusum_run(None, cfg.with_(h=h), d.dt, Y=Y[:, rows]).t_d(),
                )
                if best is None or (acc, -lag, fa) > best[0]:
                    h = threshold_for(peaks[train], fa)
                    best = ((acc, -lag, fa), cfg.with_(h=h))
    key, cfg = best
    r = pc.projcusum_run(None, cfg, d.dt, Y=pc.features(detection_estimates(d, cfg.lam), cfg))
    return {
        "config": cfg,
        "cv_acc": key[0],
        "fa": key[2],
        "train_acc": score(d, r.t_d(), mask=train)["all"]["acc"],
        "t_d": r.t_d(),
        "t_alarm": r.t_alarm(),
        "result": r,
    }


def glr_threshold(ds: list[ExperimentData], cfg: GlrConfig, per_hour: float = 1.0) -> float:
    """The GLR threshold for ``per_hour`` false alarms per hour of no-change flight on the
    experiments ``ds`` (training seeds only): their TI runs, and their TV runs up to 10 s before M;
    the tested time of a run starts after the warm-up and the first reference and test window."""
    peaks, secs = [], []
    start = cfg.skip + cfg.ref_min + cfg.L_min
    for d in ds:
        res = glr_run(detection_estimates(d, cfg.lam), cfg.with_(h=np.inf), d.dt)
        t_end = np.minimum(no_change_end(d), d.t[-1] + d.dt)
        peaks.append(no_change_alarms(res, t_end))
        secs.append(t_end - start)
    return threshold_per_hour(np.concatenate(peaks), np.concatenate(secs), per_hour)


def registered(d: ExperimentData, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(t_d, t_alarm)`` on every run of ``d`` of the registry's detector ``name``, frozen as
    the monitor runs it (the batch form of the same detector; TICA's reference is each subject's
    TI1 runs, as in the paper)."""
    from ..detect import registry as reg

    r: Any
    if name == "PCUSUM":
        r = pc.projcusum_run(detection_estimates(d, reg.PCUSUM_DEFAULT.lam), reg.PCUSUM_DEFAULT, d.dt)
    elif name == "CUSUM":
        r = cusum_run({p: d.est[p] for p in reg.CUSUM_DEFAULT.params}, reg.CUSUM_DEFAULT, d.dt)
    elif name == "GLR":
        r = glr_run(detection_estimates(d, reg.GLR_DEFAULT.lam), reg.GLR_DEFAULT, d.dt)
    elif name in ("LOOP", "LOOP-W"):
        cfg = reg.CONFIGURED[name][1]
        rs = [loop_run(e, u, cfg, d.dt) for e, u in zip(d.signals["e"], d.signals["u"])]
        first = lambda v: np.array([np.nan if x is None else x for x in v])  # noqa: E731
        return first([x.t_d for x in rs]), first([x.t_alarm for x in rs])
    elif name in reg.BANDS:
        method, param, delta = reg.BANDS[name]
        r = detect_band(d, method, param, delta)
    elif name in reg.EXTRA:  # one registered by a user: its per-sample form over every run
        return per_sample(d, name)
    else:
        raise ValueError(f"unknown detector {name!r}")
    return r.t_d(), r.t_alarm()


def per_sample(d: ExperimentData, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(t_d, t_alarm)`` on every run of detector ``name`` run sample by sample (for a detector
    with no batch form: a user's own, registered with :func:`~hoid_fsim.detect.registry.register`);
    it reads the paper's RLS estimates of each run (Ke, Kedot, wnm, zeta_nm: the monitor gives
    a whole estimate), or the run's e, u if it is a ``loop`` detector."""
    from ..detect.registry import run_on_traces

    t_d, t_alarm = np.full(d.n, np.nan), np.full(d.n, np.nan)
    e, u = d.signals["e"], d.signals["u"]
    for k in range(d.n):
        tr = {p: d.est[p][k] for p in ("Ke", "Kedot", "wnm", "zeta_nm")}
        (det,) = run_on_traces(tr, [name], d.dt, signals=(e[k], u[k]), nk=NK)
        # times from the first sample, as the run's own t (which starts at 0)
        t_d[k] = np.nan if det.t_d is None else det.t_d
        t_alarm[k] = np.nan if det.t_alarm is None else det.t_alarm
    return t_d, t_alarm


def paired_lags(d: ExperimentData, a: dict, b: dict, mask) -> dict:
    """Median onset lag and alarm latency of two detectors on the runs where both are TP."""
    la, lb = score(d, a["t_d"])["labels"], score(d, b["t_d"])["labels"]
    m = mask & (la == "TP") & (lb == "TP")
    med = lambda x: float(np.median(x[m] - d.M)) if m.any() else None  # noqa: E731
    return {
        "n": int(m.sum()),
        "lag_a": med(a["t_d"]),
        "lag_b": med(b["t_d"]),
        "alarm_a": med(a["t_alarm"]),
        "alarm_b": med(b["t_alarm"]),
    }


def onset_error(d: ExperimentData, t_d, mask) -> dict:
    """Against the simulated truth: ``t_d`` minus the centre of the pilot's own adaptation
    sigmoid (``M + lag`` of the subject), median and median absolute value over detected TV runs."""
    lag = {s.id: s.lag for s in d.subjects}
    t_true = d.M + np.array([lag[m["subject"]] for m in d.meta])
    m = mask & d.tv & np.isfinite(t_d)
    err = t_d[m] - t_true[m]
    return {
        "n": int(m.sum()),
        "median": float(np.median(err)) if m.any() else None,
        "median_abs": float(np.median(np.abs(err))) if m.any() else None,
    }


def analyse(d: ExperimentData) -> dict:
    """Everything the report shows."""
    train, val = split(d)
    out = {"paper": paper_detectors(d), "sensitivity": sensitivity(d), "train": train, "val": val}
    tuned = {}
    for method in ("TICA", "MA"):
        t = tune_band(d, method, "Kedot", train)
        t["score_train"] = score(d, t["t_d"], t["t_alarm"], train)
        t["score_val"] = score(d, t["t_d"], t["t_alarm"], val)
        tuned[f"{method}-Kedot"] = t
    c = tune_cusum(d, train)
    c["score_train"] = score(d, c["t_d"], c["t_alarm"], train)
    c["score_val"] = score(d, c["t_d"], c["t_alarm"], val)
    tuned["CUSUM-logKedot"] = c
    p = tune_projcusum(d, train)
    p["score_train"] = score(d, p["t_d"], p["t_alarm"], train)
    p["score_val"] = score(d, p["t_d"], p["t_alarm"], val)
    tuned["PCUSUM"] = p
    out["tuned"] = tuned
    # the paper's detectors at the paper's hyperparameters on the validation subjects (same runs)
    out["paper_val"] = {k: score(d, v["t_d"], v["t_alarm"], val) for k, v in out["paper"].items()}
    return out
