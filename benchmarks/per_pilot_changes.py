"""Benchmark (not a test; prints figures): which pilots' changes a detector finds, pilot by pilot.

A seed is one draw of 8 pilots, shared by every population of it, so a whole-flight figure
moves with the draw. This flies the switching flight (six H_c1 <-> H_c2 changes, fast and
slow) of each population and seed and prints, per pilot, how many of its changes the detector
alarmed within 10 s (the rule of :mod:`hoid_fsim.experiment.flights`). Read it beside
``hoid-fsim bound tv12f-t5 --seed S --population P``, which gives each pilot's information limit
(of one fast H_c1 -> H_c2 change; the flight's slow changes and its changes back carry other
amounts).

    python benchmarks/per_pilot_changes.py [--seeds 301,302,303] [--populations sweep-none,paper]
                                           [--detect LOOP-W]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

from hoid_fsim.experiment.flights import detector_events, fly, score


def job(args):
    seed, variant, name = args
    fl = fly("switching", variant, seed)
    events = detector_events(name, fl)
    ids = [s.id for s in fl.subjects]
    return seed, variant, ids, [score(fl, [ev]).hit[10] for ev in events], fl.changes.size


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="301,302,303")
    ap.add_argument("--populations", default="sweep-none,paper")
    ap.add_argument("--detect", default="LOOP-W")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    work = [(int(s), v, a.detect) for s in a.seeds.split(",") for v in a.populations.split(",")]
    with ProcessPoolExecutor(a.jobs) as ex:
        res = list(ex.map(job, work))
    print(
        f"{a.detect}: changes alarmed within 10 s, per pilot (subject: found / changes), of each "
        "switching flight"
    )
    for seed, variant, ids, hits, n in res:
        print(
            f"seed {seed:<5d} {variant:22s} "
            + "  ".join(f"{i}: {h}/{n}" for i, h in zip(ids, hits))
            + f"   all {sum(hits)}/{n * len(hits)}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
