"""Benchmark (not a test; prints figures): how many short no-change trials each detector alarms
in, read the way ``hoid-fsim identify --detect`` reads a recorded trial.

The trials stand in for a laboratory's recordings of people tracking a task that never changes
(the detection issue's 15 human trials of 120 s at 60 Hz): each is a ``--length`` s piece of the
one-hour TI1 and TI2 flights of ``benchmarks/continuous_detection.py`` (8 subjects per seed,
pieces ``--every`` 3 apart so that they do not share a pilot's slow wander), replayed from its
first sample with a fresh estimator (its warm-up included, as in a file), at ``--rate``. Any
alarm is a false one. ``--nk 28`` fixes the delay at 28 samples whatever the rate (0.45 s at
60 Hz): what a delay that does not follow the rate does to the detectors that read the RLS.

    python benchmarks/trial_alarms.py [--seeds 301] [--rate 60] [--nk 28] [--length 120]
"""

from __future__ import annotations

import argparse
import time
import warnings
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from continuous_detection import flight  # the cached one-hour flights (this folder)

NAMES = "PCUSUM,CUSUM,MA-Kedot,LOOP"


def trial(args) -> dict:
    """First alarm [s from the trial's start] or None per detector, for one trial."""
    path, k, j, n, nk, names = args
    warnings.simplefilter("ignore", RuntimeWarning)
    from hoid_fsim.detect.registry import detect_on_traces
    from hoid_fsim.ident.replay import identify_arrays

    z = np.load(path)
    dt = float(z["dt"])
    e, u = z["e"][k, j * n : (j + 1) * n], z["u"][k, j * n : (j + 1) * n]
    tr, _ = identify_arrays(np.arange(n) * dt, e, u, nk=nk, dt=dt)
    return detect_on_traces(tr, names, dt, signals=(e, u), nk=nk)[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="301")
    ap.add_argument("--rate", type=float, default=None, help="[Hz] sample rate (default the scenario's 100)")
    ap.add_argument("--nk", default=None, help="ARX delay in samples (default: 0.27 s at the rate)")
    ap.add_argument("--length", type=float, default=120.0, help="[s] of each trial")
    ap.add_argument("--every", type=int, default=3, help="take every N-th piece of each flight")
    ap.add_argument("--detect", default=NAMES)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--cache", default="out/continuous-cache")
    a = ap.parse_args()
    names = a.detect.split(",")
    dt = None if a.rate is None else 1.0 / a.rate
    nk = None if a.nk is None else int(a.nk)
    t0 = time.perf_counter()
    seeds = [int(x) for x in a.seeds.split(",")]
    with ProcessPoolExecutor(a.jobs) as ex:
        paths = list(ex.map(flight, [(sc, s, 1.0, a.cache, dt) for sc in ("ti1", "ti2") for s in seeds]))
        work = []
        for p in paths:
            z = np.load(p)
            n = int(round(a.length / float(z["dt"])))
            pieces = z["e"].shape[1] // n
            starts = range(0, pieces, a.every)
            work += [(p, k, j, n, nk, names) for k in range(z["e"].shape[0]) for j in starts]
        res = list(ex.map(trial, work))
    rate = 100.0 if a.rate is None else a.rate
    nk_txt = f"nk {nk}" if nk is not None else "nk default (0.27 s)"
    print(
        f"{len(res)} no-change trials of {a.length:g} s at {rate:g} Hz (TI1, TI2; seeds {a.seeds}, "
        f"subjects 1-8), {nk_txt}, in {time.perf_counter() - t0:.0f} s"
    )
    print(f"{'detector':10s} {'alarmed':>14s} {'first alarm p50':>16s} {'in the first 20 s':>18s}")
    for m in names:
        ta = np.array([np.nan if r[m] is None else r[m] for r in res])
        hit = np.isfinite(ta)
        p50 = f"{np.median(ta[hit]):.1f} s" if hit.any() else "-"
        share = f"{int(hit.sum())} ({100.0 * hit.mean():.1f} %)"
        print(f"{m:10s} {share:>14s} {p50:>16s} {int(np.sum(ta[hit] < 20.0)):>18d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
