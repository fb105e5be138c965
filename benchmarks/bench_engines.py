"""Benchmark of the CE engines (prints figures; not a test).

    python benchmarks/bench_engines.py

Simulated seconds per wall second of one closed-loop run (pilot + engine, no remnant
calibration pass) on the native exact-ZOH engine and on JSBSim's hoid_ce model, and the
JSBSim run's cost as a ratio to the native one, measured in the same run. Also the engine step
alone (no pilot), and the real airframe (c172r) closed loop.
"""

from __future__ import annotations

import time

import numpy as np

from hoid_fsim.pilot.model import SimulatedPilot
from hoid_fsim.pilot.population import population
from hoid_fsim.plant import make_engine
from hoid_fsim.sim.loop import RunSpec, loop, pilot_truth, task_signals
from hoid_fsim.task.scenario import load_scenario


def main():
    sc = load_scenario("tv12f-t5")
    spec = RunSpec(sc, population(0)[0], seed=0, remnant=0.0)
    t = sc.t
    f, Kc, wc = task_signals([spec], t)
    truth, _ = pilot_truth([spec], t)
    res = {}
    for name in ("native", "jsbsim"):
        best = np.inf
        for _ in range(3):
            eng = make_engine(name, 1, sc.dt)
            t0 = time.perf_counter()
            loop(eng, SimulatedPilot(truth), f, Kc, wc)
            best = min(best, time.perf_counter() - t0)
            eng.close()
        step = np.inf
        for _ in range(3):
            eng = make_engine(name, 1, sc.dt)
            u = np.zeros(1)
            t0 = time.perf_counter()
            for i in range(t.size):
                eng.step(u, Kc[:, i], wc[:, i])
            step = min(step, time.perf_counter() - t0)
            eng.close()
        res[name] = (best, step)
        print(
            f"{name:7s} closed loop: {sc.duration / best:8.1f} simulated s per wall s "
            f"({best * 1e6 / t.size:6.1f} us per sample);  engine step alone "
            f"{step * 1e6 / t.size:6.1f} us"
        )
    print(
        f"JSBSim / native cost ratio: closed loop {res['jsbsim'][0] / res['native'][0]:.2f}x, "
        f"engine step {res['jsbsim'][1] / res['native'][1]:.2f}x"
    )
    af = load_scenario("c172-elevator-loss")
    aspec = RunSpec(af, population(0)[0], seed=0, remnant=0.0)
    fa, Ka, wa = task_signals([aspec], af.t)
    ta, _ = pilot_truth([aspec], af.t)
    best = np.inf
    for _ in range(3):
        eng = make_engine("airframe", 1, af.dt, af)
        t0 = time.perf_counter()
        loop(eng, SimulatedPilot(ta), fa, Ka, wa)
        best = min(best, time.perf_counter() - t0)
        eng.close()
    print(
        f"airframe (c172r, trimmed, with events) closed loop: {af.duration / best:8.1f} simulated "
        f"s per wall s ({best * 1e6 / af.t.size:6.1f} us per sample), "
        f"{best / res['jsbsim'][0]:.2f}x the JSBSim CE run"
    )


if __name__ == "__main__":
    main()
