"""Benchmark (not a test; prints figures): the registry's detectors, frozen, on the real airframe
(JSBSim c172r), which nothing was tuned on: the test of generality. Each event scenario is
scored as detected when event < t_d < event + 15 s (before: an alarm before the event), and
``c172-steady`` (the same flight, no change) by its false alarms.

    python benchmarks/airframe_detection.py [--seeds 41,42,43] [--detect PCUSUM,CUSUM,GLR,MA-Kedot]
"""

from __future__ import annotations

import argparse
import time
import warnings
from concurrent.futures import ProcessPoolExecutor

import numpy as np

SCENARIOS = ("c172-elevator-loss", "c172-aft-cg", "c172-sas-off", "c172-steady")


def job(args):
    scenario, seed, names = args
    warnings.simplefilter("ignore", RuntimeWarning)
    from hoid_fsim.detect.registry import detect_on_traces
    from hoid_fsim.ident.replay import identify_arrays
    from hoid_fsim.pilot.population import population
    from hoid_fsim.sim.loop import RunSpec, simulate
    from hoid_fsim.task.scenario import load_scenario

    sc = load_scenario(scenario)
    specs = [RunSpec(sc, s, seed=seed, rep=0) for s in population(seed)]
    lr = simulate(specs, engine="airframe")
    out = []
    for k in range(len(specs)):
        e, u = lr["e"][k], lr["u"][k]
        tr = identify_arrays(lr.t, e, u, nk=28, dt=sc.dt)[0]
        det, _ = detect_on_traces(tr, names, sc.dt, signals=(e, u))
        out.append(det)
    return scenario, seed, sc.M_abs, out, float(np.abs(lr["e"]).max())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="41,42,43")
    ap.add_argument("--detect", default="PCUSUM,CUSUM,GLR,MA-Kedot")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    names = a.detect.split(",")
    work = [(s, int(x), names) for s in SCENARIOS for x in a.seeds.split(",")]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.jobs) as ex:
        res = list(ex.map(job, work))
    print(f"{len(work) * 8} flights in {time.perf_counter() - t0:.0f} s; seeds {a.seeds}, subjects 1-8")
    print(
        f"{'scenario':20s} {'detector':10s} {'in (event, +15 s)':>18s} {'before event':>13s} "
        f"{'any detection':>14s} {'median t_d - event':>19s}"
    )
    for sc in SCENARIOS:
        rows = [r for r in res if r[0] == sc]
        for n in names:
            td = np.array([np.nan if d[n] is None else d[n] for r in rows for d in r[3]])
            M = rows[0][2]
            hit = (td > M) & (td < M + 15.0)
            lag = np.median(td[hit] - M) if hit.any() else float("nan")
            print(
                f"{sc:20s} {n:10s} {int(hit.sum()):>10d} / {td.size:<5d} {int(np.sum(td <= M)):>13d} "
                f"{int(np.isfinite(td).sum()):>14d} {lag:>19.2f}"
            )
    print(f"max |e| {max(r[4] for r in res):.2f} deg")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
