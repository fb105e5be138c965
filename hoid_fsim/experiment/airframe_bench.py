"""The airframe table of ``hoid-fsim benchmark --airframe`` (no I/O; the files are written by
:mod:`.benchmark_report`): the re-arming detectors on JSBSim's c172 flown by the ``paper``
pilots of unseen seeds, as the CE's table scores them, with each event's information limit.

- **Per run** (:func:`run_job`): every airframe event scenario and its control flight, 87 s with
  the event at 45 s, 8 pilots per seed. An event is detected when ``event < t_d < event + 15 s``
  (issue #33's rule); an onset at or before the event is an alarm before it. A control flight
  (``c172-steady``, ``c172-rss-steady``) counts its detections in the same window and before it.
- **Whole flights** (:func:`.flights.run_flights` on :data:`.flights.AIRFRAME_FLIGHTS`): the
  cycles of the events whose bound is under 5 s (the relaxed airframe's SAS failure and the
  elevator loss, each in both directions every 90-120 s), and their steady flights, 15 min each.
  A change counts when an event with its onset after M - 5 s alarms within 15 s of it.

The Lai bound of an event is the median over the pilots of :func:`.bound.scenario_bounds`, and a
detector's figure is its median alarm delay (``t_alarm - event``) as a ratio to it.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

#: the per-run scenarios: the events, then the control flights
EVENTS = ("c172-elevator-loss", "c172-aft-cg", "c172-sas-off", "c172-rss-sas-off")
CONTROLS = ("c172-steady", "c172-rss-steady")
WINDOW_S = 15.0  # [s] after the event
#: the detectors scored by default (the re-arming ones)
NAMES = ("LOOP-W", "LOOP", "GLR", "PCUSUM")


def run_job(job: tuple[str, int, tuple[str, ...]]) -> dict:
    """One (scenario, seed, detector names): the 8 pilots' flights, identified and detected, and
    the event's bound per pilot. Picklable (worker processes)."""
    scenario, seed, names = job
    from ..detect.registry import detect_on_traces
    from ..ident.replay import identify_arrays
    from ..pilot.population import population
    from ..sim.loop import RunSpec, simulate
    from ..task.scenario import load_scenario
    from .bound import scenario_bounds

    sc = load_scenario(scenario)
    subs = population(seed)
    bounds = [b.delay for b in scenario_bounds(sc, subs)] if scenario in EVENTS else []
    lr = simulate([RunSpec(sc, s, seed=seed, rep=0) for s in subs], engine="airframe")
    t_d: dict[str, list] = {n: [] for n in names}
    t_alarm: dict[str, list] = {n: [] for n in names}
    with warnings.catch_warnings():  # NaN estimates in the warm-up
        warnings.simplefilter("ignore", RuntimeWarning)
        for k in range(len(subs)):
            e, u = lr["e"][k], lr["u"][k]
            tr = identify_arrays(lr.t, e, u, dt=sc.dt)[0]
            d, a = detect_on_traces(tr, list(names), sc.dt, signals=(e, u))
            for n in names:
                t_d[n].append(np.nan if d[n] is None else d[n])
                t_alarm[n].append(np.nan if a[n] is None else a[n])
    return {
        "scenario": scenario,
        "seed": seed,
        "event": float(sc.M_abs if sc.M_abs is not None else 45.0),  # a control flight's: its M
        "t_d": t_d,
        "t_alarm": t_alarm,
        "bounds": bounds,
        "max_abs_e": float(np.abs(lr["e"]).max()),
    }


def per_run_row(jobs: list[dict], name: str) -> dict:
    """Detector ``name`` over the jobs of one scenario: flights, detected in the window, alarms
    before the event, the median onset lag and alarm delay of the detected, its ratio to the
    median bound."""
    td = np.array([x for j in jobs for x in j["t_d"][name]], float)
    ta = np.array([x for j in jobs for x in j["t_alarm"][name]], float)
    M = jobs[0]["event"]
    hit = (td > M) & (td < M + WINDOW_S)
    b = [x for j in jobs for x in j["bounds"]]
    bound = float(np.median(b)) if b else None
    delay = float(np.median(ta[hit] - M)) if hit.any() else None
    return {
        "flights": int(td.size),
        "in_window": int(hit.sum()),
        "in_window_pct": 100.0 * float(hit.mean()) if td.size else None,
        "before": int(np.sum(td <= M)),
        "lag_median": float(np.median(td[hit] - M)) if hit.any() else None,
        "delay_median": delay,
        "bound": bound,
        "ratio_to_bound": delay / bound if delay is not None and bound else None,
    }


@dataclass
class AirframeResult:
    """Both parts of the airframe table."""

    seeds: tuple[int, ...]
    names: tuple[str, ...]
    per_run: list[dict]  # run_job's
    flights: object  # a .benchmark.FlightsResult of the paper population on AIRFRAME_FLIGHTS
    leaks: dict
    wall_s: float = 0.0

    def table(self) -> dict:
        """``{"per_run": {scenario: {detector: row}}, "flights": {flight: {detector: summary}}}``:
        a flight summary (:class:`.flights.FlightScore`) of a cycle has the changes within 10, 15
        and 30 s, the median delay, the cycle's median bound and the ratio; a steady flight's, its
        false alarms per hour."""
        from .flights import FlightScore

        per_run = {
            sc: {n: per_run_row([j for j in self.per_run if j["scenario"] == sc], n) for n in self.names}
            for sc in dict.fromkeys(j["scenario"] for j in self.per_run)
        }
        jobs = self.flights.jobs  # type: ignore[attr-defined]
        flights: dict = {}
        for kind in dict.fromkeys(j["kinds"][0] for j in jobs):  # one flight per job
            mine = [j for j in jobs if j["kinds"][0] == kind]
            b = [x for j in mine for x in j["bounds"]["fast"]]
            bound = float(np.median(b)) if b else None
            flights[kind] = {}
            for n in self.names:
                S = FlightScore()
                for j in mine:
                    S.add(j["scores"][n])
                s = S.summary()
                d = s["delay_median_fast"]
                s["bound"] = bound
                s["ratio_to_bound"] = d / bound if d is not None and bound else None
                s["false_per_hour"] = s[f"false_per_hour_{kind}"]
                flights[kind][n] = s
        return {"per_run": per_run, "flights": flights}


def n_jobs(seeds) -> int:
    """How many jobs :func:`run_airframe_benchmark` runs on ``seeds`` (for a progress bar)."""
    from .flights import AIRFRAME_FLIGHTS

    return (len(EVENTS) + len(CONTROLS) + len(AIRFRAME_FLIGHTS)) * len(seeds)


def run_airframe_benchmark(
    seeds, names=NAMES, jobs: int = 1, allow_tuned=False, progress=None
) -> AirframeResult:
    """Both parts on ``seeds``; ``progress(done, total)`` after each job (per-run jobs first)."""
    import time
    from concurrent.futures import ProcessPoolExecutor

    from ..detect.names import check_names
    from .benchmark import FlightsResult, check_seeds
    from .flights import AIRFRAME_FLIGHTS, run_flights

    check_names(names)
    leaks = check_seeds(seeds, names, allow_tuned)
    per_run_work = [(sc, int(s), tuple(names)) for sc in (*EVENTS, *CONTROLS) for s in seeds]
    flight_work = [("paper", int(s), tuple(names), (k,)) for k in AIRFRAME_FLIGHTS for s in seeds]
    total = len(per_run_work) + len(flight_work)
    t0 = time.perf_counter()
    runs: list[dict] = []
    flights: list[dict] = []
    work: list[tuple[list, Any, tuple]] = [(runs, run_job, w) for w in per_run_work]
    work += [(flights, run_flights, w) for w in flight_work]
    if jobs <= 1:  # in this process
        for done, (into, fn, w) in enumerate(work, 1):
            into.append(fn(w))
            if progress:
                progress(done, total)
    else:
        with ProcessPoolExecutor(jobs) as ex:
            futs = [(into, ex.submit(fn, w)) for into, fn, w in work]
            for done, (into, f) in enumerate(futs, 1):
                into.append(f.result())
                if progress:
                    progress(done, total)
    wall = time.perf_counter() - t0
    fr = FlightsResult(("paper",), tuple(int(s) for s in seeds), tuple(names), tuple(AIRFRAME_FLIGHTS),
                       flights, leaks, wall)  # fmt: skip
    return AirframeResult(tuple(int(s) for s in seeds), tuple(names), runs, fr, leaks, wall)
