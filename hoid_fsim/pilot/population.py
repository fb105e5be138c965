"""Simulated participants: a seeded population around Zaal (2016)'s values, and their truth traces.

Each :class:`Subject` has two behaviour states: state 1 for the single-integrator-like H_c1 and
state 2 for the double-integrator-like H_c2 (more lead, less gain). Typical values (DESIGN.md):
Ke 0.09 -> 0.07, Kedot 0.036 -> 0.084, tau 0.28 s, wnm 11.25 rad/s, zeta_nm 0.35.

Adaptation. When the CE changes from H_c1 to H_c2 on the sigmoid (G, M), the simulated pilot's
own parameters follow a sigmoid from state 1 to state 2 centred at ``M + lag`` with rate
``min(G, G_max)``: a human needs time to notice (``lag``) and cannot change instantly
(``G_max``). On top, the gains drift slowly: ``Ke(t) = Ke_nominal(t) exp(sigma z(t))`` with ``z`` a
unit-variance Ornstein-Uhlenbeck process (time constant ``drift_T``), independent for Ke and
Kedot. The NMS parameters and tau stay constant (Zaal found no significant change).

Randomness is keyed, so that a run is reproducible on its own: ``rng(seed, subject, condition,
repetition)``. The same (seed, subject, scenario, repetition) gives the same run whether it is
simulated alone (``hoid-fsim run``) or inside the experiment.
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass

import numpy as np
from scipy.special import expit

from .model import PilotTruth

REMNANT_TAU = 0.2  # [s] remnant filter Kn / (0.2 s + 1)


@dataclass(frozen=True)
class Subject:
    """One simulated participant (parameters of both behaviour states)."""

    id: int
    Ke1: float = 0.09
    Kedot1: float = 0.036
    Ke2: float = 0.07
    Kedot2: float = 0.084
    tau: float = 0.28
    wnm: float = 11.25
    zeta_nm: float = 0.35
    remnant: float = 0.15  # remnant variance as a fraction of the control output variance
    lag: float = 0.8  # [s] onset lag of the adaptation after the CE transition centre M
    G_max: float = 2.5  # [1/s] the fastest sigmoid rate this pilot can adapt with
    drift: float = 0.05  # relative std of the slow gain drift
    drift_T: float = 8.0  # [s] time constant of the drift

    def state(self, k: int) -> dict:
        """Parameters of behaviour state 1 or 2."""
        if k == 1:
            return dict(Ke=self.Ke1, Kedot=self.Kedot1, wnm=self.wnm, zeta_nm=self.zeta_nm)
        return dict(Ke=self.Ke2, Kedot=self.Kedot2, wnm=self.wnm, zeta_nm=self.zeta_nm)

    def asdict(self) -> dict:
        return asdict(self)


def nominal_subject(id: int = 0, **kw) -> Subject:
    """Zaal's typical operator, no spread."""
    return Subject(id=id, **kw)


#: Every simulated subject must fly both time-invariant conditions with at least this phase
#: margin [deg] (a participant who cannot stabilise the task would not be in the experiment).
MIN_PHASE_MARGIN = 20.0


def margins(sub: "Subject") -> dict:
    """Crossover frequency [rad/s] and phase margin [deg] of a subject in TI1 and TI2, and of the
    unadapted subject (state 1) flying H_c2."""
    from .model import crossover

    out = {}
    for label, k, (Kc, wc) in (("TI1", 1, (90.0, 6.0)), ("TI2", 2, (30.0, 0.2)),
                               ("unadapted_Hc2", 1, (30.0, 0.2))):
        st = sub.state(k)
        out[label] = crossover(st["Ke"], st["Kedot"], sub.tau, st["wnm"], st["zeta_nm"], Kc, wc)
    return out


def population(seed: int = 0, n: int = 8) -> list[Subject]:
    """A seeded population of ``n`` subjects with inter-subject spread around Zaal's values.

    Spreads (log-normal unless stated): Ke1 12 %, Ke2/Ke1 ratio 8 %, Kedot1 15 %, Kedot2 10 %,
    tau uniform 0.25-0.32 s on the 10 ms grid, wnm 10 %, zeta_nm 12 %, remnant fraction uniform
    0.05-0.25, lag uniform 0.3-1.5 s, G_max uniform 1.5-4 1/s, drift uniform 3-7 %. A draw whose
    phase margin in TI1 or TI2 is below :data:`MIN_PHASE_MARGIN` is drawn again.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xB0B]))
    subs: list[Subject] = []
    while len(subs) < n:
        ln = lambda s: float(np.exp(rng.normal(0.0, s)))  # noqa: E731
        Ke1 = 0.09 * ln(0.12)
        sub = Subject(
            id=len(subs) + 1,
            Ke1=Ke1,
            Ke2=Ke1 * (0.07 / 0.09) * ln(0.08),
            Kedot1=0.036 * ln(0.15),
            Kedot2=0.084 * ln(0.10),
            tau=round(float(rng.uniform(0.25, 0.32)), 2),
            wnm=11.25 * ln(0.10),
            zeta_nm=0.35 * ln(0.12),
            remnant=float(rng.uniform(0.05, 0.25)),
            lag=float(rng.uniform(0.3, 1.5)),
            G_max=float(rng.uniform(1.5, 4.0)),
            drift=float(rng.uniform(0.03, 0.07)),
        )
        m = margins(sub)
        if min(m["TI1"][1], m["TI2"][1]) >= MIN_PHASE_MARGIN:
            subs.append(sub)
    return subs


def run_rng(seed: int, subject: int, condition: str, rep: int) -> np.random.Generator:
    """The random generator of one run, keyed by (seed, subject, condition, repetition)."""
    key = zlib.crc32(condition.lower().encode())
    return np.random.default_rng(np.random.SeedSequence([seed, subject, key, rep]))


def ou(rng: np.random.Generator, n: int, dt: float, T: float) -> np.ndarray:
    """Unit-variance stationary Ornstein-Uhlenbeck samples (exact discretisation, time const T)."""
    a = np.exp(-dt / T)
    w = rng.standard_normal(n)
    z = np.empty(n)
    z[0] = w[0]
    b = np.sqrt(1.0 - a * a)
    from scipy.signal import lfilter

    z[1:] = lfilter([b], [1.0, -a], w[1:], zi=[a * z[0]])[0]
    return z


def behaviour_state_of(Kc: float, wc: float) -> int:
    """Which behaviour state fits a CE Kc / (s^2 + wc s): 1 when its break frequency lies above
    the crossover region (integrator-like there, wc > 1 rad/s), else 2 (double-integrator-like)."""
    return 1 if wc > 1.0 else 2


def truth_for(
    subject: Subject,
    t: np.ndarray,
    rng: np.random.Generator,
    *,
    states: tuple[int, int] = (1, 1),
    M: float | None = None,
    G: float | None = None,
    adapt: bool = True,
    remnant: float | None = None,
    drift: bool = True,
    target: dict | None = None,
    scale: dict | None = None,
) -> tuple[dict, np.ndarray, float]:
    """Truth traces of one run.

    Returns ``(params, remnant_unit, remnant_fraction)`` where params has Ke, Kedot, wnm, zeta_nm
    arrays over ``t`` and tau. ``states = (k1, k2)``: the behaviour before and after the transition
    at ``M`` [s from the run start] with CE rate ``G``; ``target`` overrides the parameters after
    the transition; with ``scale`` both states are state 1 with its gains multiplied by ``scale``
    and by ``target`` (airframes).
    """
    dt = float(t[1] - t[0])
    N = t.size
    s1, s2 = subject.state(states[0]), subject.state(states[1])
    if scale is not None:  # gains relative to state 1 (airframes): before and after the event
        base = dict(s1)
        s1 = {**base, **{k: base[k] * v for k, v in scale.items()}}
        s2 = {**base, **{k: base[k] * v for k, v in (target or scale).items()}}
    elif target is not None:
        s2 = {**s1, **target}
    if M is not None and adapt and s1 != s2:
        Gp = min(G if G is not None else np.inf, subject.G_max)
        w = expit(Gp * (t - (M + subject.lag)))
    else:
        w = np.zeros(N)
    params = {k: s1[k] + (s2[k] - s1[k]) * w for k in s1}
    # draw all random streams in a fixed order so every run is reproducible
    z_ke = ou(rng, N, dt, subject.drift_T)
    z_kd = ou(rng, N, dt, subject.drift_T)
    r = ou(rng, N, dt, REMNANT_TAU)
    if drift and subject.drift > 0:
        params["Ke"] = params["Ke"] * np.exp(subject.drift * z_ke)
        params["Kedot"] = params["Kedot"] * np.exp(subject.drift * z_kd)
    params["tau"] = subject.tau
    frac = subject.remnant if remnant is None else remnant
    return params, r, frac


def stack_truth(items: list[tuple[dict, np.ndarray]], dt: float) -> PilotTruth:
    """Build a batch :class:`PilotTruth` (Kn = 0, set later by the runner) from per-run traces."""
    g = lambda k: np.stack([np.broadcast_to(p[k], r.shape) for p, r in items]).astype(float)  # noqa: E731
    return PilotTruth(
        Ke=g("Ke"), Kedot=g("Kedot"), wnm=g("wnm"), zeta_nm=g("zeta_nm"),
        tau=np.array([p["tau"] for p, _ in items], dtype=float), dt=dt,
        remnant_unit=np.stack([r for _, r in items]), Kn=np.zeros(len(items)),
    )
