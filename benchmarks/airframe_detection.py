"""Benchmark (not a test; prints figures): the registry's detectors, frozen, on the real airframe
(JSBSim c172r), which nothing was tuned on: the test of generality. The per-run part of
``hoid-fsim benchmark --airframe`` (:mod:`hoid_fsim.experiment.airframe_bench`), on any seeds and
detectors: each event scenario is scored as detected when event < t_d < event + 15 s (before: an
alarm before the event), and the control flights (``c172-steady``, ``c172-rss-steady``: no
change) by their detections in the same window. Each event's information limit (Lai's bound on
the mean delay at one false alarm per hour, median over the flights' pilots; ``hoid-fsim bound``)
is printed with it, and each detector's median alarm delay (t_alarm - event, of the detected
flights) as a ratio to it.

    python benchmarks/airframe_detection.py [--seeds 41,42,43] [--detect LOOP-W,LOOP,GLR,PCUSUM]
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

from hoid_fsim.experiment.airframe_bench import CONTROLS, EVENTS, NAMES, per_run_row, run_job


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="41,42,43")
    ap.add_argument("--detect", default=",".join(NAMES))
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    names = tuple(a.detect.split(","))
    scenarios = (*EVENTS, *CONTROLS)
    work = [(s, int(x), names) for s in scenarios for x in a.seeds.split(",")]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.jobs) as ex:
        res = list(ex.map(run_job, work))
    print(f"{len(work) * 8} flights in {time.perf_counter() - t0:.0f} s; seeds {a.seeds}, subjects 1-8")
    print(
        f"{'scenario':20s} {'bound':>7s} {'detector':10s} {'in (event, +15 s)':>18s} {'before event':>13s} "
        f"{'median t_d - event':>19s} {'t_alarm - event / bound':>24s}"
    )
    f = lambda x, fmt: "-" if x is None else fmt.format(x)  # noqa: E731
    for sc in scenarios:
        jobs = [r for r in res if r["scenario"] == sc]
        for n in names:
            x = per_run_row(jobs, n)
            lag, ratio = f(x["lag_median"], "{:.2f}"), f(x["ratio_to_bound"], "{:.1f}")
            print(
                f"{sc:20s} {f(x['bound'], '{:.1f}s'):>7s} {n:10s} {x['in_window']:>10d} / {x['flights']:<5d} "
                f"{x['before']:>13d} {lag:>19s} {ratio:>24s}"
            )
    print(f"max |e| {max(r['max_abs_e'] for r in res):.2f} deg")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
