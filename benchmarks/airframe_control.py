"""Benchmark (not a test; prints figures): does the simulated pilot stay in control of the real
airframe? For every flight, the RMS of the display error e over every 10 s window (1 s apart,
after the run-in) as a ratio to that flight's median window: a pilot who keeps control stays
near 1, one flying a growing oscillation reaches 5x and more (issue #33 asks <= 3x). A flight
that oscillates from start to end has a high median, which that ratio cannot see; so each flight
also gets the median of its 10 s windows' mean square of e above 3 rad/s (the pilot's crossover
regression's high-pass) as a multiple of the forcing function's own there: a loop in control
barely follows the target above crossover, so it stays near 1.

    python benchmarks/airframe_control.py [--seeds 41,42,43] [--scenarios a,b] [--jobs 2] [--per-flight]
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

SCENARIOS = ("c172-steady", "c172-elevator-loss", "c172-aft-cg", "c172-sas-off", "c172-rss-sas-off")
WINDOW_S, STEP_S = 10.0, 1.0


def window_ratio(e: np.ndarray, dt: float, start: int) -> tuple[float, float]:
    """(max, median) over 10 s windows 1 s apart of RMS(e) from sample ``start`` on."""
    w, s = int(round(WINDOW_S / dt)), int(round(STEP_S / dt))
    c = np.r_[0.0, np.cumsum(e[start:] ** 2)]
    ends = np.arange(w, c.size, s)
    rms = np.sqrt((c[ends] - c[ends - w]) / w)
    return float(rms.max()), float(np.median(rms))


def hf_level(e: np.ndarray, dt: float, start: int, level: float) -> float:
    """The median over 10 s windows 1 s apart of the mean square of ``e`` above 3 rad/s, from
    sample ``start`` on, as a multiple of ``level``."""
    from hoid_fsim.pilot.model import Regression, highpass

    h2 = highpass(e[start:] - e[start], dt, Regression.w_high) ** 2  # from the first error, as the pilot
    w, s = int(round(WINDOW_S / dt)), int(round(STEP_S / dt))
    c = np.r_[0.0, np.cumsum(h2)]
    ends = np.arange(w, c.size, s)
    return float(np.median((c[ends] - c[ends - w]) / w) / level)


def job(args):
    scenario, seed = args
    from hoid_fsim.pilot.model import Regression, highpass_level
    from hoid_fsim.pilot.population import population
    from hoid_fsim.sim.loop import RunSpec, simulate
    from hoid_fsim.task.scenario import load_scenario

    sc = load_scenario(scenario)
    lr = simulate([RunSpec(sc, s, seed=seed, rep=0) for s in population(seed)], engine="airframe")
    t = np.arange(sc.i_window, sc.i_window + sc.n_window) * sc.dt
    level = highpass_level(sc.forcing_at(t), sc.dt, Regression.w_high)
    out = []
    for k in range(lr.n):
        mx, med = window_ratio(lr["e"][k], sc.dt, sc.i_window)
        g = lr.extra.get("regression_lowest")
        hf = hf_level(lr["e"][k], sc.dt, sc.i_window, level)
        out.append((mx / med, med, mx, float(g[k]) if g is not None else 1.0, hf))
    return scenario, seed, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="41,42,43")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--per-flight", action="store_true", help="also print every flight's figures")
    a = ap.parse_args()
    work = [(s, int(x)) for s in a.scenarios.split(",") for x in a.seeds.split(",")]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.jobs) as ex:
        res = list(ex.map(job, work))
    n = sum(len(r[2]) for r in res)
    print(f"{n} flights in {time.perf_counter() - t0:.0f} s; seeds {a.seeds}, subjects 1-8")
    print(f"{'scenario':24s} {'max / median RMS(e), 10 s':>26s} {'flights > 3x':>13s} {'> 5x':>6s} "
          f"{'median RMS(e)':>14s} {'lowest gain factor':>19s} {'e above 3 rad/s / forcing, max':>31s} "
          f"{'> 3':>4s}   (the flights of the two maxima)")  # fmt: skip
    for sc in a.scenarios.split(","):
        who = [(r[1], k + 1) for r in res if r[0] == sc for k in range(len(r[2]))]
        rows = np.array([x for r in res if r[0] == sc for x in r[2]])
        rat = rows[:, 0]
        print(
            f"{sc:24s} {np.median(rat):>10.2f} median {rat.max():>7.2f} max "
            f"{int(np.sum(rat > 3)):>9d} / {rat.size:<3d}{int(np.sum(rat > 5)):>5d} "
            f"{np.median(rows[:, 1]):>11.2f} deg {rows[:, 3].min():>19.2f} {rows[:, 4].max():>31.2f} "
            f"{int(np.sum(rows[:, 4] > 3)):>4d}   worst: seed %d subject %d / seed %d subject %d"
            % (*who[int(np.argmax(rat))], *who[int(np.argmax(rows[:, 4]))])
        )
    if a.per_flight:
        print(f"\n{'scenario':24s} {'seed':>5s} {'subject':>8s} {'max / median':>13s} {'lowest gain':>12s} "
              f"{'e above 3 rad/s / forcing':>26s}")  # fmt: skip
        for sc, seed, out in res:
            for k, (rat, _med, _mx, g, hf) in enumerate(out):
                print(f"{sc:24s} {seed:>5d} {k + 1:>8d} {rat:>13.2f} {g:>12.2f} {hf:>26.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
