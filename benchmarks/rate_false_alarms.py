"""Benchmark (not a test; prints figures): a detector's false alarms per hour at another sample
rate, on the same pilots flying the same constant flights.

A recording of a person at 60 Hz is read by ``hoid-fsim identify`` at 60 Hz: the detectors' times
are in seconds and their noise models are measured in flight, so their false-alarm rate should
not change with the rate. This flies 10 min of constant H_c1 and of constant H_c2 for the 8 pilots
of each population at 100 Hz and at ``--rate`` Hz (the same seeds: the same pilots and the same
random streams, sampled anew) and counts each re-arming detector's alarms.

    python benchmarks/rate_false_alarms.py [--populations paper,sweep-ind-20-T10] [--seeds 302]
                                           [--rate 60] [--detect LOOP-W,LOOP]
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

from hoid_fsim.experiment.flights import FlightScore, detector_events, fly_many, score


def job(args):
    variant, seed, dt, names = args
    out = {n: FlightScore() for n in names}
    for fl in fly_many(("H_c1", "H_c2"), variant, seed, dt):
        for n in names:
            out[n].add(score(fl, detector_events(n, fl)))
    return variant, dt, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--populations", default="paper,sweep-ind-10-T5,sweep-ind-20-T10,sweep-tog-20-T10")
    ap.add_argument("--seeds", default="302")
    ap.add_argument("--rate", type=float, default=60.0)
    ap.add_argument("--detect", default="LOOP-W,LOOP")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    names = a.detect.split(",")
    pops = a.populations.split(",")
    seeds = [int(s) for s in a.seeds.split(",")]
    t0 = time.perf_counter()
    work = [(v, s, dt, names) for v in pops for s in seeds for dt in (None, 1.0 / a.rate)]
    with ProcessPoolExecutor(a.jobs) as ex:
        res = list(ex.map(job, work))
    print(f"seeds {a.seeds}: false alarms per hour of constant flight, 100 Hz / {a.rate:g} Hz "
          f"({time.perf_counter() - t0:.0f} s)")  # fmt: skip
    print(f"{'population':22s} " + "  ".join(f"{n + ': H_c1, H_c2':>30s}" for n in names))
    for v in pops:
        cells = []
        for n in names:
            by = {}
            for vv, dt, out in res:
                if vv == v:
                    by.setdefault(dt, FlightScore()).add(out[n])
            f = {
                dt: (S.summary()["false_per_hour_H_c1"], S.summary()["false_per_hour_H_c2"])
                for dt, S in by.items()
            }
            hi, lo = f[None], f[1.0 / a.rate]
            cells.append(f"{hi[0]:.2f} / {lo[0]:.2f}, {hi[1]:.2f} / {lo[1]:.2f}")
        print(f"{v:22s} " + "  ".join(f"{c:>30s}" for c in cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
