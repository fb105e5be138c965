"""Calibration of a population variant against the paper's real pilots (not a test; prints figures).

The paper's own detectors (TICA and MA on Ke and Kedot, with its tuned hyperparameters, Sec.
IV.E.2) are run on the simulated experiment of each seed, and their Table 5 accuracies (time-
varying runs only) and MA-Kedot true-positive lags are printed beside the paper's. Only the
paper's detectors are looked at: no detector of ours takes part in the calibration, and the
seeds are :data:`~hoid_fsim.pilot.population.CALIBRATION_SEEDS` unless told otherwise (never
report results on them).

    python benchmarks/calibrate_population.py [--variant paper] [--seeds 1001,...] [--set drift=0.1,0.2 ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import warnings
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from hoid_fsim.pilot import population as pop

#: Table 5 of the paper (accuracy %, time-varying runs) and the MA-Kedot TP lag medians [s]
TABLE5 = {
    ("TICA", "Ke"): (22, 15),
    ("TICA", "Kedot"): (57, 58),
    ("MA", "Ke"): (12, 13),
    ("MA", "Kedot"): (43, 42),
}
LAGS = {"TICA-Kedot": (6.4, 9.9), "MA-Kedot": (4.6, 6.9)}


def one_seed(args):
    seed, variant, overrides = args
    warnings.simplefilter("ignore", RuntimeWarning)
    from hoid_fsim.experiment.analysis import paper_detectors
    from hoid_fsim.experiment.protocol import run_experiment

    if overrides:  # a trial variant, registered in this worker only
        pop.VARIANTS[variant] = dataclasses.replace(pop.VARIANTS[variant], **overrides)
    d = run_experiment(seed=seed, variant=variant)
    res = paper_detectors(d)
    out = {}
    for k, v in res.items():
        s = v["score"]
        out[k] = {c: (s[c]["acc"], s[c]["lag_median"], s[c]["FP"], s[c]["FN"]) for c in ("TV12F", "TV12S")}
    out["max_abs_e"] = float(d.extra["max_abs_e"].max())
    out["rms_e"] = float(np.median(d.rms_e))
    return out


def parse_set(items):
    out = {}
    for it in items or ():
        k, v = it.split("=")
        vals = tuple(float(x) for x in v.split(","))
        out[k] = vals if len(vals) > 1 else vals[0]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="paper")
    ap.add_argument("--seeds", default=",".join(map(str, pop.CALIBRATION_SEEDS)))
    ap.add_argument("--set", nargs="*", metavar="FIELD=LO,HI", help="override variant fields")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    over = parse_set(a.set)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(one_seed, [(s, a.variant, over) for s in seeds]))
    print(f"variant {a.variant} {over or ''} seeds {seeds} ({time.perf_counter() - t0:.0f} s)")
    print(
        f"{'detector':12s} {'TV12F ours':>11s} {'paper':>6s} {'TV12S ours':>11s} {'paper':>6s}"
        f" {'TP lag F / S ours':>18s} {'paper':>11s}"
    )
    for (m, p), (pf, ps) in TABLE5.items():
        k = f"{m}-{p}"
        acc = [np.mean([r[k][c][0] for r in rows]) for c in ("TV12F", "TV12S")]
        lag = [
            np.nanmedian([np.nan if r[k][c][1] is None else r[k][c][1] for r in rows])
            for c in ("TV12F", "TV12S")
        ]
        fp = [np.mean([r[k][c][2] for r in rows]) for c in ("TV12F", "TV12S")]
        fn = [np.mean([r[k][c][3] for r in rows]) for c in ("TV12F", "TV12S")]
        pl = LAGS.get(k)
        print(
            f"{k:12s} {acc[0]:10.1f}% {pf:5d}% {acc[1]:10.1f}% {ps:5d}% {lag[0]:8.1f} / {lag[1]:4.1f} s"
            f" {(f'{pl[0]} / {pl[1]} s') if pl else '':>11s}   FP {fp[0]:.1f}/{fp[1]:.1f} FN {fn[0]:.1f}/{fn[1]:.1f}"  # noqa: E501 (one table row / message)
        )
    print(
        f"max |e| over all runs {max(r['max_abs_e'] for r in rows):.2f} deg, "
        f"median RMS(e) {np.median([r['rms_e'] for r in rows]):.2f} deg"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
