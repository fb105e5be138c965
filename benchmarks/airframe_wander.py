"""Study (not a test; prints figures): how large is the simulated pilot's own gain change on the
airframe, against the adaptation an event asks for? It reads the truth, not the data: the gains
the pilot flew (``Ke_true``, ``Kedot_true``: wander, lapses and the crossover regression's
backing off included).

Per flight and gain ``p``, every 0.5 s: ``S_p(t) = ln(mean p over [t - L, t] / mean p over the
R s before)`` (L = 8 s, R = 25 s), the step of the gain that a window test of those lengths
would see if it read the gain without error.

- **Spread without an event**: the standard deviation of ``S_p`` on the control flights, and
  before the event on the event flights.
- **The step of the event**: the median over the pilots of the same log ratio between the last
  L s before event + 15 s and the R s before the event (so that the reference holds none of the
  adaptation).
- **An oracle of this form**, per run as ``benchmarks/airframe_detection.py`` scores: the
  largest ``|S|`` in (event, event + 15 s] of each event flight against the threshold that one
  control flight of the seeds' pilots exceeds in the same window (1 in 24 with three seeds). A
  detector reads the data, not the gains, so it is unlikely to do better with the same
  control-flight rate; where this oracle misses, the pilot's own variation hides the
  adaptation from a window test of these lengths.

    python benchmarks/airframe_wander.py [--seeds 41,42,43] [--jobs 2]
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

#: (event scenario, its control flight)
PAIRS = (("c172-elevator-loss", "c172-steady"), ("c172-rss-sas-off", "c172-rss-steady"))
L_S, R_S, STEP_S, WINDOW_S = 8.0, 25.0, 0.5, 15.0
GAINS = ("Ke_true", "Kedot_true")


def steps(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(end, S)``: the log ratio of the mean of ``x`` over the last ``L_S`` s to its mean over
    the ``R_S`` s before, every ``STEP_S`` s; ``end`` is each window's end, in samples."""
    nL, nR, s = (int(round(v / dt)) for v in (L_S, R_S, STEP_S))
    c = np.r_[0.0, np.cumsum(x)]
    ends = np.arange(nL + nR, x.size + 1, s)
    mL = (c[ends] - c[ends - nL]) / nL
    mR = (c[ends - nL] - c[ends - nL - nR]) / nR
    return ends, np.log(mL / mR)


def job(args) -> dict:
    scenario, seed = args
    from hoid_fsim.pilot.population import population
    from hoid_fsim.sim.loop import RunSpec, simulate
    from hoid_fsim.task.scenario import load_scenario

    sc = load_scenario(scenario)
    lr = simulate([RunSpec(sc, s, seed=seed, rep=0) for s in population(seed)], engine="airframe")
    assert sc.M_abs is not None  # the event (the control flights have one too: their window)
    iM, iW, nL, nR = (int(round(v / sc.dt)) for v in (sc.M_abs, WINDOW_S, L_S, R_S))
    out: dict = {"scenario": scenario, "seed": seed}
    for p in GAINS:
        x = lr[p]
        with np.errstate(divide="ignore", invalid="ignore"):  # a gain of 0 (no lead): no ratio
            rows = [steps(xk, sc.dt) for xk in x]
            at15 = np.log(x[:, iM + iW - nL : iM + iW].mean(axis=1) / x[:, iM - nR : iM].mean(axis=1))
        i_end = rows[0][0]
        S = np.stack([r[1] for r in rows])
        out[p] = {
            "before": S[:, i_end <= iM].ravel(),  # no event in the windows
            "all": S.ravel(),
            "peak": np.abs(S[:, (i_end > iM) & (i_end <= iM + iW)]).max(axis=1),
            "at15": at15,
        }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="41,42,43")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    seeds = [int(x) for x in a.seeds.split(",")]
    t0 = time.perf_counter()
    work = [(sc, s) for pair in PAIRS for sc in pair for s in seeds]
    with ProcessPoolExecutor(a.jobs) as ex:
        res = list(ex.map(job, work))
    by = {sc: [r for r in res if r["scenario"] == sc] for pair in PAIRS for sc in pair}
    print(
        f"The pilots' own gain steps on the airframe, seeds {a.seeds}, 8 pilots each "
        f"({time.perf_counter() - t0:.0f} s); S = ln(mean over {L_S:g} s / mean over the {R_S:g} s before)"
    )
    print(
        "| event | gain | std of S: control flight / before the event | the event's step at event + 15 s "
        "(median) | oracle: event flights whose largest abs(S) in (event, event + 15 s] exceeds "
        "what 1 control flight reaches |"
    )
    print("|---|---|---|---|---|")
    for ev, ctl in PAIRS:
        for p in GAINS:
            if not all(np.all(np.isfinite(r[p]["all"])) for r in by[ctl] + by[ev]):
                print(f"| `{ev}` | {p.replace('_true', '')} | n/a: a window mean of 0 (no lead) | | |")
                continue
            sd_c = np.std(np.concatenate([r[p]["all"] for r in by[ctl]]))
            sd_b = np.std(np.concatenate([r[p]["before"] for r in by[ev]]))
            at15 = np.median(np.concatenate([r[p]["at15"] for r in by[ev]]))
            peak_e = np.concatenate([r[p]["peak"] for r in by[ev]])
            peak_c = np.sort(np.concatenate([r[p]["peak"] for r in by[ctl]]))
            h = peak_c[-2]  # one control flight above
            found = int(np.sum(peak_e > h))
            print(
                f"| `{ev}` | {p.replace('_true', '')} | {sd_c:.2f} / {sd_b:.2f} | {at15:+.2f} | "
                f"{found} / {peak_e.size} (threshold {h:.2f}) |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
