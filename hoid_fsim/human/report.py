"""Subjective (button push) and objective (detector) detection on recorded runs, evaluated as
in the seed paper (Sec. III.E, Tables 3-4, Figs. 9 and 13). No bus, no window: input is the
recorder's ``bus.jsonl`` or a ``hoid-fsim run`` folder's ``recording.csv`` with its
``summary.json`` (one run per file; a folder is searched for them).

Times are seconds from the run start, as ``run``, ``identify`` and the bus give them; ``M`` is
the CE change in the same time base. The paper's rules count from the start of its measurement
window (``t0_window`` = the run-in): there ``M`` is 40.96 s and a detection must come before
60 s, i.e. before ``t0_window + 60 s`` of run time.

- Pushes (t_push: the first sample of each press, from the loop's ``button`` column). The first
  push of a run is its answer: on a time-varying run TP if ``t_push > M``, FP if earlier, FN
  if none; on a time-invariant run FP if any, TN if none (the paper sets no upper limit).
- Detectors: the t_d of each ``adaptation`` alert the monitor published during the run, or of
  detectors run again on the recorded e and u (``detect=``); TP only for ``M < t_d < 60 s``
  (:mod:`hoid_fsim.detect.metrics`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..detect.metrics import T_MAX, classify, counts
from ..params import LAMBDA

PAPER_PUSH = {"accuracy_tv": 88.0, "lag_median_TV12F": 5.2, "lag_median_TV12S": 11.4}


@dataclass
class RecordedRun:
    path: str
    run: str
    station: str | None
    scenario: str
    condition: str
    time_varying: bool
    t0_window: float  # run time of the measurement window's start [s]
    M: float | None  # CE change [s from the run start]
    pushes: list[float]  # run time of each press [s]
    rms_e: float | None  # over the measurement window [deg]
    samples: int
    detections: dict[str, float | None] = field(default_factory=dict)  # run time [s]
    alarms: dict[str, float | None] = field(default_factory=dict)

    @property
    def t_push(self) -> float | None:
        return self.pushes[0] if self.pushes else None


def find_recordings(paths) -> list[Path]:
    """Recordings given directly, or searched for under each folder (sorted): ``bus.jsonl``
    files, and ``recording.csv`` files (of ``hoid-fsim run``) in folders without a bus.jsonl."""
    found: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            logs = sorted(p.rglob("bus.jsonl"))
            have = {f.parent for f in logs}
            runs = [f for f in sorted(p.rglob("recording.csv")) if f.parent not in have]
            found += sorted(logs + runs)
        elif p.is_file():
            found.append(p)
        else:
            raise FileNotFoundError(f"no recording at {p}")
    return found


def load_run(
    path: str | Path,
    detect: list[str] | None = None,
    nk: int | None = None,
    lam: float = LAMBDA,
    settings: dict | None = None,
) -> RecordedRun:
    """One recorded run (the last run of the file); with ``detect``, those detectors run again on
    its e, u (``settings``: changes to their configurations, as ``--set``)."""
    from ..recording import columns_from_log, push_times, scan_log, summary_from_log

    path = Path(path)
    if path.suffix == ".csv":
        return _load_csv_run(path, detect, nk, lam, settings)
    scan = scan_log(path)
    cols = columns_from_log(scan)
    summ = summary_from_log(scan)
    start = next((e for e in summ["events"] if e.get("kind") == "start"), None)
    if start is None:
        raise ValueError(f"{path}: no start event (was the recorder started after the sim?)")
    dt = float(start["dt"])
    t0w = int(start.get("i_window") or 0) * dt
    M_abs = start.get("M")
    t = cols["t"]
    pushes = push_times(t, cols["button"])
    n_win = start.get("n_window")
    i0 = int(start.get("i_window") or 0)
    e = cols["e"][i0 : i0 + int(n_win)] if n_win else cols["e"]
    e = e[np.isfinite(e)]
    rms = float(np.sqrt(np.mean(e**2))) if e.size else None
    if detect:
        det, alarm = _rerun(path, cols, dt, detect, nk, lam, settings)
    else:
        det, alarm = summ["detections"], summ["alarms"]
    station = scan.station
    return RecordedRun(
        path=str(path),
        run=summ["run"],
        station=station,
        scenario=str(start.get("scenario")),
        condition=str(start.get("condition") or start.get("scenario")),
        time_varying=M_abs is not None,
        t0_window=t0w,
        M=None if M_abs is None else float(M_abs),
        pushes=pushes,
        rms_e=rms,
        samples=int(np.count_nonzero(np.isfinite(cols["e"]))),
        detections={k: _num(v) for k, v in det.items()},
        alarms={k: _num(v) for k, v in alarm.items()},
    )


def _num(v) -> float | None:
    return None if v is None else float(v)


def _rerun(path, cols, dt, detect, nk, lam, settings):
    """The detectors ``detect`` run again on a recording's e, u: ``(detections, alarms)``."""
    from ..detect.registry import detect_on_traces
    from ..ident.replay import identify_arrays

    ok = np.isfinite(cols["e"]) & np.isfinite(cols["u"])
    if not np.all(ok):  # a recording with holes: the estimator needs a contiguous stream
        raise ValueError(f"{path}: {np.count_nonzero(~ok)} samples missing; cannot rerun detectors")
    tr, _ = identify_arrays(cols["t"], cols["e"], cols["u"], nk=nk, lam=lam, dt=dt)
    return detect_on_traces(tr, detect, dt, signals=(cols["e"], cols["u"]), nk=nk, lam=lam, settings=settings)


def _load_csv_run(path: Path, detect, nk, lam, settings) -> RecordedRun:
    """A ``hoid-fsim run`` folder's ``recording.csv`` and the ``summary.json`` beside it (the
    scenario, M, the window and the monitor's detections)."""
    from ..recording import RecordingError, push_times, read_recording

    sj = path.with_name("summary.json")
    if not sj.is_file():
        raise ValueError(f"{path}: no summary.json beside it (the run's scenario and M are there)")
    try:
        summ = json.loads(sj.read_text())
        cols, dt = read_recording(path)
    except (ValueError, RecordingError) as exc:
        raise ValueError(str(exc)) from None
    M_abs = summ.get("M")
    t0w = float((summ.get("window") or [summ.get("run_in", 0.0)])[0])
    if detect:
        det, alarm = _rerun(path, cols, dt, detect, nk, lam, settings)
    else:
        det, alarm = summ.get("detections") or {}, summ.get("alarms") or {}
    return RecordedRun(
        path=str(path),
        run=f"{summ.get('scenario')}/s{summ.get('subject')}/seed{summ.get('seed')}",
        station=None,
        scenario=str(summ.get("scenario")),
        condition=str(summ.get("scenario")),
        time_varying=M_abs is not None,
        t0_window=t0w,
        M=None if M_abs is None else float(M_abs),
        pushes=push_times(cols["t"], cols["button"]) if "button" in cols else [],
        rms_e=summ.get("rms_e"),
        samples=int(cols["t"].size),
        detections={k: _num(v) for k, v in det.items()},
        alarms={k: _num(v) for k, v in alarm.items()},
    )


def _label(t: float | None, run: RecordedRun, t_max: float) -> str:
    """The paper's label of a detection at run time ``t``, by its rules in window time."""
    tv = run.time_varying
    M = run.M - run.t0_window if tv and run.M is not None else 0.0
    return str(classify(np.nan if t is None else t - run.t0_window, tv, M=M, t_max=t_max))


def evaluate(runs: list[RecordedRun]) -> dict:
    """Per run the labels of the first push and of each detector; Tables 3-4 analogues (per
    condition and overall) and TP lags per time-varying condition."""
    detectors = sorted({k for r in runs for k in r.detections})
    sources = ["push", *detectors]
    per_run: list[dict] = []
    for r in runs:
        row: dict = {
            "path": r.path,
            "scenario": r.scenario,
            "condition": r.condition,
            "time_varying": r.time_varying,
            "M": r.M,
            "t0_window": r.t0_window,
            "rms_e": r.rms_e,
            "t_push": r.t_push,
            "pushes": r.pushes,
            "labels": {"push": _label(r.t_push, r, math.inf)},
            "t": {"push": r.t_push},
        }
        for d in detectors:
            row["labels"][d] = _label(r.detections.get(d), r, T_MAX)
            row["t"][d] = r.detections.get(d)
        per_run.append(row)
    conditions = sorted({r.condition for r in runs})
    scenarios = sorted({r.scenario for r in runs})
    table3 = {
        s: {c: counts([p["labels"][s] for p in per_run if p["scenario"] == c]) for c in scenarios}
        for s in sources
    }
    table4: dict = {}
    for s in sources:
        tv = [p["labels"][s] for p in per_run if p["time_varying"]]
        ti = [p["labels"][s] for p in per_run if not p["time_varying"]]
        table4[s] = {"all": counts([p["labels"][s] for p in per_run]), "TV": counts(tv), "TI": counts(ti)}
    lags: dict[str, dict] = {s: {} for s in sources}
    for s in sources:
        for c in conditions:
            v = [
                p["t"][s] - p["M"]
                for p in per_run
                if p["condition"] == c and p["time_varying"] and p["labels"][s] == "TP"
            ]
            if v:
                lags[s][c] = {"n": len(v), "median": float(np.median(v)), "lags": v}
    return {
        "time_origin": "seconds from the run start (the paper's measurement window starts at t0_window)",
        "runs": per_run,
        "sources": sources,
        "conditions": conditions,
        "scenarios": scenarios,
        "table3": table3,
        "table4": table4,
        "lags": lags,
    }


def _fig_lags(ev: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tv = [c for c in ev["conditions"] if any(c in ev["lags"][s] for s in ev["sources"])]
    if not tv:
        return
    fig, axs = plt.subplots(
        1,
        len(tv),
        figsize=(5.5 * len(tv), 0.8 + 0.7 * len(ev["sources"])),
        constrained_layout=True,
        squeeze=False,
    )
    for ax, c in zip(axs[0], tv):
        data, names = [], []
        for s in ev["sources"]:
            v = ev["lags"][s].get(c, {}).get("lags", [])
            data.append(v if v else [np.nan])
            names.append(f"{'button push' if s == 'push' else s}\n(n={len(v)})")
        ax.boxplot(data, vert=False, tick_labels=names)
        for k, v in enumerate(data):
            ax.plot(v, np.full(len(v), k + 1), "k.", alpha=0.5)
        med = ev["lags"]["push"].get(c, {}).get("median")
        if med is not None:
            ax.axvline(med, color="0.5", lw=4, alpha=0.5, label="button push median")
            ax.legend(fontsize=8)
        ax.set_title(f"{c}: detection lag of true positives")
        ax.set_xlabel("t - M [s]")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _md_counts(name: str, c: dict) -> str:
    acc = "-" if not c["sum"] else f"{c['acc']:.0f} %"
    return f"| {name} | {c['TP']} | {c['FP']} | {c['FN']} | {c['TN']} | {c['sum']} | {acc} |"


def write_report(ev: dict, out: Path) -> Path:
    """``report.md``, ``report.json`` and ``lags.png`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    _fig_lags(ev, out / "lags.png")
    L = [
        "# Detection report: button pushes and detectors on recorded runs",
        "",
        f"{len(ev['runs'])} runs. Times are seconds from the run start (as `hoid-fsim run`, "
        "`identify` and the bus give them). A push is a TP when it comes after the change M (the "
        f"first push of a run counts); a detector's t_d when M < t_d < {T_MAX:.0f} s of the "
        "paper's measurement window, i.e. before the run-in + 60 s of run time.",
        "",
        "## Table 3 analogue: button pushes per scenario",
        "",
        "| scenario | TP | FP | FN | TN | runs | accuracy |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in ev["scenarios"]:
        L.append(_md_counts(c, ev["table3"]["push"][c]))
    L += [
        "",
        "## Table 4 analogue: summary (pushes and detectors)",
        "",
        "| source | TP | FP | FN | TN | runs | accuracy |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in ev["sources"]:
        for part in ("TV", "TI", "all"):
            c = ev["table4"][s][part]
            if c["sum"]:
                L.append(_md_counts(f"{'button push' if s == 'push' else s} ({part})", c))
    L += [
        "",
        "The paper's pilots: 88 % accuracy in the time-varying runs, median push lag 5.2 s "
        "(TV12F) and 11.4 s (TV12S).",
        "",
        "## Detection lags (true positives)",
        "",
    ]
    for s in ev["sources"]:
        for c, v in ev["lags"][s].items():
            L.append(
                f"- {'button push' if s == 'push' else s}, {c}: median {v['median']:.2f} s (n = {v['n']})"
            )
    if (out / "lags.png").exists():
        L += ["", "![lags](lags.png)"]
    L += [
        "",
        "## Runs",
        "",
        "| run | condition | M [s] | first push [s] | RMS(e) [deg] | "
        + " | ".join(f"{s} t_d [s]" for s in ev["sources"] if s != "push")
        + " |",
        "|---|---|---|---|---|" + "---|" * (len(ev["sources"]) - 1),
    ]
    f = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    for p in ev["runs"]:
        cells = [f"{f(p['t'][s])} {p['labels'][s]}" for s in ev["sources"] if s != "push"]
        L.append(
            f"| {Path(p['path']).parent.name} | {p['condition']} | {f(p['M'])} | "
            f"{f(p['t_push'])} {p['labels']['push']} | {f(p['rms_e'])} | " + " | ".join(cells) + " |"
        )
    (out / "report.md").write_text("\n".join(L) + "\n")
    (out / "report.json").write_text(json.dumps(ev, indent=2) + "\n")
    return out / "report.md"
