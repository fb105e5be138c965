"""Whole flights, scored as the pilot-support prototype and the ground stations use the alerts
(no I/O): every change alarmed soon and once, and hardly an alarm otherwise.

One job is one (population variant, seed): its 8 pilots fly

- a **switching** flight: 12 min with six H_c1 <-> H_c2 changes, fast (G = 100 1/s) or slow
  (G = 0.5 1/s), each speed in both directions, 90-120 s apart (drawn from the seed), the first
  60 s in;
- 10 min of constant **H_c1** and of constant **H_c2**;
- 5 min of **c172-steady** (the airframe's control flight, on JSBSim);

and each re-arming detector runs over each flight (the batch forms of the monitor's
detectors). Scoring (:func:`score`): an event detects the last change ``M`` before its onset
``t_d`` (``t_d > M - 5 s``) when it alarms within 30 s of ``M`` and is that change's first; its
delay is ``t_alarm - M``. Every other event is a false alarm. A job returns counts and delays only.

An **oracle** runs beside the detectors: a CUSUM of the log-likelihood ratio of the pilot's two
exact nominal models (:func:`oracle_llr`), flipped at each alarm. It knows everything but the
pilot's wander and lapses, so what it misses is what those cost; against Lai's bound
(:mod:`.bound`) it shows whether the bound is reached when nothing is unknown.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..pilot.population import Subject, population

SWITCH_S = 720.0  # [s] the switching flight
CONST_S = 600.0  # [s] each constant flight of the CE
AIRFRAME_S = 300.0  # [s] the airframe's control flight (JSBSim costs 8x the native CE's time)
AIRFRAME_CYCLE_S = 900.0  # [s] the airframe table's flights (:mod:`.airframe_bench`)
FIRST_S, GAP_S, N_CHANGES = 60.0, (90.0, 120.0), 6
FAST_G, SLOW_G = 100.0, 0.5
#: fast or slow, change by change: each speed in both directions (to H_c2 on even changes)
SPEEDS = (True, False, False, True, True, False)
EARLY = 5.0  # [s] an onset this soon before a change still belongs to it
WITHIN = (10.0, 15.0, 20.0, 30.0)  # [s] the delays the headline counts (15 s: the airframe's rule)
FLIGHTS = ("switching", "H_c1", "H_c2", "c172-steady")
#: the flights the oracle runs on: those of the CE, whose pilot states have exact models
CE_FLIGHTS = FLIGHTS[:3]
#: the airframe table's flights: the cycles of the events whose bound is under 5 s (each a
#: scenario's one-hour cycle, cut to AIRFRAME_CYCLE_S), and their control flights
AIRFRAME_FLIGHTS = {
    "c172-rss-cycle": "c172-rss-cycle-1h",
    "c172-elevator-cycle": "c172-elevator-cycle-1h",
    "c172-rss-steady": "c172-rss-steady",
    "c172-steady-long": "c172-steady",
}
KINDS = (*FLIGHTS, *AIRFRAME_FLIGHTS)
#: the re-arming detectors a whole flight is scored for (PCUSUM made to re-arm 10 s after an alarm)
WHOLE_FLIGHT = ("LOOP-W", "LOOP", "GLR", "PCUSUM")
ORACLE = "oracle"


def switching_scenario(seed: int, run_in: float = 5.0):
    """The switching flight of ``seed``: H_c1 first, then six changes, fast and slow in turn."""
    from ..task.scenario import parse_scenario

    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5317]))
    t = [FIRST_S]
    for _ in range(N_CHANGES - 1):
        t.append(t[-1] + float(rng.uniform(*GAP_S)))
    trans = [
        {
            "M": round(m, 2),
            "Kc": 30.0 if k % 2 == 0 else 90.0,
            "wc": 0.2 if k % 2 == 0 else 6.0,
            "G": FAST_G if fast else SLOW_G,
        }
        for k, (m, fast) in enumerate(zip(t, SPEEDS))
    ]
    return parse_scenario(
        {
            "name": f"SWITCH-12MIN-{seed}",
            "condition": "SWITCH",
            "description": "12 min, six H_c1 <-> H_c2 changes, fast and slow in turn, 90-120 s apart",
            "run": {"dt": 0.01, "run_in": run_in, "T_m": 81.92, "duration": SWITCH_S},
            "forcing": {"shift": 10.5},
            "ce": {"Kc1": 90.0, "wc1": 6.0, "transition": trans},
        },
        file=f"<switching flight of seed {seed}>",
    )


def flight_scenario(kind: str, seed: int, dt: float | None = None):
    """The scenario of one flight kind; ``dt``: another sample time (the same flight sampled at
    ``1 / dt``, e.g. a 60 Hz recording)."""
    from ..task.scenario import load_scenario, with_duration

    if kind == "switching":
        sc = switching_scenario(seed)
    elif kind in AIRFRAME_FLIGHTS:
        sc = with_duration(load_scenario(AIRFRAME_FLIGHTS[kind]), AIRFRAME_CYCLE_S)
    else:
        name = {"H_c1": "ti1", "H_c2": "ti2", "c172-steady": "c172-steady"}[kind]
        sc = load_scenario(name)
        sc = dataclasses.replace(sc, duration=CONST_S) if sc.ce is not None else with_duration(sc, AIRFRAME_S)
    return sc if dt is None else dataclasses.replace(sc, dt=dt)


@dataclass
class Flight:
    """One flight of a batch of pilots: the loop's ``e``, ``u`` (n, N), the change times [s from
    the run start] and whether each is fast."""

    kind: str
    e: np.ndarray
    u: np.ndarray
    dt: float
    changes: np.ndarray
    fast: np.ndarray
    subjects: list[Subject]
    Kn: np.ndarray  # (n, N) or (n,): the remnant gain the simulator solved
    estimates: dict = field(default_factory=dict)  # lam -> the RLS's traces, once per flight

    @property
    def hours(self) -> float:
        return self.e.shape[0] * self.e.shape[1] * self.dt / 3600.0


def fly(kind: str, variant: str, seed: int, dt: float | None = None) -> Flight:
    """Simulate one flight of the 8 pilots of ``variant`` and ``seed`` (the CE on the exact native
    engine, the airframe on JSBSim), at the scenario's sample time or ``dt``."""
    return fly_many((kind,), variant, seed, dt)[0]


def fly_many(kinds, variant: str, seed: int, dt: float | None = None) -> list[Flight]:
    """:func:`fly` for several kinds; CE flights of one length share one batch of the loop (the
    constant H_c1 and H_c2 flights), which costs little more than one."""
    from ..sim.loop import RunSpec, simulate
    from ..task.expect import change_times

    subs = population(seed, variant=variant)
    scs = {k: flight_scenario(k, seed, dt) for k in kinds}
    groups: dict = {}
    for k, sc in scs.items():  # a batch needs one engine and one length
        groups.setdefault((sc.ce is None, sc.n_samples), []).append(k)
    out = {}
    for (airframe, _), ks in groups.items():
        specs = [RunSpec(scs[k], s, seed=seed) for k in ks for s in subs]
        lr = simulate(specs, engine="airframe" if airframe else "native")
        for j, k in enumerate(ks):
            rows = slice(j * len(subs), (j + 1) * len(subs))
            sc = scs[k]
            if sc.ce is not None:
                ch = np.array(sc.transitions_abs, float)
                fast = np.array([tr.G >= 10.0 for tr in sc.ce.transitions])
            else:  # an airframe event changes the vehicle at once
                ch = np.array(change_times(sc), float)
                fast = np.ones(ch.size, bool)
            out[k] = Flight(k, lr["e"][rows], lr["u"][rows], sc.dt, ch, fast, subs, lr.truth.Kn[rows])
    return [out[k] for k in kinds]


def detector_events(name: str, fl: Flight, settings: dict | None = None) -> list[list[tuple[float, float]]]:
    """``(t_d, t_alarm)`` of every event of detector ``name`` per pilot of the flight, the batch
    form of the monitor's detector (PCUSUM re-arms 10 s after each alarm); ``settings``:
    changes to its registered configuration (as ``--set``)."""
    from ..detect.registry import CONFIGURED, EXTRA, GLR_DEFAULT, PCUSUM_DEFAULT

    if name == ORACLE:
        return oracle_events(fl)
    own = settings or {}
    if name in EXTRA:  # one registered by a user: its per-sample form over every pilot's flight
        return [[(ev.t_d, ev.t_alarm) for ev in d.events] for d in per_sample_flight(name, fl)]
    if CONFIGURED.get(name, (None,))[0] is not None and CONFIGURED[name][0].__name__ == "LoopDetector":
        from ..detect.loop import loop_run

        loop_cfg = CONFIGURED[name][1].with_(**own)
        evs = [loop_run(e, u, loop_cfg, fl.dt).events for e, u in zip(fl.e, fl.u)]
    else:
        from ..ident.replay import identify_arrays

        cfg: Any = (
            GLR_DEFAULT.with_(**own) if name == "GLR" else PCUSUM_DEFAULT.with_(**{"rearm": 10.0, **own})
        )
        t = np.arange(fl.e.shape[1]) * fl.dt
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            if cfg.lam not in fl.estimates:  # GLR and PCUSUM read the same slower RLS
                trs = [identify_arrays(t, e, u, lam=cfg.lam, dt=fl.dt)[0] for e, u in zip(fl.e, fl.u)]
                fl.estimates[cfg.lam] = {p: np.stack([tr[p] for tr in trs]) for p in trs[0] if p != "t"}
            traces = {p: fl.estimates[cfg.lam][p] for p in cfg.params}
            if name == "GLR":
                from ..detect.glr import glr_run

                evs = glr_run(traces, cfg, fl.dt).events
            elif name == "PCUSUM":
                from ..detect.projcusum import projcusum_run

                evs = projcusum_run(traces, cfg, fl.dt).events
            else:
                raise ValueError(
                    f"{name}: not a re-arming detector (whole flights score {', '.join(WHOLE_FLIGHT)})"
                )
    return [[(ev.t_d, ev.t_alarm) for ev in pilot] for pilot in evs]


def per_sample_flight(name: str, fl: Flight) -> list:
    """Detector ``name`` run sample by sample over each pilot's flight (reading the paper's RLS
    estimates Ke, Kedot, wnm, zeta_nm, or the loop's e, u); the detectors, run."""
    from ..detect.registry import run_on_traces
    from ..ident.replay import identify_arrays
    from ..params import LAMBDA

    t = np.arange(fl.e.shape[1]) * fl.dt
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        if LAMBDA not in fl.estimates:
            trs = [identify_arrays(t, e, u, lam=LAMBDA, dt=fl.dt)[0] for e, u in zip(fl.e, fl.u)]
            fl.estimates[LAMBDA] = {p: np.stack([tr[p] for tr in trs]) for p in trs[0] if p != "t"}
        est = fl.estimates[LAMBDA]
        for k, (e, u) in enumerate(zip(fl.e, fl.u)):
            tr = {p: est[p][k] for p in ("Ke", "Kedot", "wnm", "zeta_nm")}
            out.extend(run_on_traces(tr, [name], fl.dt, signals=(e, u)))
    return out


# ---------------------------------------------------------------- the oracle
def oracle_llr(fl: Flight, Kn: list[tuple[float, float]] | None = None) -> np.ndarray:
    """Per pilot, the log-likelihood ratio per sample (n, N) of its exact nominal H_c2-state model
    against its H_c1-state model, from the conditional innovations of the recorded stick given
    the recorded error (:mod:`.bound`): ``ln p2(u_t | past, e) - ln p1(u_t | past, e)``. ``Kn``:
    each pilot's two remnant gains (default the flight's own, as the simulator solved them)."""
    from .bound import conditional_loglik, model_answers, pilot_model

    n = len(fl.subjects)
    kn = Kn if Kn is not None else [_state_gains(fl, k) for k in range(n)]
    ll = []
    for j, state in enumerate((1, 2)):
        models = [pilot_model(s, s.state(state), kn[k][j]) for k, s in enumerate(fl.subjects)]
        ans = model_answers(models, fl.e, fl.dt)
        ll.append(np.stack([conditional_loglik(m, fl.u[k], ans[k], fl.dt) for k, m in enumerate(models)]))
    return ll[1] - ll[0]


def _state_gains(fl: Flight, k: int) -> tuple[float, float]:
    """The remnant gain the simulator solved for pilot ``k`` in each CE state (a constant flight
    has one; the other state's is the closed form)."""
    from ..task.forcing import Forcing
    from .bound import state_gain

    sub = fl.subjects[k]
    Kn = np.atleast_1d(fl.Kn[k])
    closed = [state_gain(sub, ce, Forcing(), fl.dt) for ce in ((90.0, 6.0), (30.0, 0.2))]
    if fl.kind == "switching" and Kn.size > 1:
        return float(Kn[int(round(FIRST_S / 2 / fl.dt))]), float(Kn[int(round((FIRST_S + 30.0) / fl.dt))])
    if fl.kind == "H_c1":
        return float(Kn[0]), closed[1]
    if fl.kind == "H_c2":
        return closed[0], float(Kn[0])
    return closed[0], closed[1]


def oracle_events(fl: Flight, h: float | None = None) -> list[list[tuple[float, float]]]:
    """The oracle CUSUM's events per pilot: testing the other state's model against the current
    one's, flipped at each alarm (so it follows a switching flight); ``h`` default ``ln(gamma)``
    for one false alarm per hour. The onset ``t_d`` is where the statistic last left 0."""
    from ..detect.limit import HOUR

    if fl.kind not in CE_FLIGHTS:  # no model of the airframe's pilot states
        return [[] for _ in fl.subjects]
    h = float(np.log(HOUR / fl.dt)) if h is None else h
    start = 2 if fl.kind == "H_c2" else 1
    return [_flip_cusum(llr, h, start, fl.dt) for llr in oracle_llr(fl)]


def _flip_cusum(llr: np.ndarray, h: float, start: int, dt: float) -> list[tuple[float, float]]:
    ev = []
    s, since, state = 0.0, 0, start
    sign = 1.0 if state == 1 else -1.0
    for i, x in enumerate(llr):
        s += sign * x
        if s <= 0.0:
            s, since = 0.0, i + 1
        elif s > h:
            ev.append((since * dt, i * dt))
            s, since = 0.0, i + 1
            sign = -sign
    return ev


# ---------------------------------------------------------------- scoring
@dataclass
class FlightScore:
    """Counts and delays of one detector over flights (adds up over jobs)."""

    changes: int = 0
    fast: int = 0
    hit: dict = field(default_factory=lambda: {w: 0 for w in WITHIN})
    fast_hit10: int = 0
    slow_hit20: int = 0
    delay_fast: list = field(default_factory=list)  # [s] t_alarm - M of detected fast changes
    delay_slow: list = field(default_factory=list)
    false: dict = field(default_factory=lambda: {k: 0 for k in KINDS})
    hours: dict = field(default_factory=lambda: {k: 0.0 for k in KINDS})

    def add(self, o: FlightScore) -> FlightScore:
        self.changes += o.changes
        self.fast += o.fast
        self.fast_hit10 += o.fast_hit10
        self.slow_hit20 += o.slow_hit20
        for w in WITHIN:
            self.hit[w] += o.hit[w]
        self.delay_fast += o.delay_fast
        self.delay_slow += o.delay_slow
        for k in KINDS:
            self.false[k] += o.false[k]
            self.hours[k] += o.hours[k]
        return self

    def summary(self) -> dict:
        pct = lambda a, b: 100.0 * a / b if b else None  # noqa: E731
        med = lambda x: float(np.median(x)) if len(x) else None  # noqa: E731
        slow = self.changes - self.fast
        return {
            "changes": self.changes,
            **{f"within_{w:g}s": pct(self.hit[w], self.changes) for w in WITHIN},
            "fast_within_10s": pct(self.fast_hit10, self.fast),
            "slow_within_20s": pct(self.slow_hit20, slow),
            "delay_median_fast": med(self.delay_fast),
            "delay_median_slow": med(self.delay_slow),
            "delay_median": med(self.delay_fast + self.delay_slow),
            **{
                f"false_per_hour_{k}": (self.false[k] / self.hours[k] if self.hours[k] else None)
                for k in KINDS
            },
            "hours": {k: h for k, h in self.hours.items() if h or k in FLIGHTS},
        }


def score(fl: Flight, events: list[list[tuple[float, float]]]) -> FlightScore:
    """Score ``events`` (per pilot) of flight ``fl`` by the rule of the module docstring."""
    S = FlightScore()
    S.hours[fl.kind] = fl.hours
    c = fl.changes
    for pilot in events:
        hit: set[int] = set()
        for t_d, t_alarm in sorted(pilot, key=lambda x: x[1]):
            j = int(np.searchsorted(c, t_d + EARLY, side="right")) - 1  # the last change with M - 5 < t_d
            delay = t_alarm - c[j] if j >= 0 else np.inf
            if j >= 0 and j not in hit and delay <= max(WITHIN):
                hit.add(j)
                for w in WITHIN:
                    S.hit[w] += delay <= w
                if fl.fast[j]:
                    S.delay_fast.append(delay)
                    S.fast_hit10 += delay <= 10.0
                else:
                    S.delay_slow.append(delay)
                    S.slow_hit20 += delay <= 20.0
            else:
                S.false[fl.kind] += 1
        S.changes += c.size
        S.fast += int(fl.fast.sum())
    return S


def run_flights(job: tuple[str, int, tuple[str, ...], tuple[str, ...]]) -> dict:
    """One (variant, seed, detectors, flights): fly, detect, score, and the Lai bound of the
    switching flight's changes for the same pilots. Picklable (worker processes)."""
    from .bound import scenario_bounds

    variant, seed, names, kinds = job
    scores: dict[str, FlightScore] = {n: FlightScore() for n in names}
    loop_health = {}
    for fl in fly_many(kinds, variant, seed):
        kind = fl.kind
        loop_health[kind] = _worst_rms_ratio(fl)
        for n in names:
            if n == ORACLE and kind not in CE_FLIGHTS:
                continue
            scores[n].add(score(fl, detector_events(n, fl)))
    bounds: dict[str, list] = {"fast": [], "slow": [], "fast_equal": [], "slow_equal": []}
    for kind in kinds:
        if kind == "switching" or airframe_cycle(kind):
            for b in scenario_bounds(flight_scenario(kind, seed), population(seed, variant=variant)):
                speed = "fast" if kind != "switching" or SPEEDS[b.change] else "slow"
                bounds[speed].append(b.delay)
                bounds[speed + "_equal"].append(b.delay_equal)
    return {
        "variant": variant,
        "seed": seed,
        "kinds": kinds,
        "scores": scores,
        "loop_health": loop_health,
        "bounds": bounds,
    }


def airframe_cycle(kind: str) -> bool:
    """Whether flight ``kind`` is one of the airframe table's cycles (its events have bounds)."""
    return kind in AIRFRAME_FLIGHTS and AIRFRAME_FLIGHTS[kind].endswith("-cycle-1h")


def _worst_rms_ratio(fl: Flight, window: float = 10.0) -> float:
    """The largest RMS(e) of a ``window`` s stretch over the flight's median one, over the pilots
    (a pilot who loses control flies an oscillation many times the median)."""
    n = int(round(window / fl.dt))
    m = fl.e.shape[1] // n
    rms = np.sqrt(np.mean(fl.e[:, : m * n].reshape(fl.e.shape[0], m, n) ** 2, axis=2))
    return float(np.max(rms.max(axis=1) / np.median(rms, axis=1)))
