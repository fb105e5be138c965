"""Files and terminal table of ``hoid-fsim benchmark``: ``benchmark.md``, ``benchmark.json`` and
``benchmark.png`` (accuracy per variant per detector, with one standard error)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..pilot.population import VARIANTS
from .benchmark import PAIR_WITH, BenchmarkResult


def _f(x, fmt="{:.1f}", none="-"):
    return none if x is None or (isinstance(x, float) and not np.isfinite(x)) else fmt.format(x)


def leak_banner(r: BenchmarkResult) -> str:
    if not r.leaks:
        return ""
    lines = [f"seed {s}: {', '.join(w)}" for s, w in r.leaks.items()]
    return (
        "WARNING: scored on seeds that tuned or calibrated something; these figures are "
        "optimistic and must not be reported as results on unseen pilots:\n  " + "\n  ".join(lines)
    )


def rows(r: BenchmarkResult, table: dict) -> list[list[str]]:
    """One row per detector and variant (then 'overall'): the columns of :data:`HEADER`."""
    out = []
    for n in r.names:
        for v in (*r.variants, "overall"):
            s = table[n][v]
            paired = (
                (
                    f"{_f(s['paired_lag'], '{:.2f}')} vs {_f(s['paired_lag_ref'], '{:.2f}')} "
                    f"(n={s['paired_n']})"
                )
                if n != PAIR_WITH
                else "-"
            )
            alarm = (
                f"{_f(s['paired_alarm'], '{:.2f}')} vs {_f(s['paired_alarm_ref'], '{:.2f}')}"
                if n != PAIR_WITH
                else "-"
            )
            out.append(
                [
                    n,
                    v,
                    f"{s['acc']:.1f} +- {s['acc_se']:.1f}",
                    f"{s['ti_false_alarms']}/{s['ti_runs']}",
                    f"{s['fp_before']} / {s['fp_after']}",
                    str(s["FN"]),
                    _f(s["lag_median"], "{:.2f}"),
                    _f(s["alarm_latency_median"], "{:.2f}"),
                    paired,
                    alarm,
                    _f(s["onset_error_median"], "{:+.2f}")
                    + " / "
                    + _f(s["onset_error_median_abs"], "{:.2f}"),
                ]
            )
    return out


HEADER = [
    "detector",
    "variant",
    "accuracy % +- se",
    "TI false alarms",
    "FP before M / after 60 s",
    "FN",
    "onset lag [s]",
    "alarm latency [s]",
    f"onset lag vs {PAIR_WITH} (paired)",
    f"alarm vs {PAIR_WITH} (paired)",
    "onset error vs truth med / med|.|",
]


def terminal_table(r: BenchmarkResult, table: dict) -> str:
    short = [
        "detector",
        "variant",
        "acc % +- se",
        "TI FA",
        "FP <M / >60",
        "FN",
        "lag",
        "alarm",
        f"lag vs {PAIR_WITH}",
        "onset err",
    ]
    body = [[x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[10]] for x in rows(r, table)]
    w = [max(len(str(c)) for c in col) for col in zip(short, *body)]
    fmt = lambda cells: "  ".join(str(c).ljust(k) for c, k in zip(cells, w))  # noqa: E731
    lines = [fmt(short), fmt(["-" * k for k in w])]
    prev = None
    for b in body:
        if prev is not None and b[0] != prev:
            lines.append("")
        lines.append(fmt(b))
        prev = b[0]
    return "\n".join(lines)


def markdown(r: BenchmarkResult, table: dict) -> str:
    n_runs = sum(j["tallies"][r.names[0]].n for j in r.jobs)
    md = ["# hoid-fsim benchmark", ""]
    if r.leaks:
        md += ["> **" + leak_banner(r).replace("\n  ", "<br>") + "**", ""]
    md += [
        f"{len(r.names)} detectors, {len(r.variants)} population variants x seeds "
        f"{', '.join(map(str, r.seeds))} = {len(r.jobs)} simulated experiments, {n_runs} runs "
        f"(8 subjects x 24 runs each), {r.wall_s:.0f} s.",
        "",
        "Scored by the paper's rules (Sec. III.E): a time-varying run is a TP when the onset "
        "t_d falls in M < t_d < 60 s (window time), an FP before or after, an FN with no "
        "detection; any detection on a time-invariant run is an FP. Accuracy is Eq. (16) over "
        "all runs, with one binomial standard error. Lags are medians over true positives, "
        f"the paired ones over the runs where both the detector and {PAIR_WITH} are TP. Onset "
        "error: t_d minus the centre of the simulated pilot's own adaptation (ground truth).",
        "",
        "## Variants",
        "",
    ]
    md += [f"- `{v}`: {VARIANTS[v].doc}" for v in r.variants]
    md += [
        "",
        "## Summary (accuracy %, all runs)",
        "",
        "| detector | " + " | ".join(r.variants) + " | overall | mean of variants | worst |",
        "|---|" + "---|" * (len(r.variants) + 3),
    ]
    for n in r.names:
        t = table[n]
        md.append(
            f"| {n} | "
            + " | ".join(f"{t[v]['acc']:.1f} +- {t[v]['acc_se']:.1f}" for v in r.variants)
            + f" | {t['overall']['acc']:.1f} | {t['overall']['acc_mean_of_variants']:.1f} | "
            f"{t['overall']['acc_worst_variant']:.1f} ({t['overall']['worst_variant']}) |"
        )
    md += ["", "## Every figure", "", "| " + " | ".join(HEADER) + " |", "|---" * len(HEADER) + "|"]
    md += ["| " + " | ".join(x) + " |" for x in rows(r, table)]
    md += [
        "",
        "## Loop health",
        "",
        "| variant | max abs(e) over all runs [deg] | median RMS(e) [deg] |",
        "|---|---|---|",
    ]
    for v, h in r.loop_health().items():
        md.append(f"| {v} | {h['max_abs_e']:.2f} | {h['rms_e_median']:.2f} |")
    md += ["", "## Tuning provenance", ""]
    from ..detect.registry import TUNED_ON
    from ..pilot.population import CALIBRATION_SEEDS

    for n in r.names:
        t = TUNED_ON[n]
        md.append(f"- {n}: {t.by}" + (f" (seeds {', '.join(map(str, t.seeds))})" if t.seeds else ""))
    md.append(
        f"- the `paper` population variant: calibrated with the paper's TICA / MA only, on "
        f"seeds {CALIBRATION_SEEDS[0]}-{CALIBRATION_SEEDS[-1]}"
    )
    return "\n".join(md) + "\n"


def to_json(r: BenchmarkResult, table: dict) -> dict:
    return {
        "variants": list(r.variants),
        "seeds": list(r.seeds),
        "detectors": list(r.names),
        "wall_s": round(r.wall_s, 1),
        "tuned_seeds_scored": {str(k): v for k, v in r.leaks.items()},
        "table": table,
        "loop_health": r.loop_health(),
    }


def plot(r: BenchmarkResult, table: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = (*r.variants, "overall")
    x = np.arange(len(groups))
    w = 0.8 / len(r.names)
    fig, ax = plt.subplots(figsize=(max(8, 1.6 * len(groups)), 5))
    for k, n in enumerate(r.names):
        acc = [table[n][g]["acc"] for g in groups]
        se = [table[n][g]["acc_se"] for g in groups]
        ax.bar(x + (k - (len(r.names) - 1) / 2) * w, acc, w, yerr=se, capsize=2, label=n)
    ax.set_xticks(x, groups)
    ax.set_ylabel("accuracy, paper's rules [%]")
    ax.set_ylim(0, 100)
    ax.axhline(90, color="grey", lw=0.8, ls="--")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(ncol=min(6, len(r.names)), fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.08))
    title = f"seeds {', '.join(map(str, r.seeds))}"
    if r.leaks:
        title += "  (WARNING: includes tuning seeds)"
    ax.set_title(f"detector accuracy per population variant, {title} (one standard error)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write(r: BenchmarkResult, out: Path) -> tuple[dict, list[Path]]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = r.table()
    paths = [out / "benchmark.md", out / "benchmark.json", out / "benchmark.png"]
    paths[0].write_text(markdown(r, table))
    paths[1].write_text(json.dumps(to_json(r, table), indent=1, default=float) + "\n")
    plot(r, table, paths[2])
    return table, paths


# ---------------------------------------------------------------- whole flights
FLIGHT_COLUMNS = [
    "detector",
    "changes in 10 / 20 / 30 s",
    "fast in 10 s, slow in 20 s",
    "median delay fast / slow [s]",
    "x Lai bound (fast): as simulated / equal level",
    "false alarms / h: H_c1, H_c2, c172-steady; switching",
]


def _flight_cells(n: str, s: dict) -> list[str]:
    f = lambda k: _f(s.get(k), "{:.2f}")  # noqa: E731
    return [
        n,
        " / ".join(_f(s[f"within_{w}s"], "{:.0f}") for w in (10, 20, 30)) + " %",
        f"{_f(s['fast_within_10s'], '{:.0f}')} %, {_f(s['slow_within_20s'], '{:.0f}')} %",
        f"{_f(s['delay_median_fast'])} / {_f(s['delay_median_slow'])}",
        f"{_f(s['ratio_to_bound'], '{:.0f}')} / {_f(s['ratio_to_bound_equal'], '{:.1f}')}",
        f"{f('false_per_hour_H_c1')}, {f('false_per_hour_H_c2')}, {f('false_per_hour_c172-steady')}; "
        f"{f('false_per_hour_switching')}",
    ]


def flights_markdown(r, table: dict) -> str:
    from ..pilot.population import get_variant

    hours = table[r.names[0]]["overall"]["hours"]
    md = [
        "## Whole flights (the headline)",
        "",
        f"{len(r.variants)} populations x seeds {', '.join(map(str, r.seeds))}, 8 pilots each: a switching "
        f"flight of 12 min (six H_c1 <-> H_c2 changes, fast and slow in both directions), 10 min of constant "
        f"H_c1 and H_c2, 5 min of c172-steady ({', '.join(f'{k} {v:.1f} h' for k, v in hours.items())} "
        f"in all), {r.wall_s:.0f} s.",
        "",
        "A change counts when an event with its onset after M - 5 s alarms within the time; its delay is "
        "t_alarm - M; every other event is a false alarm. The Lai bound: the least mean delay any detector "
        "can have at 1 false alarm per hour, for the same pilots' fast changes, with the remnant's level as "
        "the simulator sets it (it follows the adaptation) and held equal (`hoid-fsim bound`). `oracle`: a "
        "CUSUM of the exact nominal models' likelihood ratio, which knows all but the pilots' own variation.",
        "",
        "### All populations",
        "",
        "| " + " | ".join(FLIGHT_COLUMNS) + " |",
        "|---" * len(FLIGHT_COLUMNS) + "|",
    ]
    md += ["| " + " | ".join(_flight_cells(n, table[n]["overall"])) + " |" for n in r.names]
    md += [
        "",
        "### Per population: changes in 10 s, false alarms per hour (worst constant flight; switching)",
        "",
        "| population | " + " | ".join(r.names) + " | worst 10 s RMS(e) / median |",
        "|---|" + "---|" * (len(r.names) + 1),
    ]
    health = r.loop_health()
    for v in r.variants:
        cells = []
        for n in r.names:
            s = table[n][v]
            fa = _f(s["false_per_hour_worst_constant"], "{:.2f}")
            cells.append(
                f"{_f(s['within_10s'], '{:.0f}')} %; {fa}; {_f(s['false_per_hour_switching'], '{:.2f}')}"
            )
        md.append(f"| `{v}` | " + " | ".join(cells) + f" | {health[v]:.1f} |")
    md += ["", "Populations:", ""]
    md += [f"- `{v}`: {get_variant(v).doc}" for v in r.variants]
    return "\n".join(md) + "\n"


def flights_terminal(r, table: dict) -> str:
    return _text_table(FLIGHT_COLUMNS, [_flight_cells(n, table[n]["overall"]) for n in r.names])


def flights_plot(r, table: dict, path: Path) -> None:
    """Per population: the share of changes alarmed within 10 s and the worst constant flight's
    false alarms per hour, per detector."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.arange(len(r.variants))
    w = 0.8 / len(r.names)
    fig, axs = plt.subplots(2, 1, figsize=(max(10, 0.9 * len(r.variants)), 7), sharex=True)
    for k, n in enumerate(r.names):
        off = x + (k - (len(r.names) - 1) / 2) * w
        axs[0].bar(off, [table[n][v]["within_10s"] or 0 for v in r.variants], w, label=n)
        axs[1].bar(off, [table[n][v]["false_per_hour_worst_constant"] or 0 for v in r.variants], w, label=n)
    axs[0].set_ylabel("changes alarmed in 10 s [%]")
    axs[0].set_ylim(0, 100)
    axs[1].set_ylabel("false alarms / h, worst constant flight")
    axs[1].axhline(1.0, color="grey", lw=0.8, ls="--")
    axs[1].set_yscale("symlog", linthresh=1.0)
    axs[1].set_xticks(x, r.variants, rotation=45, ha="right", fontsize=8)
    axs[0].legend(ncol=len(r.names), fontsize=8)
    axs[0].set_title(f"whole flights, seeds {', '.join(map(str, r.seeds))}", fontsize=9)
    for ax in axs:
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _save(out: Path, stem: str, md: str, js: dict, plot) -> list[Path]:
    """``STEM.md``, ``STEM.json`` and ``STEM.png`` (``plot(path)``) in folder ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{stem}.md", out / f"{stem}.json", out / f"{stem}.png"]
    paths[0].write_text(md)
    paths[1].write_text(json.dumps(js, indent=1, default=float) + "\n")
    plot(paths[2])
    return paths


def write_flights(r, out: Path) -> tuple[dict, list[Path]]:
    table = r.table()
    js = {
        "variants": list(r.variants), "seeds": list(r.seeds), "detectors": list(r.names),
        "flights": list(r.kinds), "wall_s": round(r.wall_s, 1), "table": table,
        "loop_health": r.loop_health(), "tuned_seeds_scored": {str(k): v for k, v in r.leaks.items()},
    }  # fmt: skip
    md = flights_markdown(r, table)
    return table, _save(out, "flights", md, js, lambda p: flights_plot(r, table, p))


# ---------------------------------------------------------------- the airframe table
AIRFRAME_RUN_COLUMNS = ["scenario", "bound", "detector", "onset in (event, +15 s)", "before event",
                        "median t_alarm - event [s]", "x bound"]  # fmt: skip
AIRFRAME_FLIGHT_COLUMNS = ["flight", "detector", "changes in 10 / 15 / 30 s", "median delay [s]", "bound",
                           "x bound", "false alarms / h"]  # fmt: skip


def airframe_rows(r, table: dict) -> tuple[list[list[str]], list[list[str]]]:
    """The per-run rows (a control flight's 'in window' are false alarms) and the whole-flight
    rows (a steady flight's are its false alarms only), as text cells."""
    runs = []
    for sc, per in table["per_run"].items():
        for n in r.names:
            x = per[n]
            runs.append([
                sc, _f(x["bound"], "{:.1f} s"), n, f"{x['in_window']} / {x['flights']}", str(x["before"]),
                _f(x["delay_median"], "{:.1f}"), _f(x["ratio_to_bound"], "{:.1f}"),
            ])  # fmt: skip
    flights = []
    for kind, per in table["flights"].items():
        for n in r.names:
            s = per[n]
            changes = (
                " / ".join(_f(s[f"within_{w}s"], "{:.0f}") for w in (10, 15, 30)) + f" % of {s['changes']}"
                if s["changes"]
                else "-"
            )
            flights.append([
                kind, n, changes, _f(s["delay_median_fast"], "{:.1f}"), _f(s["bound"], "{:.1f} s"),
                _f(s["ratio_to_bound"], "{:.1f}"), _f(s["false_per_hour"], "{:.2f}"),
            ])  # fmt: skip
    return runs, flights


def _text_table(cols: list[str], body: list[list[str]]) -> str:
    w = [max(len(str(c)) for c in col) for col in zip(cols, *body)]
    fmt = lambda cells: "  ".join(str(c).ljust(k) for c, k in zip(cells, w))  # noqa: E731
    return "\n".join([fmt(cols), fmt(["-" * k for k in w]), *map(fmt, body)])


def airframe_terminal(r, table: dict) -> str:
    runs, flights = airframe_rows(r, table)
    return _text_table(AIRFRAME_RUN_COLUMNS, runs) + "\n\n" + _text_table(AIRFRAME_FLIGHT_COLUMNS, flights)


def airframe_markdown(r, table: dict) -> str:
    from .flights import AIRFRAME_CYCLE_S

    runs, flights = airframe_rows(r, table)
    hours = {k: per[r.names[0]]["hours"][k] for k, per in table["flights"].items()}
    md = [
        "## The airframe (JSBSim c172)",
        "",
        f"The `paper` pilots of seeds {', '.join(map(str, r.seeds))}, 8 per seed, {r.wall_s:.0f} s. "
        "The bound is Lai's least mean delay at 1 false alarm per hour (median over the pilots, "
        "`hoid-fsim bound`); 'x bound' is a detector's median alarm delay over it.",
        "",
        "### Per run (87 s, the event at 45 s)",
        "",
        "Detected: onset in (event, event + 15 s). On a control flight (no event) those are false alarms.",
        "",
        "| " + " | ".join(AIRFRAME_RUN_COLUMNS) + " |",
        "|---" * len(AIRFRAME_RUN_COLUMNS) + "|",
        *("| " + " | ".join(c) + " |" for c in runs),
        "",
        f"### Whole flights ({AIRFRAME_CYCLE_S / 60:.0f} min each)",
        "",
        "The cycles of the two events whose bound is under 5 s (`c172-rss-cycle-1h`, "
        "`c172-elevator-cycle-1h`: the event and its undoing every 90-120 s) and their steady flights "
        f"({', '.join(f'{k} {v:.1f} h' for k, v in hours.items())}). A change counts when an event "
        "with its onset after M - 5 s alarms within the time.",
        "",
        "| " + " | ".join(AIRFRAME_FLIGHT_COLUMNS) + " |",
        "|---" * len(AIRFRAME_FLIGHT_COLUMNS) + "|",
        *("| " + " | ".join(c) + " |" for c in flights),
    ]
    return "\n".join(md) + "\n"


def airframe_plot(r, table: dict, path: Path) -> None:
    """Per scenario and detector: the flights detected in (event, +15 s) [%], the bound above."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scs = list(table["per_run"])
    x = np.arange(len(scs))
    w = 0.8 / len(r.names)
    fig, ax = plt.subplots(figsize=(11, 4))
    for k, n in enumerate(r.names):
        pct = [table["per_run"][s][n]["in_window_pct"] or 0 for s in scs]
        ax.bar(x + (k - (len(r.names) - 1) / 2) * w, pct, w, label=n)
    for i, s in enumerate(scs):
        b = table["per_run"][s][r.names[0]]["bound"]
        ax.text(i, 102, "control" if b is None else f"bound {b:.1f} s", ha="center", fontsize=8)
    ax.axhline(90, color="grey", lw=0.8, ls="--")
    ax.set_ylim(0, 110)
    ax.set_ylabel("flights with an onset in (event, +15 s) [%]")
    ax.set_xticks(x, scs, fontsize=8)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_airframe(r, out: Path) -> tuple[dict, list[Path]]:
    table = r.table()
    js = {"seeds": list(r.seeds), "detectors": list(r.names), "wall_s": round(r.wall_s, 1), "table": table,
          "tuned_seeds_scored": {str(k): v for k, v in r.leaks.items()}}  # fmt: skip
    md = airframe_markdown(r, table)
    return table, _save(out, "airframe", md, js, lambda p: airframe_plot(r, table, p))
