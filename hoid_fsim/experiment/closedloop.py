"""The closed tracking loop, for a batch of runs at once (no I/O).

Per sample ``i`` (every array has one entry per run)::

    e[i]  = f_t[i] - y[i]           display error [deg]
    u[i]  = pilot.act(i, e[i])      stick [-]  (delayed McRuer pilot + remnant)
    monitor(i, e[i], u[i])          optional online consumer (estimator, detectors)
    y[i+1] = engine.step(u[i], Kc[i], wc[i])

Remnant scaling. The simulated pilot and the CE are linear in (f_t, remnant) for given parameter
traces, so ``u = u_f + Kn u_n`` exactly, with ``u_f`` the response to the forcing function alone
and ``u_n`` the response to the unit remnant alone. One calibration pass of both (as one batch of
2n runs on the native engine) gives the gain Kn that makes ``var(n) = fraction * var(u)`` over the
measurement window exactly; the real pass then runs on the requested engine.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..pilot.model import PilotTruth, SimulatedPilot
from ..pilot.population import Subject, behaviour_state_of, run_rng, stack_truth, truth_for
from ..plant.native import NativeCE
from ..task.scenario import Scenario

Monitor = Callable[[int, np.ndarray, np.ndarray], None]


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
class LoopResult:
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


def pilot_truth(specs: list[RunSpec], t: np.ndarray) -> tuple[PilotTruth, np.ndarray]:
    """Ground-truth pilot traces for every run and the remnant fractions asked for."""
    items, fracs = [], []
    for s in specs:
        sc = s.scenario
        ce = sc.ce
        initial = None
        if ce is not None:
            k1 = behaviour_state_of(ce.Kc1, ce.wc1)
            k2 = behaviour_state_of(ce.Kc2, ce.wc2) if ce.time_varying else k1
            G, target = ce.G, None
        else:  # airframe: state 1 scaled to the airframe, then the event's scaling
            k1 = k2 = 1
            af = sc.airframe
            G = None
            target = {"Ke": af.pilot_Ke0 * af.pilot_Ke, "Kedot": af.pilot_Kedot0 * af.pilot_Kedot}
            initial = {"Ke": af.pilot_Ke0, "Kedot": af.pilot_Kedot0}
        params, r, frac = truth_for(
            s.subject, t, run_rng(s.seed, s.subject.id, sc.name, s.rep),
            states=(k1, k2), M=sc.M_abs, G=G, adapt=s.adapt and sc.pilot.get("adapt", True),
            remnant=s.remnant if s.remnant is not None else sc.pilot.get("remnant"), drift=s.drift,
            target=target, scale=initial,
        )
        items.append((params, r))
        fracs.append(frac)
    return stack_truth(items, float(t[1] - t[0])), np.array(fracs)


def loop(engine, pilot, f, Kc, wc, monitor: Monitor | None = None, progress=None):
    """Run the closed loop; returns (e, u, y) arrays (n, N)."""
    n, N = f.shape
    e = np.empty((n, N))
    u = np.empty((n, N))
    y = np.empty((n, N))
    for i in range(N):
        yi = engine.y.copy()
        ei = f[:, i] - yi
        ui = pilot.act(i, ei)
        if monitor is not None:
            monitor(i, ei, ui)
        engine.step(ui, Kc[:, i], wc[:, i])
        e[:, i], u[:, i], y[:, i] = ei, ui, yi
        if progress is not None and i % 500 == 0:
            progress(i, N)
    return e, u, y


def solve_remnant_gain(r, u_f, u_n, frac):
    """Kn such that var(Kn r) = frac var(u_f + Kn u_n) (per row; arrays (n, T) over the window).

    As Kn grows the fraction tends to ``var(r) / var(u_n)``: a loop that amplifies its own
    remnant cannot reach more. Such rows are clipped to 90 % of that limit. Returns
    ``(Kn, clipped)``."""
    c = u_f.var(axis=1)
    a = u_n.var(axis=1)
    b = np.mean((u_f - u_f.mean(1, keepdims=True)) * (u_n - u_n.mean(1, keepdims=True)), axis=1)
    sr = r.var(axis=1)
    limit = sr / a
    clipped = (frac > 0) & (frac >= 0.9 * limit)
    frac = np.where(clipped, 0.9 * limit, frac)
    A = sr - frac * a
    with np.errstate(invalid="ignore", divide="ignore"):
        Kn = (frac * b + np.sqrt((frac * b) ** 2 + A * frac * c)) / A
    return np.where(frac > 0, Kn, 0.0), clipped


@dataclass
class Prepared:
    """Everything a batch of runs needs before its first sample: task signals (n, N), the pilot's
    ground truth with its remnant gain solved, and the measurement window."""

    t: np.ndarray
    f: np.ndarray
    Kc: np.ndarray
    wc: np.ndarray
    truth: PilotTruth
    frac: np.ndarray
    clipped: np.ndarray
    window: slice


def prepare(specs: list[RunSpec]) -> Prepared:
    """Task signals and pilot truth for a batch (same dt and length); solves the remnant gain Kn
    with a calibration pass (see the module docstring). Deterministic from the specs."""
    from ..plant import make_engine

    dt, N = _check_batch(specs)
    n = len(specs)
    t = np.arange(N) * dt
    f, Kc, wc = task_signals(specs, t)
    truth, frac = pilot_truth(specs, t)
    i0 = specs[0].scenario.i_window
    w = slice(i0, min(N, i0 + specs[0].scenario.n_window))
    if np.any(frac > 0):
        # calibration: forcing alone and unit remnant alone, one batch of 2n runs (native engine)
        t2 = truth.take(np.r_[np.arange(n), np.arange(n)])
        t2.Kn = np.r_[np.zeros(n), np.ones(n)]
        sc0 = specs[0].scenario
        # the CE loop is linear: exact on the native engine; an airframe is calibrated on itself
        # (near-linear about trim, so the fraction is approximate; the achieved one is reported)
        cal = NativeCE(2 * n, dt) if sc0.ce is not None else make_engine("airframe", 2 * n, dt, sc0)
        try:
            _, u2, _ = loop(cal, SimulatedPilot(t2), np.r_[f, np.zeros_like(f)],
                            np.r_[Kc, Kc], np.r_[wc, wc])
        finally:
            cal.close()
        truth.Kn, clipped = solve_remnant_gain(truth.remnant_unit[:, w], u2[:n, w], u2[n:, w], frac)
    else:
        clipped = np.zeros(n, dtype=bool)
    return Prepared(t, f, Kc, wc, truth, frac, clipped, w)


def simulate(
    specs: list[RunSpec],
    engine: str = "native",
    monitor: Monitor | None = None,
    progress=None,
) -> LoopResult:
    """Simulate a batch of closed-loop runs (same dt and length) on ``engine``."""
    from ..plant import make_engine

    p = prepare(specs)
    eng = make_engine(engine, len(specs), float(p.t[1] - p.t[0]), specs[0].scenario)
    try:
        e, u, y = loop(eng, SimulatedPilot(p.truth), p.f, p.Kc, p.wc, monitor, progress)
    finally:
        eng.close()
    return loop_result(specs, p, e, u, y, engine)


def loop_result(specs, p: Prepared, e, u, y, engine: str) -> LoopResult:
    """Bundle a finished loop's signals with the truth (shared by :func:`simulate` and the bus)."""
    truth, w, N = p.truth, p.window, p.t.size
    rem = truth.Kn[:, None] * truth.remnant_unit
    achieved = rem[:, w].var(axis=1) / u[:, w].var(axis=1)
    signals = dict(
        e=e, u=u, ft=p.f, y=y, Kc=p.Kc, wc=p.wc, n=rem,
        Ke_true=truth.Ke, Kedot_true=truth.Kedot, wnm_true=truth.wnm, zeta_true=truth.zeta_nm,
        tau_true=np.repeat(truth.tau[:, None], N, axis=1),
    )
    return LoopResult(specs, p.t, signals, truth, p.frac, achieved, engine,
                      extra={"remnant_clipped": p.clipped})
