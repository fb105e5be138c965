"""The experiment report: PNG figures (analogues of the paper's Figs. 6-8, 11-13), a Markdown
report tying them together, and a JSON summary (Table-5 analogue and lags)."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import warnings

import matplotlib.pyplot as plt
import numpy as np

from ..detect.metrics import lags
from ..ident.select import DEFAULT_LAM
from ..params import NK, PARAMS
from .analysis import onset_error, paired_lags
from .protocol import ExperimentData

PAPER_TABLE5 = {  # the paper's real pilots, time-varying conditions
    ("TV12F", "TICA-Ke"): (16, 41, 15, 22),
    ("TV12F", "TICA-Kedot"): (41, 24, 7, 57),
    ("TV12F", "MA-Ke"): (9, 50, 13, 12),
    ("TV12F", "MA-Kedot"): (31, 30, 11, 43),
    ("TV12S", "TICA-Ke"): (11, 36, 24, 15),
    ("TV12S", "TICA-Kedot"): (41, 22, 8, 58),
    ("TV12S", "MA-Ke"): (9, 48, 14, 13),
    ("TV12S", "MA-Kedot"): (30, 29, 12, 42),
}


def _run_medians(d: ExperimentData, src: dict, key: str, last: float = 40.0) -> np.ndarray:
    tail = d.t >= d.t[-1] - last
    with np.errstate(invalid="ignore"):
        return np.nanmedian(src[key][:, tail], axis=1)


def fig6(d: ExperimentData, path: Path) -> None:
    subj, cond = d.col("subject"), d.col("condition")
    fig, axs = plt.subplots(1, 4, figsize=(12, 3.4), constrained_layout=True)
    for ax, p in zip(axs, PARAMS):
        est = _run_medians(d, d.est, p)
        tru = _run_medians(d, d.truth, p)
        data, truth = [], []
        for c in ("TI1", "TI2"):
            per = [np.nanmean(est[(subj == s) & (cond == c)]) for s in np.unique(subj)]
            data.append(per)
            truth.append([np.mean(tru[(subj == s) & (cond == c)]) for s in np.unique(subj)])
        ax.boxplot(data, tick_labels=["TI1", "TI2"], widths=0.5)
        for j in range(2):
            ax.plot(np.full(len(data[j]), j + 1) + 0.15, data[j], "k*", ms=5)
            ax.plot(
                np.full(len(truth[j]), j + 1) - 0.15,
                truth[j],
                "o",
                color="C2",
                ms=4,
                mfc="none",
                label="truth" if j == 0 else None,
            )
        ax.set_title(p)
    axs[0].legend(fontsize=8)
    fig.suptitle(
        "Fig. 6 analogue: per-subject estimates (stars; median of the last 40 s, mean of 3 runs)"
        " and truth (circles)",
        fontsize=10,
    )
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_traces(d: ExperimentData, condition: str, path: Path, title: str) -> None:
    subj, cond = d.col("subject"), d.col("condition")
    rows = [("e", d.signals, "e [deg]"), ("u", d.signals, "u [-]")] + [(p, d.est, p) for p in PARAMS]
    fig, axs = plt.subplots(len(rows), 1, figsize=(10, 11), sharex=True, constrained_layout=True)
    for s in np.unique(subj):
        m = (subj == s) & (cond == condition)
        for ax, (k, src, lab) in zip(axs, rows):
            with np.errstate(invalid="ignore"):
                ax.plot(
                    d.t,
                    np.nanmean(src[k][m], axis=0),
                    lw=0.7,
                    color=f"C{s - 1}",
                    label=f"s{s}" if k == "e" else None,
                )
                if k in d.truth:
                    ax.plot(d.t, np.mean(d.truth[k][m], axis=0), lw=0.9, ls="--", color=f"C{s - 1}")
            ax.set_ylabel(lab)
    settled = d.t > 3.0  # the estimator's start-up transient would set the scale otherwise
    for ax, p in zip(axs[2:4], ("Ke", "Kedot")):
        v = d.est[p][:, settled]
        ax.set_ylim(min(0.0, np.nanpercentile(v, 1)), np.nanpercentile(v, 99.5) * 1.1)
    axs[4].set_ylim(0, 60)
    axs[5].set_ylim(0, 5)
    for ax in axs:
        ax.axvline(d.M, color="k", lw=0.8)
    axs[0].legend(ncol=8, fontsize=7, loc="upper right")
    axs[-1].set_xlabel("t [s in the measurement window]   (solid: estimates, dashed: truth)")
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_detection(
    d: ExperimentData, run: int, res, param: str, delta: float, method: str, path: Path
) -> None:
    x = d.est[param][run]
    fig, axs = plt.subplots(4, 1, figsize=(10, 7), sharex=True, constrained_layout=True)
    axs[0].plot(d.t, x, color="C3", lw=0.7, label=f"{param} estimate")
    axs[0].plot(d.t, d.truth[param][run], color="C2", lw=0.9, ls="--", label="truth")
    c = res.center[run]
    axs[0].fill_between(d.t, c - delta, c + delta, color="C0", alpha=0.3, label=f"{method} band")
    axs[0].legend(fontsize=8, ncol=3)
    v = x[d.t > 3.0]
    axs[0].set_ylim(min(0.0, np.nanpercentile(v, 1)), np.nanpercentile(v, 99.5) * 1.3)
    lv = res.level[run]
    axs[1].step(d.t, (lv >= 1).astype(int), where="post", color="C3")
    axs[1].set_ylabel("unfiltered")
    axs[2].step(d.t, (lv == 2).astype(int), where="post", color="C1")
    axs[2].set_ylabel("> dT")
    axs[3].step(d.t, res.step[run].astype(int), where="post", color="C0")
    axs[3].set_ylabel("step")
    td = res.t_d()[run]
    for ax in axs:
        ax.axvline(d.M, color="k", lw=0.8)
        if np.isfinite(td):
            ax.axvline(td, color="C0", lw=0.8, ls=":")
    m = d.meta[run]
    axs[0].set_title(
        f"{method} on {param}: {m['scenario']} subject {m['subject']} rep {m['rep']}"
        f"   t_d = {td:.2f} s (M = {d.M} s)"
        if np.isfinite(td)
        else f"{method} on {param}: {m['scenario']} subject {m['subject']}: no detection"
    )
    axs[-1].set_xlabel("t [s in the measurement window]")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig13(d: ExperimentData, detectors: dict, path: Path) -> None:
    cond = d.col("condition")
    fig, axs = plt.subplots(1, 2, figsize=(11, 3.8), constrained_layout=True, sharex=True)
    for ax, c, button in zip(axs, ("TV12F", "TV12S"), (5.2, 11.4)):
        data, names = [], []
        for name, (t_d, lab) in detectors.items():
            m = cond == c
            data.append(lags(t_d[m], lab[m], d.M))
            names.append(f"{name}\n(n={data[-1].size})")
        ax.boxplot(data, vert=False, tick_labels=names)
        ax.axvline(button, color="0.5", lw=4, alpha=0.5, label="paper's pilots' button (median)")
        ax.set_title(f"{c}: onset lag t_d - M of true positives")
        ax.set_xlabel("s")
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_sensitivity(sens: dict, path: Path) -> None:
    hps = ("delta", "dT", "ns")
    fig, axs = plt.subplots(2, 3, figsize=(12, 5.5), constrained_layout=True)
    for j, hp in enumerate(hps):
        for method, color in (("TICA", "C0"), ("MA", "C1")):
            rows = sens.get((method, hp))
            if not rows:
                continue
            v, e, acc, _ = np.array(rows).T
            axs[0, j].plot(v, e, "o-", color=color, label=method)
            axs[1, j].plot(v, acc, "o-", color=color, label=method)
        axs[0, j].set_title(f"Kedot: vary {hp}")
        axs[1, j].set_xlabel(hp)
    axs[0, 0].set_ylabel("MSE Eq. (14) [s^2]")
    axs[1, 0].set_ylabel("accuracy, TV runs [%]")
    axs[0, 0].legend()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _f(v, nd=1):
    return "-" if v is None else f"{v:.{nd}f}"


def table5(paper: dict) -> list[str]:
    lines = [
        "| Condition | Method | Parameter | TP | FP | FN | sum | Acc % | paper's pilots: TP FP FN Acc % | TI runs: FP / TN | median lag t_d - M [s] | median alarm latency [s] |",  # noqa: E501 (one table row / message)
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in ("TV12F", "TV12S"):
        for key in ("TICA-Ke", "TICA-Kedot", "MA-Ke", "MA-Kedot"):
            s = paper[key]["score"]
            method, p = key.split("-")
            pt = PAPER_TABLE5[(c, key)]
            lines.append(
                f"| {c} | {method} | {p} | {s[c]['TP']} | {s[c]['FP']} | {s[c]['FN']} | "
                f"{s[c]['sum']} | {s[c]['acc']:.0f} | {pt[0]} {pt[1]} {pt[2]} {pt[3]} | "
                f"{s['TI']['FP']} / {s['TI']['TN']} | {_f(s[c]['lag_median'], 2)} | "
                f"{_f(s[c].get('alarm_latency_median'), 2)} |"
            )
    return lines


def table3(d: ExperimentData, labels: np.ndarray, mask=None) -> list[str]:
    subj, cond = d.col("subject"), d.col("condition")
    mask = np.ones(d.n, bool) if mask is None else mask
    lines = [
        "| Subject | TI1 FP | TI1 TN | TI2 FP | TI2 TN | TV12S TP | TV12S FN | TV12S FP | TV12F TP | TV12F FN | TV12F FP |",  # noqa: E501 (one table row / message)
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    tot = np.zeros(10, int)
    for s in np.unique(subj[mask]):
        row = []
        for c, ks in (
            ("TI1", ("FP", "TN")),
            ("TI2", ("FP", "TN")),
            ("TV12S", ("TP", "FN", "FP")),
            ("TV12F", ("TP", "FN", "FP")),
        ):
            m = (subj == s) & (cond == c) & mask
            row += [int(np.sum(labels[m] == k)) for k in ks]
        tot += row
        lines.append(f"| {s} | " + " | ".join(map(str, row)) + " |")
    lines.append("| totals | " + " | ".join(map(str, tot)) + " |")
    return lines


def summary_row(name: str, s: dict) -> str:
    return (
        f"| {name} | {s['TV']['TP']} | {s['TV']['FP']} | {s['TV']['FN']} | {s['TV']['acc']:.0f} | "
        f"{s['TI']['FP']} / {s['TI']['sum']} | {s['all']['acc']:.0f} | "
        f"{_f(s['TV12F']['lag_median'], 2)} / {_f(s['TV12S']['lag_median'], 2)} | "
        f"{_f(s['TV12F'].get('alarm_latency_median'), 2)} / {_f(s['TV12S'].get('alarm_latency_median'), 2)} |"
    )


def write_report(d: ExperimentData, a: dict, out: Path, timing: dict, seed: int) -> dict:
    with warnings.catch_warnings():  # all-NaN slices (no estimate at a sample) are expected
        warnings.simplefilter("ignore", RuntimeWarning)
        return _write_report(d, a, out, timing, seed)


def _write_report(d: ExperimentData, a: dict, out: Path, timing: dict, seed: int) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig6(d, out / "fig06_ti_boxplots.png")
    fig_traces(
        d, "TV12F", out / "fig07_tv12f_traces.png", "Fig. 7 analogue: TV12F, per-subject averages of 9 runs"
    )
    fig_traces(
        d, "TV12S", out / "fig08_tv12s_traces.png", "Fig. 8 analogue: TV12S, per-subject averages of 9 runs"
    )
    ex = next(i for i, m in enumerate(d.meta) if m["condition"] == "TV12F")
    pt = a["paper"]
    fig_detection(
        d,
        ex,
        pt["TICA-Kedot"]["result"],
        "Kedot",
        pt["TICA-Kedot"]["delta"],
        "TICA",
        out / "fig11_tica_example.png",
    )
    fig_detection(
        d, ex, pt["MA-Kedot"]["result"], "Kedot", pt["MA-Kedot"]["delta"], "MA", out / "fig12_ma_example.png"
    )
    tuned = a["tuned"]
    dets = {
        "TICA-Kedot (paper)": (pt["TICA-Kedot"]["t_d"], pt["TICA-Kedot"]["score"]["labels"]),
        "MA-Kedot (paper)": (pt["MA-Kedot"]["t_d"], pt["MA-Kedot"]["score"]["labels"]),
        "CUSUM (tuned on training)": (
            tuned["CUSUM-logKedot"]["t_d"],
            tuned["CUSUM-logKedot"]["score_train"]["labels"],
        ),
        "PCUSUM (tuned on training)": (tuned["PCUSUM"]["t_d"], tuned["PCUSUM"]["score_train"]["labels"]),
    }
    fig13(d, dets, out / "fig13_lags.png")
    fig_sensitivity(a["sensitivity"], out / "sensitivity.png")
    c = tuned["CUSUM-logKedot"]
    cfg = c["config"]
    pcu = tuned["PCUSUM"]
    pcfg = pcu["config"]
    val = a["val"]
    pair = paired_lags(d, pcu, pt["MA-Kedot"], val)
    err_p, err_ma = onset_error(d, pcu["t_d"], val), onset_error(d, pt["MA-Kedot"]["t_d"], val)
    est = d.extra.get("estimator", "rls")
    est_name, est_lam = {"rls": "RLS", "iv": "IV"}[est], DEFAULT_LAM[est]
    md = [
        "# hoid-fsim experiment report",
        "",
        f"Seed {seed}, population variant `{d.extra.get('variant')}`: 8 simulated subjects x "
        f"(3 TI1, 3 TI2, 9 TV12S, 9 TV12F) = {d.n} runs, "
        f"native exact-ZOH engine, online {est_name}-ARX(2,2) (nk = {NK}, lambda = {est_lam}) on each "
        f"81.92 s measurement window. M = {d.M} s; a detection is a TP only for M < t_d < 60 s on a "
        f"time-varying run; any detection on a TI run is a FP. Simulation {timing['simulate_s']:.1f} s, "
        f"analysis {timing['analyse_s']:.1f} s (the figures' time is printed by the command).",
        "",
        *provenance(d, seed),
        "",
        "## Table 5 analogue: the paper's detectors at the paper's tuned hyperparameters",
        "",
        "TICA delta (Ke, Kedot) = (0.05, 0.02), MA delta = (0.025, 0.012), dT = 3 s, ns = 1500. "
        "TICA's reference is each subject's TI1 average, so its TI1 runs are in-sample; on TI2 the "
        "TICA band (H_c1 behaviour) is wrong by design, which is why the paper's Table 5 lists "
        "time-varying conditions only.",
        "",
        *table5(pt),
        "",
        "## Training / validation split by subject",
        "",
        f"Training subjects {[int(v) for v in np.unique(d.col('subject')[a['train']])]}, validation "
        f"subjects {[int(v) for v in np.unique(d.col('subject')[val])]}. Everything tuned is tuned "
        "on training runs only; "
        f"the numbers below are on validation runs (TV: {int((val & d.tv).sum())} runs, TI: "
        f"{int((val & ~d.tv).sum())} runs). Lags are onset "
        "t_d - M and alarm t_alarm - M of true positives (TV12F / TV12S).",
        "",
        "| Detector (validation subjects) | TV TP | TV FP | TV FN | TV Acc % | TI FP / runs | Acc % all runs | median onset lag [s] F / S | median alarm latency [s] F / S |",  # noqa: E501 (one table row / message)
        "|---|---|---|---|---|---|---|---|---|",
        summary_row("TICA-Kedot, paper's delta", a["paper_val"]["TICA-Kedot"]),
        summary_row("MA-Kedot, paper's delta", a["paper_val"]["MA-Kedot"]),
        summary_row(
            f"TICA-Kedot, delta {tuned['TICA-Kedot']['delta']:.4f} (min MSE on training)",
            tuned["TICA-Kedot"]["score_val"],
        ),
        summary_row(
            f"MA-Kedot, delta {tuned['MA-Kedot']['delta']:.4f} (min MSE on training)",
            tuned["MA-Kedot"]["score_val"],
        ),
        summary_row("CUSUM on log Kedot (tuned on training)", c["score_val"]),
        summary_row("PCUSUM, 4 parameters projected (tuned on training)", pcu["score_val"]),
        "",
        "Both CUSUMs are tuned by leave-one-subject-out cross-validation within the training "
        "subjects (the threshold from three subjects' no-change data: TI runs and TV runs up to "
        "M - 10 s; the accuracy on the fourth's runs); the final threshold comes from all four.",
        "",
        f"CUSUM configuration chosen: k = {cfg.k}, Tb = {cfg.Tb} s, h = {cfg.h:.1f} (5 % false "
        f"alarms); cross-validated accuracy {c['cv_acc']:.0f} %, training accuracy "
        f"{c['train_acc']:.0f} %.",
        "",
        "PCUSUM (`hoid_fsim.detect.projcusum`) chosen on training subjects: a detection estimator "
        f"with lambda = {pcfg.lam}, noise scales of log|Ke|, log|Kedot|, log wnm, log zeta_nm = "
        f"({', '.join(f'{v:.3f}' for v in pcfg.scales)}), direction w = "
        f"({', '.join(f'{v:+.2f}' for v in pcfg.weights)}), skip {pcfg.skip:g} s, k = {pcfg.k:g}, "
        f"Tb = {pcfg.Tb:g} s, onset (k_onset, phi) = ({pcfg.k_onset:g}, {pcfg.phi:g}), h = {pcfg.h:.2f} "
        f"({100 * pcu['fa']:g} % false alarms on the training subjects' no-change data, the rate also "
        f"chosen on training); cross-validated accuracy {pcu['cv_acc']:.0f} %, training accuracy "
        f"{pcu['train_acc']:.0f} %.",
        "",
        f"On the {pair['n']} validation runs where both PCUSUM and the paper's MA-Kedot are true "
        f"positives: median onset lag {_f(pair['lag_a'], 2)} s (PCUSUM) vs {_f(pair['lag_b'], 2)} s "
        f"(MA), median alarm latency {_f(pair['alarm_a'], 2)} s vs {_f(pair['alarm_b'], 2)} s. "
        "Against the simulated truth (the centre M + lag of each pilot's adaptation sigmoid), "
        f"t_d - truth over detected validation TV runs: median {_f(err_p['median'], 2)} s, median "
        f"|error| {_f(err_p['median_abs'], 2)} s (PCUSUM, n = {err_p['n']}); MA: median "
        f"{_f(err_ma['median'], 2)} s, |error| {_f(err_ma['median_abs'], 2)} s (n = {err_ma['n']}).",
        "",
        "### Table 3 analogue: PCUSUM detections per subject (validation subjects)",
        "",
        *table3(d, pcu["score_val"]["labels"], val),
        "",
        "## Figures",
        "",
        "![Fig. 6](fig06_ti_boxplots.png)",
        "",
        "Estimates in TI1 and TI2 against the simulated pilots' truth: the ARX(2,2) estimates are "
        "biased by the coloured remnant (wnm and zeta_nm most; see docs/results.md).",
        "",
        "![Fig. 7](fig07_tv12f_traces.png)",
        "",
        "![Fig. 8](fig08_tv12s_traces.png)",
        "",
        "![Fig. 11](fig11_tica_example.png)",
        "",
        "![Fig. 12](fig12_ma_example.png)",
        "",
        "![Fig. 13](fig13_lags.png)",
        "",
        "![sensitivity](sensitivity.png)",
        "",
        "One hyperparameter at a time around the paper's initial values (delta_Kedot = 0.022, "
        "dT = 3 s, ns = 1500), over all time-varying runs.",
    ]
    (out / "report.md").write_text("\n".join(md) + "\n")
    js = json_summary(d, a, timing, seed)
    (out / "summary.json").write_text(json.dumps(js, indent=2) + "\n")
    return js


def _clean(s: dict) -> dict:
    return {k: v for k, v in s.items() if k != "labels"}


def provenance(d: ExperimentData, seed: int) -> list[str]:
    """What tuned what: this run's own tuning, the registry's frozen detectors, the population."""
    from ..detect.registry import TUNED_ON
    from ..pilot.names import BENCHMARK_SEEDS, CALIBRATION_SEEDS

    lines = [
        "## Tuning provenance",
        "",
        f"- This report tunes TICA / MA delta, CUSUM and PCUSUM on the training subjects of "
        f"seed {seed} (`{d.extra.get('variant')}` population) and scores them on its validation "
        "subjects.",
        "- The detectors the monitor runs (`--detect`) are frozen in the registry: "
        + "; ".join(f"{n}: {t.by}" for n, t in TUNED_ON.items() if t.seeds)
        + ". The paper's "
        "band detectors keep the paper's own hyperparameters.",
        f"- The `paper` population variant was calibrated with the paper's TICA / MA only, on "
        f"seeds {CALIBRATION_SEEDS[0]}-{CALIBRATION_SEEDS[-1]} "
        "(`benchmarks/calibrate_population.py`).",
        f"- `hoid-fsim benchmark` reports on unseen seeds (default "
        f"{', '.join(map(str, BENCHMARK_SEEDS))}) and refuses the seeds above.",
    ]
    if any(seed in t.seeds for t in TUNED_ON.values()) or seed in CALIBRATION_SEEDS:
        lines += [
            "",
            f"**Seed {seed} tuned or calibrated something: the frozen detectors' figures "
            "on it are in-sample.**",
        ]
    return lines


def json_summary(d: ExperimentData, a: dict, timing: dict, seed: int) -> dict:
    pt, tuned = a["paper"], a["tuned"]
    cfg = tuned["CUSUM-logKedot"]["config"]
    return {
        "seed": seed,
        "population": d.extra.get("variant"),
        "runs": d.n,
        "M": d.M,
        "timing": timing,
        "max_abs_e": float(np.max(d.extra["max_abs_e"])),
        "table5": {k: {c: _clean(v["score"])[c] for c in ("TV12F", "TV12S", "TI")} for k, v in pt.items()},
        "validation": {
            **{f"{k} (paper)": _clean(v) for k, v in a["paper_val"].items()},
            **{f"{k} (tuned)": _clean(v["score_val"]) for k, v in tuned.items()},
        },
        "cusum_config": {
            "params": list(cfg.params),
            "k": cfg.k,
            "Tb": cfg.Tb,
            "h": cfg.h,
            "log": cfg.log,
            "scale": cfg.scale,
        },
        "pcusum_config": {
            k: (list(v) if isinstance(v, tuple) else (None if v == np.inf else v))
            for k, v in tuned["PCUSUM"]["config"].__dict__.items()
        },
        "pcusum_vs_ma_paired_val": paired_lags(d, tuned["PCUSUM"], pt["MA-Kedot"], a["val"]),
        "lags": {k: {c: v["score"][c]["lag_median"] for c in ("TV12F", "TV12S")} for k, v in pt.items()},
    }
