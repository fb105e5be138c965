"""The closed tracking loop, for a batch of runs at once (no I/O).

Per sample ``i`` (every array has one entry per run)::

    e[i]  = f_t[i] - y[i]           display error [deg]
    u[i]  = pilot.act(i, e[i])      stick [-]  (delayed McRuer pilot + remnant)
    monitor(i, e[i], u[i])          optional online consumer (estimator, detectors)
    y[i+1] = engine.step(u[i], Kc[i], wc[i])

Remnant scaling. The simulated pilot and the CE are linear in (f_t, remnant) for given parameter
traces, so ``u = u_f + Kn u_n`` exactly, with ``u_f`` the response to the forcing function alone
and ``u_n`` the response to the unit remnant alone. One calibration pass of both (as one batch on
the native engine) gives the gain Kn that makes ``var(n) = fraction * var(u)`` over the
measurement window exactly; the real pass then runs on the requested engine. A pilot whose
remnant is observation noise (``truth.observe``) is scaled the same way on the error it sees:
``var(n) = fraction * var(e)``, with ``e = e_f + Kn e_n``.

On a time-varying CE the fraction holds in each phase, not over the whole window: the remnant
gain is ``Kn(t) = Kn1 (1 - b(t)) + Kn2 b(t)`` with ``b`` the CE's own transition (0 on H_c1, 1 on
H_c2). ``Kn1`` is solved on the window up to ``M - 10 s`` and ``Kn2`` on the window from
``M + 10 s`` (with ``Kn1``'s share of ``u`` counted as known), from the responses to ``(1 - b) r``
and ``b r``: both exact by linearity. (One gain for the whole window, as before, put three
times the asked-for remnant fraction before M, because H_c2 needs about five times the stick
variance of H_c1: the same pilot was far noisier in a TV run's first half than in TI1.)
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


REMNANT_CLIP = 0.75


def solve_remnant_gain(r, u_f, u_n, frac):
    """Kn such that var(Kn r) = frac var(u_f + Kn u_n) (per row; arrays (n, T) over the window).

    As Kn grows the fraction tends to ``var(r) / var(u_n)``: a loop that amplifies its own
    remnant cannot reach more. Such rows are clipped to :data:`REMNANT_CLIP` of that limit (at
    75 % the remnant's share of u is three times the forcing's; nearer the limit Kn, and the
    error, grow without bound). Returns ``(Kn, clipped)``."""
    c = u_f.var(axis=1)
    a = u_n.var(axis=1)
    b = np.mean((u_f - u_f.mean(1, keepdims=True)) * (u_n - u_n.mean(1, keepdims=True)), axis=1)
    sr = r.var(axis=1)
    limit = sr / a
    clipped = (frac > 0) & (frac >= REMNANT_CLIP * limit)
    frac = np.where(clipped, REMNANT_CLIP * limit, frac)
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
    dt, N = _check_batch(specs)
    n = len(specs)
    t = np.arange(N) * dt
    f, Kc, wc = task_signals(specs, t)
    truth, frac = pilot_truth(specs, t)
    i0 = specs[0].scenario.i_window
    w = slice(i0, min(N, i0 + specs[0].scenario.n_window))
    if np.any(frac > 0):
        truth.Kn, clipped = _calibrate_remnant(specs, truth, f, Kc, wc, frac, w, dt)
    else:
        clipped = np.zeros(n, dtype=bool)
    return Prepared(t, f, Kc, wc, truth, frac, clipped, w)


PHASE_MARGIN = 10.0  # [s] either side of M left out when a TV run's two remnant gains are solved


def transition_weight(specs: list[RunSpec], Kc: np.ndarray) -> np.ndarray:
    """``b`` (n, N): the CE's transition, 0 on H_c1 and 1 on H_c2 (0 for time-invariant runs)."""
    b = np.zeros(Kc.shape)
    for k, s in enumerate(specs):
        ce = s.scenario.ce
        if ce is not None and ce.time_varying and ce.Kc2 != ce.Kc1:
            b[k] = np.clip((Kc[k] - ce.Kc1) / (ce.Kc2 - ce.Kc1), 0.0, 1.0)
    return b


def phase_slices(spec: RunSpec, w: slice, dt: float) -> tuple[slice, slice] | None:
    """A TV run's two remnant phases in the window: up to M - 10 s and from M + 10 s (None when
    either is shorter than 5 s: a short test window; that run keeps one gain for the window)."""
    M = int(round(spec.scenario.M_abs / dt))
    g = int(round(PHASE_MARGIN / dt))
    A, B = slice(w.start, M - g), slice(M + g, w.stop)
    if min(A.stop - A.start, B.stop - B.start) < int(round(5.0 / dt)):
        return None
    return A, B


def _calibrate_remnant(specs, truth, f, Kc, wc, frac, w: slice, dt):
    """The remnant gain per run: (n,) for a batch of time-invariant runs, else (n, N)."""
    from ..plant import make_engine

    n, N = f.shape
    b = transition_weight(specs, Kc)
    tv = np.any(b > 0, axis=1)
    r = truth.remnant_unit
    # calibration (native engine): forcing alone, (1 - b) r alone, and (for TV runs) b r alone
    rows = np.r_[np.arange(n), np.arange(n), np.flatnonzero(tv)]
    m = rows.size
    t3 = truth.take(rows)
    t3.Kn = np.r_[np.zeros(n), np.ones(m - n)]
    t3.remnant_unit = np.r_[r, (1.0 - b) * r, (b * r)[tv]]
    sc0 = specs[0].scenario
    # the CE loop is linear: exact on the native engine; an airframe is calibrated on itself
    # (near-linear about trim, so the fraction is approximate; the achieved one is reported)
    cal = NativeCE(m, dt) if sc0.ce is not None else make_engine("airframe", m, dt, sc0)
    try:
        e3, u3, _ = loop(cal, SimulatedPilot(t3), np.r_[f, np.zeros((m - n, N))], Kc[rows], wc[rows])
    finally:
        cal.close()
    if truth.observe is not None:  # observation noise: its fraction is of the error's variance
        u3 = np.where(truth.observe[rows][:, None], e3, u3)
    u_f, u_a = u3[:n], u3[n:2 * n]
    Kn, clipped = solve_remnant_gain(r[:, w], u_f[:, w], u_a[:, w], frac)
    if not tv.any():
        return Kn, clipped
    Kn_t = np.repeat(Kn[:, None], N, axis=1)
    for j, k in enumerate(np.flatnonzero(tv)):
        ra, rb = (1.0 - b[k]) * r[k], b[k] * r[k]
        uf, ua, ub = u_f[k], u_a[k], u3[2 * n + j]
        phases = phase_slices(specs[k], w, dt)
        if phases is None:  # one gain over the window: the response to r is u_a + u_b
            kn, c = solve_remnant_gain(r[k:k + 1, w], uf[None, w], (ua + ub)[None, w], frac[k:k + 1])
            Kn_t[k], clipped[k] = kn[0], c[0]
            continue
        A, B = phases
        fr = frac[k:k + 1]
        # first guesses from the one-gain formula per phase, then exact: the remnant in A is
        # kn1 (1 - b) r + kn2 b r (b is small but not 0 there on the slow sigmoid), and so on
        kn1, c1 = solve_remnant_gain(r[k:k + 1, A], uf[None, A], ua[None, A], fr)
        kn2, c2 = solve_remnant_gain(r[k:k + 1, B], (uf + kn1[0] * ua)[None, B], ub[None, B], fr)
        kn1, kn2 = float(kn1[0]), float(kn2[0])
        target = [min(fr[0], REMNANT_CLIP * r[k, ph].var() / (ua if i == 0 else ub)[ph].var())
                  for i, ph in enumerate((A, B))]

        def phase_frac(x1, x2, ph):
            return (x1 * ra[ph] + x2 * rb[ph]).var() / (uf[ph] + x1 * ua[ph] + x2 * ub[ph]).var()

        for _ in range(3):  # the phases barely couple: a few fixed-point steps are exact to 1e-12
            kn1 = _root(lambda x: phase_frac(x, kn2, A) - target[0], kn1)
            kn2 = _root(lambda x: phase_frac(kn1, x, B) - target[1], kn2)
        Kn_t[k] = kn1 * (1.0 - b[k]) + kn2 * b[k]
        clipped[k] = bool(c1[0] or c2[0])
    return Kn_t, clipped


def _root(fun, x0: float) -> float:
    """The root of ``fun`` (increasing through 0) bracketed from ``x0``."""
    from scipy.optimize import brentq

    if x0 <= 0.0:
        return 0.0
    lo, hi = 0.5 * x0, 2.0 * x0
    while fun(lo) > 0.0 and lo > 1e-12:
        lo *= 0.5
    while fun(hi) < 0.0 and hi < 1e6 * x0:
        hi *= 2.0
    return float(brentq(fun, lo, hi, xtol=1e-14, rtol=1e-13))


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
    rem = (truth.Kn if truth.Kn.ndim == 2 else truth.Kn[:, None]) * truth.remnant_unit
    # the remnant's share of what it is defined on: the stick's variance, or the error's
    ref = u if truth.observe is None else np.where(truth.observe[:, None], e, u)
    achieved = rem[:, w].var(axis=1) / ref[:, w].var(axis=1)
    # per phase on a time-varying CE (before M - 10 s, after M + 10 s), where the gains are set
    phases = np.full((len(specs), 2), np.nan)
    b = transition_weight(specs, p.Kc)
    for k in np.flatnonzero(np.any(b > 0, axis=1)):
        for j, ph in enumerate(phase_slices(specs[k], w, float(p.t[1] - p.t[0])) or ()):
            phases[k, j] = rem[k, ph].var() / ref[k, ph].var()
    signals = dict(
        e=e, u=u, ft=p.f, y=y, Kc=p.Kc, wc=p.wc, n=rem,
        Ke_true=truth.Ke, Kedot_true=truth.Kedot, wnm_true=truth.wnm, zeta_true=truth.zeta_nm,
        tau_true=np.array(truth.tau_trace(N)),
    )
    return LoopResult(specs, p.t, signals, truth, p.frac, achieved, engine,
                      extra={"remnant_clipped": p.clipped, "remnant_achieved_phases": phases})
