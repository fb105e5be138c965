"""``hoid-fsim experiment``: the paper's whole experiment and its report."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from . import common


def add(sub) -> None:
    x = sub.add_parser(
        "experiment", help="the paper's whole experiment with simulated subjects, and its report"
    )
    x.add_argument("--seed", type=int, default=0, help="seed of the population and the runs (default 0)")
    x.add_argument("--out", metavar="DIR", help="report folder (default out/experiment)")
    x.add_argument(
        "--engine",
        choices=("native", "jsbsim"),
        default="native",
        help="CE engine (default native: the 192 runs in seconds; jsbsim gives the same numbers to ~1e-12)",
    )
    x.add_argument(
        "--json", action="store_true", help="print the Table-5 analogue and lags as one JSON object"
    )
    common.population_arg(x)
    common.estimator_arg(x, "rls")
    x.set_defaults(func=main)


def main(a) -> int:
    import time

    from tqdm import tqdm

    from ..experiment.analysis import analyse
    from ..experiment.protocol import run_experiment
    from ..experiment.report import write_report

    out = Path(a.out or "out/experiment")
    bar = tqdm(
        total=192 * 2,
        desc="experiment",
        unit="run",
        disable=a.json or not sys.stderr.isatty(),
        file=sys.stderr,
    )

    def progress(done, total, label):
        bar.total = 2 * total
        bar.n = done if label == "simulated" else total + done
        bar.set_postfix_str(label)
        bar.refresh()

    t0 = time.perf_counter()
    d = run_experiment(
        a.seed, engine=a.engine, progress=progress, variant=a.population, estimator=a.estimator
    )
    t1 = time.perf_counter()
    an = analyse(d)
    t2 = time.perf_counter()
    bar.close()
    timing = {"simulate_s": round(t1 - t0, 2), "analyse_s": round(t2 - t1, 2)}
    js = write_report(d, an, out, timing, a.seed)
    timing["report_s"] = round(time.perf_counter() - t2, 2)
    if a.json:
        print(json.dumps(js))
    else:
        v = js["validation"]
        print(
            f"{d.n} runs: simulated + identified {timing['simulate_s']:.1f} s, analysed "
            f"{timing['analyse_s']:.1f} s, report {timing['report_s']:.1f} s -> {out / 'report.md'}"
        )
        for k, s in js["table5"].items():
            print(
                f"  {k:11s} (paper's hyperparameters)  TV12F acc {s['TV12F']['acc']:5.1f} %  "
                f"TV12S acc {s['TV12S']['acc']:5.1f} %  TI FP {s['TI']['FP']}/{s['TI']['sum']}"
            )
        for k, s in v.items():
            print(
                f"  validation {k:26s} all-runs acc {s['all']['acc']:5.1f} %  TI FP "
                f"{s['TI']['FP']}/{s['TI']['sum']}  lag F/S {s['TV12F']['lag_median']} / {s['TV12S']['lag_median']}"  # noqa: E501 (one table row / message)
            )
    return 0
