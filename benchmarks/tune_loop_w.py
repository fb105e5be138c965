"""Tuning (not a test; prints figures): LOOP-W's threshold, on training points and seeds only.

LOOP-W (:mod:`hoid_fsim.detect.loop` with ``wander`` and ``level``) takes its null from the
pilot's own variation on its reference, so one threshold should hold for pilots who wander more
or less. This sets it: the 8 pilots of each training sweep point (``train-*``: other values of
the sweep's mechanisms than any reported point) and training seed fly 10 min of constant H_c1
and of constant H_c2 (:mod:`hoid_fsim.experiment.flights`), and for each ``h`` of a grid the
re-arming detector's false alarms per hour are counted on each (point, condition). The chosen
``h`` is the smallest with at most ``--per-hour`` on every one of them. The switching flights of
the same points show what each ``h`` costs in changes found; no ``h`` is chosen on them, but the
groups' length is: among the lengths (``--set group=``) for which an ``h`` holds, the one whose
``h`` (with its margin) finds the most changes.

    python benchmarks/tune_loop_w.py [--seeds 11,12] [--h 5,6,6.5,7,7.5,8,9,10] [--per-hour 1]
        [--prefilter both|remnant|nms]

``--prefilter`` is a study (docs/detectors.md, "A whitening prefilter"): the detector reads
``e`` and ``u`` both filtered by the IV estimator's fixed prefilter ``L(q)``, or by one of its
two parts, its remnant whitening ``1 - p q^-1`` or its neuromuscular ``1 / A0(q)`` (from rest at
0, on simulated flights without a missing sample: a NaN would run through the filter).
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np
from scipy.signal import lfilter

from hoid_fsim.experiment.flights import Flight, FlightScore, detector_events, fly, score
from hoid_fsim.ident.iv import prefilter
from hoid_fsim.pilot.names import SWEEP_TRAIN_NAMES


def prefiltered(fl: Flight, part: str) -> Flight:
    """The flight with ``e`` and ``u`` filtered alike by the IV's prefilter or one of its parts."""
    a1, a2, p = prefilter(fl.dt)
    b, a = {
        "both": ((1.0 + a1 + a2) * np.array([1.0, -p]), np.array([1.0, a1, a2])),
        "remnant": (np.array([1.0, -p]), np.array([1.0])),
        "nms": (np.array([1.0 + a1 + a2]), np.array([1.0, a1, a2])),
    }[part]
    return replace(fl, e=lfilter(b, a, fl.e, axis=1), u=lfilter(b, a, fl.u, axis=1), estimates={})


def job(args):
    kind, variant, seed, hs, extra, part = args
    fl = fly(kind, variant, seed)
    if part:
        fl = prefiltered(fl, part)
    return kind, variant, seed, {h: score(fl, detector_events("LOOP-W", fl, {**extra, "h": h})) for h in hs}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="11,12")
    ap.add_argument("--h", default="5,6,6.5,7,7.5,8,9,10")
    ap.add_argument("--per-hour", type=float, default=1.0)
    ap.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="another LOOP-W setting"
    )
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--prefilter", choices=("both", "remnant", "nms"), help="a study: filter e and u first")
    a = ap.parse_args()
    seeds = [int(x) for x in a.seeds.split(",")]
    if set(seeds) & {301, 302, 303}:
        raise SystemExit("--seeds: the benchmark's seeds 301-303 are for reporting, not tuning")
    hs = [float(x) for x in a.h.split(",")]
    extra = {k: float(v) for k, v in (x.split("=", 1) for x in a.set)}
    t0 = time.perf_counter()
    work = [
        (k, v, s, hs, extra, a.prefilter)
        for v in SWEEP_TRAIN_NAMES
        for s in seeds
        for k in ("H_c1", "H_c2", "switching")
    ]
    with ProcessPoolExecutor(a.jobs) as ex:
        res = list(ex.map(job, work))
    tot: dict = {}
    for kind, v, _s, by_h in res:
        for h, sc in by_h.items():
            tot.setdefault((v, kind), {}).setdefault(h, FlightScore()).add(sc)
    pf = f" prefiltered ({a.prefilter})" if a.prefilter else ""
    print(f"LOOP-W {extra or ''}{pf} on training points {', '.join(SWEEP_TRAIN_NAMES)}, seeds {a.seeds} "
          f"({time.perf_counter() - t0:.0f} s)")  # fmt: skip
    print(
        f"{'h':>5s}  "
        + "  ".join(f"{v[6:]:>14s}" for v in SWEEP_TRAIN_NAMES)
        + "   (false alarms / h: H_c1, H_c2)"
    )
    chosen = None
    for h in hs:
        worst = 0.0
        cells = []
        for v in SWEEP_TRAIN_NAMES:
            f1 = tot[v, "H_c1"][h].summary()["false_per_hour_H_c1"]
            f2 = tot[v, "H_c2"][h].summary()["false_per_hour_H_c2"]
            worst = max(worst, f1, f2)
            cells.append(f"{f1:5.2f}, {f2:5.2f}")
        print(f"{h:5.2f}  " + "  ".join(f"{c:>14s}" for c in cells))
        if chosen is None and worst <= a.per_hour:
            chosen = h
    print(f"\nthe smallest h with at most {a.per_hour:g} false alarm(s) per hour everywhere: {chosen}")
    print(f"\nswitching flights (what each h costs): {'h':>5s}  within 10 s / fast in 10 s / slow in 20 s / "
          "FA/h")  # fmt: skip
    for h in hs:
        S = FlightScore()
        for v in SWEEP_TRAIN_NAMES:
            S.add(tot[v, "switching"][h])
        m = S.summary()
        print(f"{'':38s} {h:5.2f}  {m['within_10s']:5.1f} / {m['fast_within_10s']:5.1f} / "
              f"{m['slow_within_20s']:5.1f} / {m['false_per_hour_switching']:.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
