"""The closed tracking loop, for a batch of runs at once (no I/O): the one loop of the project.

Per sample ``i`` (every array has one entry per run)::

    e[i]  = f_t[i] - y[i]           display error [deg]
    u[i]  = pilot.act(i, e[i])      stick [-]: a :class:`~hoid_fsim.contracts.PilotPort`
    monitor(i, e[i], u[i], y[i])    optional consumer (online monitor, bus publisher)
    y[i+1] = engine.step(u[i], Kc[i], wc[i])

``hoid-fsim run`` and the experiment call :func:`simulate` with the simulated pilot; the bus
sim node calls :func:`loop` with a pilot port that asks the bus for each stick answer.
:func:`prepare` turns run specifications into task signals and pilot truth, with the remnant gain
solved by one calibration pass of the loop (:mod:`hoid_fsim.pilot.remnant`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from ..pilot.model import PilotTruth, Regression, SimulatedPilot, highpass_level
from ..pilot.population import Subject, TruthStream, behaviour_state_of, run_rng, stack_truth
from ..pilot.remnant import phase_samples, phase_slices, solve_remnant_gain, two_phase_gains
from ..plant.native import NativeCE
from ..task.airframe import pilot_schedule
from ..task.scenario import Scenario

# called at every sample with (i, e, u, y): its index and the n runs' values (the in-process monitor)
SampleHook = Callable[[int, np.ndarray, np.ndarray, np.ndarray], None]


class Stopped(Exception):
    """Raised by a pilot port to end a run early (the loop returns the samples done)."""


@dataclass(frozen=True)
class RunSpec:
    """One run: a scenario flown by a subject, with its seed and repetition number."""

    scenario: Scenario
    subject: Subject
    seed: int = 0
    rep: int = 0
    remnant: float | None = None  # override the subject's remnant fraction
    adapt: bool = True  # False: the pilot keeps behaviour state 1 (unadapted)
    drift: bool = True  # False: no slow random gain variation

    @property
    def label(self) -> str:
        return f"{self.scenario.name}/s{self.subject.id}/r{self.rep}"


@dataclass
class SimResult:
    """Signals of a batch of runs: each array (n, N); ``t`` (N,) [s from run start]."""

    specs: list[RunSpec]
    t: np.ndarray
    signals: dict[str, np.ndarray]
    truth: PilotTruth
    remnant_target: np.ndarray
    remnant_achieved: np.ndarray
    engine: str
    extra: dict = field(default_factory=dict)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.signals[key]

    @property
    def n(self) -> int:
        return len(self.specs)

    def window(self, k: int = 0) -> slice:
        sc = self.specs[k].scenario
        return slice(sc.i_window, min(self.t.size, sc.i_window + sc.n_window))

    def rms_e(self) -> np.ndarray:
        """RMS of e over each run's measurement window [deg]."""
        return np.array([np.sqrt(np.mean(self["e"][k, self.window(k)] ** 2)) for k in range(self.n)])


def _check_batch(specs: list[RunSpec]) -> tuple[float, int]:
    if not specs:
        raise ValueError("no runs to simulate")
    dts = {s.scenario.dt for s in specs}
    Ns = {s.scenario.n_samples for s in specs}
    if len(dts) != 1 or len(Ns) != 1:
        raise ValueError("runs in one batch need the same dt and number of samples")
    return dts.pop(), Ns.pop()


def task_signals(specs: list[RunSpec], t: np.ndarray):
    """Forcing function and CE parameters per run, arrays (n, N)."""
    f = np.stack([s.scenario.forcing_at(t) for s in specs])
    if specs[0].scenario.ce is None:  # an airframe: no CE parameters
        nan = np.full(f.shape, np.nan)
        return f, nan, nan.copy()
    Kc, wc = zip(*(s.scenario.ce_at(t) for s in specs))
    return f, np.stack(Kc), np.stack(wc)


def pilot_changes(subject: Subject, sc: Scenario) -> tuple[dict, list]:
    """The simulated pilot's parameters at the start of a scenario and at each change of the
    vehicle ``(M [s from run start], G, parameters)``, for :class:`TruthStream`.

    CE: the behaviour state that fits each CE in turn (:func:`behaviour_state_of`). Airframe:
    state 1 with its gains scaled to the airframe, then scaled again after each event that
    changes the pilot's behaviour (:func:`hoid_fsim.task.airframe.pilot_schedule`)."""
    ce = sc.ce
    if ce is not None:
        states = [subject.state(behaviour_state_of(Kc, wc)) for Kc, wc in ce.states()]
        return states[0], [(M, tr.G, st) for M, tr, st in zip(sc.transitions_abs, ce.transitions, states[1:])]
    af = sc.airframe
    base = subject.state(1)
    if af.pilot_adapt == "crossover":
        return _crossover_changes(subject, sc)
    scaled = lambda s: {**base, "Ke": base["Ke"] * (af.pilot_Ke0 * s["Ke"]),  # noqa: E731
                        "Kedot": base["Kedot"] * (af.pilot_Kedot0 * s["Kedot"])}  # fmt: skip
    initial = {**base, "Ke": base["Ke"] * af.pilot_Ke0, "Kedot": base["Kedot"] * af.pilot_Kedot0}
    return initial, [(t, None, scaled(s)) for t, s in pilot_schedule(af, sc.events)]


def _crossover_changes(subject: Subject, sc: Scenario) -> tuple[dict, list]:
    """:func:`pilot_changes` of an airframe whose pilot adapts as the crossover model says
    (``pilot_adapt = "crossover"``): on every vehicle configuration the gains that give the
    crossover frequency, phase margin and gain margin this pilot has on H_c1, with at most the
    lead it has on H_c2 (:func:`~hoid_fsim.sim.spectra.crossover_gains`), its delay and NMS kept."""
    from ..plant.airframe import linear_vehicle
    from ..task.airframe import vehicle_states
    from .spectra import PilotModel, crossover_gains, loop_margins

    af, dt = sc.airframe, sc.dt
    base = subject.state(1)
    m = PilotModel(
        base["Ke"], base["Kedot"], base["wnm"], base["zeta_nm"], subject.tau, 0.0, subject.remnant_tau
    )
    target = loop_margins(m, (90.0, 6.0), dt)
    s2 = subject.state(2)
    lead = s2["Kedot"] / s2["Ke"]  # the most lead it gives: its own on H_c2
    states = vehicle_states(af, sc.events)
    on = lambda st: {**base, **crossover_gains(m, linear_vehicle(af, st, dt), dt, *target, lead)}  # noqa: E731
    changes = [
        (float(ev.t), None, on(st)) for ev, st, prev in zip(sc.events, states[1:], states[:-1]) if st != prev
    ]
    return on(states[0]), changes


class TruthChunks:
    """The pilot truth of a batch of runs a chunk at a time (a :class:`TruthStream` per run):
    iterating yields ``(a, b, truth)``, a :class:`PilotTruth` of samples ``a`` to ``b`` (with
    ``Kn = 0``, set by the runner), over ``bounds`` in turn; each iteration starts again with the
    same values. ``fracs``: the remnant fractions asked for."""

    def __init__(self, specs: list[RunSpec], N: int, dt: float, bounds):
        self.dt = float(dt)
        self.streams = []
        for s in specs:
            sc = s.scenario
            initial, changes = pilot_changes(s.subject, sc)
            self.streams.append(
                TruthStream(
                    s.subject,
                    dt,
                    N,
                    run_rng(s.seed, s.subject.id, sc.name, s.rep),
                    bounds,
                    initial=initial,
                    changes=changes,
                    adapt=s.adapt and sc.pilot.get("adapt", True),
                    remnant=s.remnant if s.remnant is not None else sc.pilot.get("remnant"),
                    drift=s.drift,
                )  # fmt: skip
            )
        self.fracs = np.array([st.frac for st in self.streams])
        sc0 = specs[0].scenario
        af = sc0.airframe  # a batch flies one engine: every run an airframe, or none
        self.regression = None
        if af is not None and af.pilot_regression:  # anchored to each task's own error above w_high
            rule, levels = Regression(), {}
            for s in specs:
                sc = s.scenario
                if id(sc) not in levels:  # one forcing window of each scenario
                    t = np.arange(sc.i_window, sc.i_window + sc.n_window) * self.dt
                    levels[id(sc)] = highpass_level(sc.forcing_at(t), self.dt, rule.w_high)
            self.regression = replace(rule, task_level=tuple(levels[id(s.scenario)] for s in specs))

    def __iter__(self):
        for items in zip(*(st.chunks() for st in self.streams)):
            truth = stack_truth([(params, r) for _, _, params, r in items], self.dt)
            truth.regression = self.regression
            yield items[0][0], items[0][1], truth


def pilot_truth(specs: list[RunSpec], t: np.ndarray) -> tuple[PilotTruth, np.ndarray]:
    """Ground-truth pilot traces for every run over the whole of ``t``, and the remnant
    fractions asked for."""
    src = TruthChunks(specs, t.size, float(t[1] - t[0]), [(0, t.size)])
    return next(iter(src))[2], src.fracs


#: samples per chunk of a flight: a long flight's per-sample work is held a chunk at a time
#: (a single-change run, under 328 s at 100 Hz, is one chunk)
CHUNK = 32768


def chunks(N: int, size: int | None = None) -> list[tuple[int, int]]:
    """``(a, b)``: the sample ranges of a flight of ``N`` samples, a chunk (``size``, default
    :data:`CHUNK`) each."""
    size = size or CHUNK
    return [(a, min(N, a + size)) for a in range(0, N, size)]


def loop(engine, pilot, f, Kc, wc, monitor: SampleHook | None = None, progress=None, start: int = 0,
         total: int | None = None):  # fmt: skip
    """Run the closed loop over the samples of ``f``, ``Kc``, ``wc`` (n, N), the first of which
    is sample ``start`` of the flight (the index the pilot, the monitor and ``progress(i,
    total)`` see); returns (e, u, y) arrays (n, N'), N' < N when the pilot port raised
    :class:`Stopped`."""
    n, N = f.shape
    total = start + N if total is None else total
    e = np.empty((n, N))
    u = np.empty((n, N))
    y = np.empty((n, N))
    for j in range(N):
        i = start + j
        yi = engine.y.copy()
        ei = f[:, j] - yi
        try:
            ui = pilot.act(i, ei)
        except Stopped:
            return e[:, :j], u[:, :j], y[:, :j]
        if monitor is not None:
            monitor(i, ei, ui, yi)
        engine.step(ui, Kc[:, j], wc[:, j])
        e[:, j], u[:, j], y[:, j] = ei, ui, yi
        if progress is not None and i % 500 == 0:
            progress(i, total)
    return e, u, y


@dataclass
class Chunk:
    """Samples ``a`` to ``b`` of a batch's flight: times ``t``, task signals (n, b - a) and the
    pilot's truth with its remnant gain."""

    a: int
    b: int
    t: np.ndarray
    f: np.ndarray
    Kc: np.ndarray
    wc: np.ndarray
    truth: PilotTruth


@dataclass
class RemnantGains:
    """Each run's remnant gain: ``k1``, or on a TV run solved per phase (``two``) ``k1 (1 - b)
    + k2 b``, with ``b`` the CE's transition weight (:mod:`hoid_fsim.pilot.remnant`); ``traced``:
    the gain is given per sample (some run of the batch is TV), else one per run."""

    k1: np.ndarray
    k2: np.ndarray
    two: np.ndarray
    traced: bool

    def at(self, b: np.ndarray) -> np.ndarray:
        """``Kn`` for the samples whose transition weights are ``b`` (n, m): (n,) or (n, m)."""
        if not self.traced:
            return self.k1.copy()
        Kn = np.repeat(self.k1[:, None], b.shape[1], axis=1)
        for k in np.flatnonzero(self.two):
            Kn[k] = self.k1[k] * (1.0 - b[k]) + self.k2[k] * b[k]
        return Kn


@dataclass
class Prepared:
    """Everything a batch of runs needs before its first sample: how to make its task signals
    and the pilot's ground truth a chunk at a time (:meth:`chunks`), the remnant gains solved,
    and the measurement window. It holds nothing per sample."""

    specs: list[RunSpec]
    N: int
    dt: float
    source: TruthChunks
    gains: RemnantGains
    frac: np.ndarray
    clipped: np.ndarray
    window: slice

    @property
    def t(self) -> np.ndarray:
        """Every sample's time [s from the run start] (N,)."""
        return np.arange(self.N) * self.dt

    def chunks(self):
        """The :class:`Chunk` of each range of :func:`chunks`, in order (each call starts again)."""
        for a, b, truth in self.source:
            t = np.arange(a, b) * self.dt
            f, Kc, wc = task_signals(self.specs, t)
            truth.Kn = self.gains.at(transition_weight(self.specs, Kc))
            yield Chunk(a, b, t, f, Kc, wc, truth)


class PilotCursor:
    """The simulated pilot of one prepared run, stepped a sample at a time (in order, from 0)
    over the run's chunks: what the bus pilot node answers each display with."""

    def __init__(self, prep: Prepared):
        self._chunks = prep.chunks()
        self.chunk = next(self._chunks)
        self.pilot = SimulatedPilot(self.chunk.truth)

    def act(self, i: int, e: np.ndarray) -> np.ndarray:
        """The stick of sample ``i`` (the next one) for the errors ``e``."""
        if i >= self.chunk.b:
            self.chunk = next(self._chunks)
            self.pilot.feed(self.chunk.truth, self.chunk.a)
        return self.pilot.act(i, e)

    def truth_at(self, i: int) -> dict:
        """The first run's true parameters at sample ``i`` (of the current chunk)."""
        tr, j = self.chunk.truth, i - self.chunk.a
        return {
            "Ke": float(tr.Ke[0, j]),
            "Kedot": float(tr.Kedot[0, j]),
            "wnm": float(tr.wnm[0, j]),
            "zeta_nm": float(tr.zeta_nm[0, j]),
            "tau": float(tr.tau_at(j)[0]),
        }


def prepare(specs: list[RunSpec]) -> Prepared:
    """How to make the task signals and pilot truth of a batch (same dt and length), with the
    remnant gain Kn solved by a calibration pass (see the module docstring). Deterministic from
    the specs."""
    dt, N = _check_batch(specs)
    n = len(specs)
    src = TruthChunks(specs, N, dt, chunks(N))
    frac = src.fracs
    i0 = specs[0].scenario.i_window
    w = slice(i0, min(N, i0 + specs[0].scenario.n_window))
    gains = RemnantGains(np.zeros(n), np.zeros(n), np.zeros(n, bool), False)
    clipped = np.zeros(n, dtype=bool)
    p = Prepared(specs, N, dt, src, gains, frac, clipped, w)
    if np.any(frac > 0):  # on the whole flight after the run-in (a long one: every CE it flies)
        p.gains, p.clipped = _calibrate_remnant(p, slice(i0, N))
        _constant_levels(specs, p.gains, frac, dt)
    return p


def _constant_levels(specs: list[RunSpec], gains: RemnantGains, frac: np.ndarray, dt: float) -> None:
    """The remnant gain of a CE run whose pilot keeps one remnant level (``remnant_level =
    "constant"``), in place: the share asked for in H_c1, in closed form
    (:func:`.spectra.remnant_gain`), in every CE it flies, so that the level does not follow the
    adaptation."""
    from .spectra import PilotModel, remnant_gain

    for k, s in enumerate(specs):
        if s.subject.remnant_level != "constant" or s.scenario.ce is None:
            continue
        sub, sc = s.subject, s.scenario
        s1 = sub.state(1)
        m = PilotModel(s1["Ke"], s1["Kedot"], s1["wnm"], s1["zeta_nm"], sub.tau, 1.0, sub.remnant_tau,
                       sub.remnant_at == "observation", sub.remnant_order)  # fmt: skip
        gains.k1[k] = remnant_gain(m, float(frac[k]), (90.0, 6.0), sc.forcing, dt)
        gains.two[k] = False


def transition_weight(specs: list[RunSpec], Kc: np.ndarray) -> np.ndarray:
    """``b`` (n, N): the CE's transition, 0 on H_c1 and 1 on H_c2 (0 for time-invariant runs)."""
    b = np.zeros(Kc.shape)
    for k, s in enumerate(specs):
        ce = s.scenario.ce
        if ce is not None and ce.time_varying and ce.Kc2 is not None and ce.Kc2 != ce.Kc1:
            b[k] = np.clip((Kc[k] - ce.Kc1) / (ce.Kc2 - ce.Kc1), 0.0, 1.0)
    return b


def _phases(sc: Scenario, b: np.ndarray, w: slice, dt: float):
    """A TV run's two remnant phases in ``w`` (None: one gain), see :mod:`hoid_fsim.pilot.remnant`."""
    centres = sc.transitions_abs
    if len(centres) == 1:
        return phase_slices(centres[0], w, dt)
    if sc.ce is None or len(set(sc.ce.states())) > 2:  # more than two CEs: one gain
        return None
    return phase_samples(b, centres, w, dt)


def _calibrate_remnant(p: Prepared, w: slice) -> tuple[RemnantGains, np.ndarray]:
    """The remnant gain per run, and which runs were clipped (:mod:`hoid_fsim.pilot.remnant`)."""
    from ..plant import make_engine

    specs, n, N, dt, frac = p.specs, len(p.specs), p.N, p.dt, p.frac
    # the transition weights, the unit remnant and the calibration's responses, whole: held for
    # the solve only
    b = np.empty((n, N))
    for a, z in chunks(N):
        b[:, a:z] = transition_weight(specs, task_signals(specs, np.arange(a, z) * dt)[1])
    tv = np.any(b > 0, axis=1)
    r = np.empty((n, N))
    # calibration (native engine): forcing alone, (1 - b) r alone, and (for TV runs) b r alone,
    # flown a chunk at a time; only the responses are kept (u, or e for observation noise)
    rows = np.r_[np.arange(n), np.arange(n), np.flatnonzero(tv)]
    m = rows.size
    sc0 = specs[0].scenario
    # the CE loop is linear: exact on the native engine; an airframe is calibrated on itself
    # (near-linear about trim, so the fraction is approximate; the achieved one is reported)
    cal = NativeCE(m, dt) if sc0.ce is not None else make_engine("airframe", m, dt, sc0)
    u3 = np.empty((m, N))
    pilot = None
    try:
        for ch in p.chunks():
            a, z = ch.a, ch.b
            r[:, a:z] = ch.truth.remnant_unit
            t3 = ch.truth.take(rows)
            t3.regression = None  # the passes add up only for a linear pilot
            t3.Kn = np.r_[np.zeros(n), np.ones(m - n)]
            rc, bc = r[:, a:z], b[:, a:z]
            t3.remnant_unit = np.r_[rc, (1.0 - bc) * rc, (bc * rc)[tv]]
            if pilot is None:
                pilot = SimulatedPilot(t3)
            else:
                pilot.feed(t3, a)
            fc = np.r_[ch.f, np.zeros((m - n, z - a))]
            e3, uc, _ = loop(cal, pilot, fc, ch.Kc[rows], ch.wc[rows], start=a)
            if ch.truth.observe is not None:  # observation noise: its fraction is of the error's variance
                uc = np.where(ch.truth.observe[rows][:, None], e3, uc)
            u3[:, a:z] = uc
    finally:
        cal.close()
    u_f, u_a = u3[:n], u3[n : 2 * n]
    Kn, clipped = solve_remnant_gain(r[:, w], u_f[:, w], u_a[:, w], frac)
    gains = RemnantGains(np.asarray(Kn, float).copy(), np.zeros(n), np.zeros(n, bool), bool(tv.any()))
    for j, k in enumerate(np.flatnonzero(tv)):
        uf, ua, ub = u_f[k], u_a[k], u3[2 * n + j]
        phases = _phases(specs[k].scenario, b[k], w, dt)
        if phases is None:  # one gain over the window: the response to r is u_a + u_b
            kn, c = solve_remnant_gain(r[k : k + 1, w], uf[None, w], (ua + ub)[None, w], frac[k : k + 1])
            gains.k1[k], clipped[k] = kn[0], c[0]
        else:
            kn2, clipped[k] = two_phase_gains(r[k], b[k], uf, ua, ub, float(frac[k]), phases)
            gains.k1[k], gains.k2[k] = kn2
            gains.two[k] = True
    return gains, clipped


def fly(specs: list[RunSpec], engine: str = "native", monitor: SampleHook | None = None, progress=None,
        sink=None, prepared=None) -> tuple[Prepared, SimulatedPilot]:  # fmt: skip
    """Prepare a batch of runs (same dt and length) and fly it on ``engine`` a chunk at a time
    (:data:`CHUNK`), handing each chunk to ``sink(chunk, e, u, y)`` (a :class:`Chunk`, arrays
    (n, b - a)) as it is flown; ``prepared(p)`` is called with the preparation before the first
    sample. Returns the preparation and the pilot."""
    from ..plant import make_engine

    p = prepare(specs)
    if prepared is not None:
        prepared(p)
    eng = make_engine(engine, len(specs), p.dt, specs[0].scenario)
    pilot = None
    try:
        for ch in p.chunks():
            if pilot is None:
                pilot = SimulatedPilot(ch.truth)
            else:
                pilot.feed(ch.truth, ch.a)
            e, u, y = loop(eng, pilot, ch.f, ch.Kc, ch.wc, monitor, progress, ch.a, p.N)
            if sink is not None:
                sink(ch, e, u, y)
    finally:
        eng.close()
    assert pilot is not None  # a flight has a chunk at least
    return p, pilot


def simulate(
    specs: list[RunSpec],
    engine: str = "native",
    monitor: SampleHook | None = None,
    progress=None,
) -> SimResult:
    """Simulate a batch of closed-loop runs (same dt and length) on ``engine``, every signal
    kept (:func:`fly` with a sink that collects the chunks)."""
    parts: list[tuple] = []
    p, pilot = fly(specs, engine, monitor, progress, lambda ch, *x: parts.append((ch, *x)))
    e, u, y = (np.concatenate([x[k] for x in parts], axis=1) for k in (1, 2, 3))
    lr = loop_result(specs, p, [x[0] for x in parts], e, u, y, engine)
    if pilot.regressing is not None:  # the lowest gain factor each pilot backed off to
        lr.extra["regression_lowest"] = pilot.regressing.lowest.copy()
    return lr


def whole_truth(chunks: list[Chunk]) -> PilotTruth:
    """The :class:`PilotTruth` of a flight from its chunks' (joined)."""
    j = lambda xs: xs[0] if len(xs) == 1 else np.concatenate(xs, axis=1)  # noqa: E731
    trs = [c.truth for c in chunks]
    t0 = trs[0]
    nom = [t.nominal for t in trs if t.nominal is not None]  # each chunk's, or none
    per = lambda x: x.ndim == 2  # noqa: E731
    return PilotTruth(
        j([t.Ke for t in trs]),
        j([t.Kedot for t in trs]),
        j([t.wnm for t in trs]),
        j([t.zeta_nm for t in trs]),
        j([t.tau for t in trs]) if per(t0.tau) else t0.tau,
        t0.dt,
        j([t.remnant_unit for t in trs]),
        j([t.Kn for t in trs]) if per(t0.Kn) else t0.Kn,
        t0.observe,
        t0.regression,
        (j([n[0] for n in nom]), j([n[1] for n in nom])) if len(nom) == len(trs) else None,
        t0.tau_max,
    )


def loop_result(specs, p: Prepared, chunks: list[Chunk], e, u, y, engine: str) -> SimResult:
    """Bundle a finished loop's signals with the truth (its chunks joined)."""
    truth, N = whole_truth(chunks), p.N
    f, Kc, wc = (np.concatenate([getattr(c, k) for c in chunks], axis=1) for k in ("f", "Kc", "wc"))
    w = slice(p.window.start, N)  # the flight after the run-in, as the remnant gain was solved on
    rem = (truth.Kn if truth.Kn.ndim == 2 else truth.Kn[:, None]) * truth.remnant_unit
    # the remnant's share of what it is defined on: the stick's variance, or the error's
    ref = u if truth.observe is None else np.where(truth.observe[:, None], e, u)
    achieved = rem[:, w].var(axis=1) / ref[:, w].var(axis=1)
    # per phase on a time-varying CE (before M - 10 s, after M + 10 s), where the gains are set
    phases = np.full((len(specs), 2), np.nan)
    b = transition_weight(specs, Kc)
    for k in np.flatnonzero(np.any(b > 0, axis=1)):
        for j, ph in enumerate(_phases(specs[k].scenario, b[k], w, p.dt) or ()):
            phases[k, j] = rem[k, ph].var() / ref[k, ph].var()
    signals = dict(
        e=e,
        u=u,
        ft=f,
        y=y,
        Kc=Kc,
        wc=wc,
        n=rem,
        Ke_true=truth.Ke,
        Kedot_true=truth.Kedot,
        wnm_true=truth.wnm,
        zeta_true=truth.zeta_nm,
        tau_true=np.array(truth.tau_trace(N)),
    )
    return SimResult(
        specs,
        p.t,
        signals,
        truth,
        p.frac,
        achieved,
        engine,
        extra={"remnant_clipped": p.clipped, "remnant_achieved_phases": phases},
    )
