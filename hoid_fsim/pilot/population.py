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

import copy
import zlib
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.special import expit

from .model import PilotTruth
from .names import (  # noqa: F401 (re-exported)
    CALIBRATION_SEEDS,
    DEFAULT_VARIANT,
    SWEEP_NAMES,
    SWEEP_TRAIN_NAMES,
    VARIANT_NAMES,
)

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
    # realism mechanisms of the non-clean population variants (see VARIANTS); 0 = off
    remnant_tau: float = 0.2  # [s] remnant filter time constant
    remnant_order: int = 1  # 1 or 2 first-order filters of that time constant in cascade
    remnant_at: str = "output"  # "output": noise on u, a share of var(u); "observation": on e
    # "phase": the remnant is a share of each CE's control variance (its level follows the
    # adaptation); "constant": the level that share gives in H_c1, kept in every CE
    remnant_level: str = "phase"
    nms_wander: float = 0.0  # relative std of the wander of wnm and zeta_nm
    tau_wander: float = 0.0  # [s] std of the wander of the delay (held on the 10 ms grid)
    common_wander: float = 0.0  # relative std of a wander common to Ke and Kedot (overall gain)
    Ke_wander: float = 0.0  # relative std of a further wander of Ke alone
    lapse_rate: float = 0.0  # lapses per minute (a Poisson process)
    lapse_depth: float = 0.0  # fraction by which Ke and Kedot drop during a lapse
    lapse_dur: float = 1.0  # [s] mean duration of a lapse
    variant: str = "clean"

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


def margins(sub: Subject) -> dict:
    """Crossover frequency [rad/s] and phase margin [deg] of a subject in TI1 and TI2, and of the
    unadapted subject (state 1) flying H_c2."""
    from .model import crossover

    out = {}
    for label, k, (Kc, wc) in (
        ("TI1", 1, (90.0, 6.0)),
        ("TI2", 2, (30.0, 0.2)),
        ("unadapted_Hc2", 1, (30.0, 0.2)),
    ):
        st = sub.state(k)
        out[label] = crossover(st["Ke"], st["Kedot"], sub.tau, st["wnm"], st["zeta_nm"], Kc, wc)
    return out


@dataclass(frozen=True)
class Variant:
    """How a seeded population is drawn: ranges (lo, hi) are uniform, spreads log-normal sigmas.

    ``clean`` is the first, easy population (small slow gain drift, first-order remnant at the
    output, 5-25 % remnant), kept for comparison. The others add the ways
    real pilots are harder to read (DESIGN.md, "Realism anchor"); each mechanism is seeded and
    its ground truth is in the run's truth traces:

    - gain wander larger and faster than the clean drift, partly common to Ke and Kedot (the
      seed paper, Sec. V: "the HO is more variable and noisy than generally assumed", and its
      detectors' false positives came from such fluctuations; Sec. IV.A: "individual
      differences are considerable");
    - wander of the delay and of the neuromuscular parameters within a run (Zaal 2016's sigmoid
      fits leave them constant on average; the paper's own Fig. 6 shows tau 0.29 vs 0.31 s and
      a neuromuscular damping that drops after the transition, Figs. 7f / 8f);
    - remnant up to 40 % of the control variance (the 5-40 % the literature reports), with a
      filter time constant that differs per pilot (not quite one first-order shape), or defined
      as observation noise on the perceived error (Levison, Baron & Kleinman 1969, "A model for
      human controller remnant", IEEE Trans. Man-Machine Systems 10(4));
    - lapses: short drops of the gains, Ke's and Kedot's each at times of their own (the
      paper's Sec. V: some subjects "did not track the forcing function very well during some
      parts of the run");
    - slower and later adaptation with a wider spread of its size (the paper's Fig. 7e: Kedot
      rose by "sometimes more than 100 %", Ke's drop "depends more on the subject"; its pilots
      pushed the button 5.2 s after a fast change and 11.4 s after a slow one).
    """

    name: str
    doc: str
    remnant: tuple = (0.05, 0.25)
    remnant_at: str = "output"
    remnant_tau: tuple = (0.2, 0.2)
    remnant_order: int = 1
    remnant_level: str = "phase"
    lag: tuple = (0.3, 1.5)
    G_max: tuple = (1.5, 4.0)
    drift: tuple = (0.03, 0.07)
    drift_T: tuple = (8.0, 8.0)
    Ke2_spread: float = 0.08
    Kedot2_spread: float = 0.10
    common_wander: tuple = (0.0, 0.0)
    Ke_wander: tuple = (0.0, 0.0)
    nms_wander: tuple = (0.0, 0.0)
    tau_wander: tuple = (0.0, 0.0)
    lapse_rate: tuple = (0.0, 0.0)
    lapse_depth: tuple = (0.0, 0.0)
    lapse_dur: float = 1.0
    min_margin: float = 20.0  # [deg] phase margin in TI1 and TI2 a drawn pilot must have

    @property
    def clean(self) -> bool:
        return self.name == "clean"


#: the ``paper`` variant: ``python benchmarks/calibrate_population.py`` on CALIBRATION_SEEDS
_PAPER: dict[str, Any] = dict(
    remnant=(0.08, 0.25),
    remnant_tau=(0.12, 0.35),
    lag=(0.8, 3.0),
    G_max=(0.5, 2.0),
    drift=(0.05, 0.10),
    drift_T=(3.0, 8.0),
    Ke2_spread=0.25,
    Kedot2_spread=0.25,
    common_wander=(0.02, 0.06),
    Ke_wander=(0.15, 0.30),
    nms_wander=(0.05, 0.12),
    tau_wander=(0.0, 0.02),
    lapse_rate=(0.3, 1.5),
    lapse_depth=(0.2, 0.5),
    lapse_dur=1.0,
    min_margin=30.0,
)

#: The population variants by name. ``paper`` is calibrated (on :data:`CALIBRATION_SEEDS` only,
#: with the paper's own TICA / MA detectors and hyperparameters) so that those detectors score
#: near the paper's Table 5; the others vary one aspect of it for ``hoid-fsim benchmark``.
VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant("clean", "the first simulated population: small slow drift, 5-25 % output remnant"),
        Variant("paper", "calibrated to the paper's real pilots (Table 5 with its own detectors)", **_PAPER),
        Variant(
            "high-remnant",
            "the paper variant with 25-40 % remnant (the top of the 5-40 % reported)",
            **{**_PAPER, "remnant": (0.25, 0.40)},
        ),
        Variant(
            "high-wander",
            "the paper variant with 1.5x the gain wander, twice as fast, and twice the lapses",
            **{**_PAPER, "drift": (0.075, 0.15), "drift_T": (1.5, 4.0), "lapse_rate": (0.6, 3.0)},
        ),
        Variant(
            "observation-remnant",
            "the paper variant with the remnant as noise on the perceived "
            "error (a share of var(e), Levison et al. 1969) instead of on the stick",
            **{**_PAPER, "remnant_at": "observation"},
        ),
    )
}
assert tuple(VARIANTS) == VARIANT_NAMES


def _sweep(name: str, doc: str, **kw) -> Variant:
    """A sweep point: the paper variant's spread between pilots and its adaptation (lag, rate,
    size), a remnant of 15 % through a 0.2 s first-order filter, and no variation within a run
    but the mechanisms ``kw`` sets (each range (v, v): every pilot has the same)."""
    base: dict[str, Any] = dict(
        remnant=(0.15, 0.15), remnant_tau=(0.2, 0.2), lag=_PAPER["lag"], G_max=_PAPER["G_max"],
        drift=(0.0, 0.0), drift_T=(5.0, 5.0), Ke2_spread=_PAPER["Ke2_spread"],
        Kedot2_spread=_PAPER["Kedot2_spread"], min_margin=30.0,
    )  # fmt: skip
    fixed = {k: (v, v) if isinstance(v, float) else v for k, v in kw.items()}
    return Variant(name, doc, **{**base, **fixed})


_IND10 = dict(drift=0.10, drift_T=5.0)
#: the sweep of DESIGN.md's "Realism anchor" and issue #30: a pilot's own variation one mechanism
#: at a time. Wander "independent" is of Ke and Kedot apart (the drift), "together" one factor
#: on both (the common wander); T is its time constant. None of these tuned a detector.
SWEEP: dict[str, Variant] = {
    v.name: v
    for v in (
        _sweep("sweep-none", "no variation within a run"),
        _sweep("sweep-ind-10-T5", "Ke and Kedot wander 10 % apart, T = 5 s", **_IND10),
        _sweep("sweep-ind-20-T2", "Ke and Kedot wander 20 % apart, T = 2 s", drift=0.20, drift_T=2.0),
        _sweep("sweep-ind-20-T10", "Ke and Kedot wander 20 % apart, T = 10 s", drift=0.20, drift_T=10.0),
        _sweep(
            "sweep-tog-20-T2", "both gains wander 20 % together, T = 2 s", common_wander=0.20, drift_T=2.0
        ),
        _sweep(
            "sweep-tog-20-T10", "both gains wander 20 % together, T = 10 s", common_wander=0.20, drift_T=10.0
        ),
        _sweep(
            "sweep-both-20-T5",
            "20 % apart and 20 % together, T = 5 s",
            drift=0.20,
            common_wander=0.20,
            drift_T=5.0,
        ),  # fmt: skip
        _sweep(
            "sweep-lapses",
            "10 % apart (T = 5 s), and lapses: 1.5 a minute, both gains down 50 % for ~1 s",
            lapse_rate=1.5,
            lapse_depth=0.5,
            **_IND10,
        ),  # fmt: skip
        _sweep("sweep-rem-tau01", "10 % apart (T = 5 s), remnant filter 0.1 s", remnant_tau=0.1, **_IND10),
        _sweep(
            "sweep-rem-tau04-o2",
            "10 % apart (T = 5 s), remnant filter 0.4 s, second order",
            remnant_tau=0.4,
            remnant_order=2,
            **_IND10,
        ),  # fmt: skip
        _sweep(
            "sweep-rem-05",
            "10 % apart (T = 5 s), remnant 5 % of the control variance",
            remnant=0.05,
            **_IND10,
        ),
        _sweep(
            "sweep-rem-35",
            "10 % apart (T = 5 s), remnant 35 % of the control variance",
            remnant=0.35,
            **_IND10,
        ),
        _sweep(
            "sweep-level-constant",
            "10 % apart (T = 5 s), the remnant's level that of H_c1 in every CE "
            "(it does not follow the adaptation)",
            remnant_level="constant",
            **_IND10,
        ),  # fmt: skip
        # training points: other values of the same mechanisms
        _sweep(
            "train-ind-15-T3", "training: Ke and Kedot wander 15 % apart, T = 3 s", drift=0.15, drift_T=3.0
        ),
        _sweep(
            "train-ind-15-T8", "training: Ke and Kedot wander 15 % apart, T = 8 s", drift=0.15, drift_T=8.0
        ),
        _sweep(
            "train-ind-18-T12", "training: Ke and Kedot wander 18 % apart, T = 12 s", drift=0.18, drift_T=12.0
        ),
        _sweep(
            "train-tog-15-T7",
            "training: both gains wander 15 % together, T = 7 s",
            common_wander=0.15,
            drift_T=7.0,
        ),  # fmt: skip
        _sweep(
            "train-lapses",
            "training: 10 % apart (T = 4 s) and lapses 1 a minute, 35 % deep",
            drift=0.10,
            drift_T=4.0,
            lapse_rate=1.0,
            lapse_depth=0.35,
        ),  # fmt: skip
        _sweep(
            "train-rem-25-o2",
            "training: 10 % apart (T = 6 s), remnant 25 % through a 0.3 s second-order filter",
            drift=0.10,
            drift_T=6.0,
            remnant=0.25,
            remnant_tau=0.3,
            remnant_order=2,
        ),
        _sweep(
            "train-rem-tau05-o2",
            "training: 10 % apart (T = 4 s), remnant 15 % through a 0.5 s second-order filter",
            drift=0.10,
            drift_T=4.0,
            remnant=0.15,
            remnant_tau=0.5,
            remnant_order=2,
        ),
        _sweep(
            "train-obs",
            "training: 10 % apart (T = 4 s), the remnant as observation noise (20 % of var(e))",
            drift=0.10,
            drift_T=4.0,
            remnant=0.20,
            remnant_at="observation",
        ),
        _sweep(
            "train-level-constant",
            "training: 12 % apart (T = 4 s), the remnant's level that of H_c1 in every CE",
            drift=0.12,
            drift_T=4.0,
            remnant_level="constant",
        ),
    )
}
assert tuple(SWEEP) == SWEEP_NAMES + SWEEP_TRAIN_NAMES


def get_variant(name: str) -> Variant:
    try:
        return VARIANTS[name] if name in VARIANTS else SWEEP[name]
    except KeyError:
        raise ValueError(
            f"unknown population variant {name!r} (choose from {', '.join(VARIANTS)}, or a sweep point: "
            f"{', '.join(SWEEP)})"
        ) from None


def population(seed: int = 0, n: int = 8, variant: str = DEFAULT_VARIANT) -> list[Subject]:
    """A seeded population of ``n`` subjects with inter-subject spread around Zaal's values.

    Spreads (log-normal unless stated; ``clean`` values, see :class:`Variant` for the others):
    Ke1 12 %, Ke2/Ke1 ratio 8 %, Kedot1 15 %, Kedot2 10 %, tau uniform 0.25-0.32 s on the 10 ms
    grid, wnm 10 %, zeta_nm 12 %, remnant fraction uniform 0.05-0.25, lag uniform 0.3-1.5 s,
    G_max uniform 1.5-4 1/s, drift uniform 3-7 %. A draw whose phase margin in TI1 or TI2 is
    below the variant's ``min_margin`` (clean: :data:`MIN_PHASE_MARGIN`) is drawn again: the
    realistic variants ask for more, so that their wander does not take a pilot past the edge.
    The same seed draws the same base values in every variant (until a redraw), so variants of
    one seed are comparable pilot by pilot.
    """
    v = get_variant(variant)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xB0B]))
    U = lambda r: float(rng.uniform(*r))  # noqa: E731
    subs: list[Subject] = []
    while len(subs) < n:
        ln = lambda s: float(np.exp(rng.normal(0.0, s)))  # noqa: E731
        Ke1 = 0.09 * ln(0.12)
        kw: dict[str, Any] = dict(
            id=len(subs) + 1,
            Ke1=Ke1,
            Ke2=Ke1 * (0.07 / 0.09) * ln(v.Ke2_spread),
            Kedot1=0.036 * ln(0.15),
            Kedot2=0.084 * ln(v.Kedot2_spread),
            tau=round(float(rng.uniform(0.25, 0.32)), 2),
            wnm=11.25 * ln(0.10),
            zeta_nm=0.35 * ln(0.12),
            remnant=U(v.remnant),
            lag=U(v.lag),
            G_max=U(v.G_max),
            drift=U(v.drift),
        )
        if not v.clean:  # drawn after the clean values, so those stay the same per seed
            kw.update(
                drift_T=U(v.drift_T),
                remnant_tau=U(v.remnant_tau),
                remnant_order=v.remnant_order,
                remnant_level=v.remnant_level,
                remnant_at=v.remnant_at,
                common_wander=U(v.common_wander),
                Ke_wander=U(v.Ke_wander),
                nms_wander=U(v.nms_wander),
                tau_wander=U(v.tau_wander),
                lapse_rate=U(v.lapse_rate),
                lapse_depth=U(v.lapse_depth),
                lapse_dur=v.lapse_dur,
                variant=v.name,
            )
        sub = Subject(**kw)
        m = margins(sub)
        if min(m["TI1"][1], m["TI2"][1]) >= max(MIN_PHASE_MARGIN, v.min_margin):
            subs.append(sub)
    return subs


def run_rng(seed: int, subject: int, condition: str, rep: int) -> np.random.Generator:
    """The random generator of one run, keyed by (seed, subject, condition, repetition)."""
    key = zlib.crc32(condition.lower().encode())
    return np.random.default_rng(np.random.SeedSequence([seed, subject, key, rep]))


def ou(rng: np.random.Generator, n: int, dt: float, T: float) -> np.ndarray:
    """Unit-variance stationary Ornstein-Uhlenbeck samples (exact discretisation, time const T)."""
    return _ou(rng.standard_normal(n), np.exp(-dt / T), None)


def _ou(w: np.ndarray, a: float, last: float | None) -> np.ndarray:
    """:func:`ou` of the unit normals ``w``: ``z[i] = a z[i-1] + sqrt(1 - a^2) w[i]``, started
    on ``z[0] = w[0]`` (``last`` None) or going on from ``last``, the sample before ``w``'s."""
    from scipy.signal import lfilter

    b = np.sqrt(1.0 - a * a)
    if last is not None:
        return lfilter([b], [1.0, -a], w, zi=[a * last])[0]
    z = np.empty(w.size)
    z[0] = w[0]
    z[1:] = lfilter([b], [1.0, -a], w[1:], zi=[a * z[0]])[0]
    return z


def remnant_unit(r1: np.ndarray, dt: float, T: float, order: int = 1) -> np.ndarray:
    """The unit-variance remnant of ``order`` first-order filters of time constant ``T`` in
    cascade, from the first one's stationary output ``r1`` (:func:`ou`): order 2 filters it
    once more, ``r2[i] = a r2[i-1] + b r1[i]`` (``a = exp(-dt / T)``, ``b = sqrt(1 - a^2)``),
    started stationary, and scales it by ``sqrt((1 - a^2) / (1 + a^2))`` (its variance is
    ``(1 + a^2) / (1 - a^2)``)."""
    return _remnant(r1, np.exp(-dt / T), order, None)[0]


def _remnant(r1: np.ndarray, a: float, order: int, last: float | None) -> tuple[np.ndarray, float | None]:
    """:func:`remnant_unit` of ``r1`` and its second filter's last state, started stationary
    (``last`` None) or going on from ``last``."""
    if order == 1:
        return r1, None
    if order != 2:
        raise ValueError(f"remnant_order must be 1 or 2, got {order}")
    from scipy.signal import lfilter

    b = np.sqrt(1.0 - a * a)
    s = np.sqrt((1.0 - a * a) / (1.0 + a * a))
    x0 = r1[0] / s if last is None else last  # a start on the stationary distribution's scale
    raw = lfilter([b], [1.0, -a], r1, zi=[a * x0])[0]
    return s * raw, float(raw[-1])


def behaviour_state_of(Kc: float, wc: float) -> int:
    """Which behaviour state fits a CE Kc / (s^2 + wc s): 1 when its break frequency lies above
    the crossover region (integrator-like there, wc > 1 rad/s), else 2 (double-integrator-like)."""
    return 1 if wc > 1.0 else 2


WANDER_CLIP = 2.0  # [sigma] the realistic variants' wander stays within this


class TruthStream:
    """One run's truth traces a chunk at a time: :meth:`chunks` yields ``(a, b, params,
    remnant_unit)`` for each sample range of ``bounds`` in turn (``[(0, N)]``: the whole flight),
    with exactly the values the whole flight's traces have there, so a long flight never holds
    them whole. ``params`` has Ke, Kedot, wnm, zeta_nm over the chunk, tau (a number, or a trace
    when the delay wanders), tau_max and observe; ``frac`` is the remnant fraction asked for.

    ``initial``: the parameters at the start (default: behaviour state 1); ``changes``: ``(M,
    G, params)`` for each change of the vehicle, at ``M`` [s from the run start] with CE rate
    ``G`` (None: as fast as the pilot can), to ``params``. The pilot follows each on its own
    sigmoid, ``lag`` after ``M`` at rate ``min(G, G_max)``, from where the one before took it.

    The random streams are drawn from ``rng`` once, in the order and the lengths the whole
    flight draws them (the gain drifts, the remnant, each wander on, then the lapses), the
    generator's state saved at the start of each stream's every chunk; a chunk replays its
    stretch of each stream from there, and each filter (an Ornstein-Uhlenbeck stream, the
    second-order remnant) carries its state from one chunk to the next."""

    def __init__(self, subject: Subject, dt: float, N: int, rng: np.random.Generator, bounds, *,
                 initial: dict | None = None, changes=(), adapt: bool = True, remnant: float | None = None,
                 drift: bool = True):  # fmt: skip
        sub = self.sub = subject
        self.dt, self.N, self.bounds = float(dt), int(N), [(int(a), int(b)) for a, b in bounds]
        self.s1 = subject.state(1) if initial is None else dict(initial)
        # each change from the state before it: s1 + sum (s_j - s_(j-1)) w_j, summed one change
        # at a time (an hour's flight has dozens of changes: their weights are never all held)
        self.steps: list[tuple[float, float, dict, dict]] = []
        prev = self.s1
        for M, G, after in changes:
            if adapt and after != prev:
                Gp = min(G if G is not None else np.inf, subject.G_max)
                self.steps.append((Gp, M + subject.lag, prev, after))
                prev = after
        self.drift = drift
        T = sub.drift_T
        plan = [("z_ke", T), ("z_kd", T), ("r", sub.remnant_tau)]
        if drift:
            plan += [("common", T)] if sub.common_wander > 0 else []
            plan += [("ke", T)] if sub.Ke_wander > 0 else []
            plan += [("wnm", T), ("zeta", T)] if sub.nms_wander > 0 else []
            plan += [("tau", 2.0 * T)] if sub.tau_wander > 0 else []
        self.plan = plan
        self.states: dict[str, list] = {name: [] for name, _ in plan}
        for name, _ in plan:
            for a, b in self.bounds:
                self.states[name].append(rng.bit_generator.state)
                rng.standard_normal(b - a)
        self.lapses = None
        if drift and sub.lapse_rate > 0 and sub.lapse_depth > 0:
            # Ke's lapses, then Kedot's: each gain has lapses of its own (drawn apart since the
            # populations were calibrated; "both gains together" would change every lapsing pilot)
            self.lapses = (lapse_events(rng, N, dt, sub), lapse_events(rng, N, dt, sub))
        self._rng = np.random.Generator(copy.deepcopy(rng.bit_generator))
        self.observe = sub.remnant_at == "observation"
        self.frac = sub.remnant if remnant is None else remnant
        wanders = drift and sub.tau_wander > 0  # the delay's wander is clipped: its bound
        self.tau_max = (
            max(0.1, sub.tau + np.rint(sub.tau_wander * WANDER_CLIP / dt) * dt) if wanders else sub.tau
        )

    def _draw(self, name: str, j: int, n: int) -> np.ndarray:
        self._rng.bit_generator.state = self.states[name][j]
        return self._rng.standard_normal(n)

    def chunks(self):
        """``(a, b, params, remnant_unit)`` per chunk, in order (each call starts again)."""
        sub, dt = self.sub, self.dt
        last: dict[str, float | None] = {name: None for name, _ in self.plan}  # each filter's state
        last["r2"] = None
        for j, (a, b) in enumerate(self.bounds):
            z = {}
            for name, T in self.plan:
                z[name] = _ou(self._draw(name, j, b - a), np.exp(-dt / T), last[name])
                last[name] = float(z[name][-1])
            r, last["r2"] = _remnant(z["r"], np.exp(-dt / sub.remnant_tau), sub.remnant_order, last["r2"])
            t = np.arange(a, b) * dt
            params: dict[str, Any] = {}
            for Gp, c0, prev, after in self.steps:
                w = expit(Gp * (t - c0))
                base = params or prev
                params = {k: base[k] + (after[k] - prev[k]) * w for k in self.s1}
            if not params:
                params = {k: np.full(b - a, float(self.s1[k])) for k in self.s1}
            params["tau"] = sub.tau
            if self.drift:
                lapse = None if self.lapses is None else tuple(lapse_gain(t, ev, sub) for ev in self.lapses)
                _wander(params, sub, z, dt, lapse)
            params["observe"] = self.observe
            params["tau_max"] = self.tau_max
            yield a, b, params, r


def _wander(params: dict, sub: Subject, z: dict, dt: float, lapse) -> None:
    """The pilot's within-run variation, in place: gain drift (independent for Ke and Kedot, and
    a common part), neuromuscular and delay wander, lapses (``lapse``: Ke's and Kedot's
    factors), from the unit OU streams ``z`` (see :class:`Variant`)."""
    clip = lambda x: np.clip(x, -WANDER_CLIP, WANDER_CLIP)  # noqa: E731
    if sub.drift > 0:
        zk, zd = z["z_ke"], z["z_kd"]
        if sub.variant != "clean":  # bounded: a pilot does not wander past the edge of control
            zk, zd = clip(zk), clip(zd)
        params["Ke"] = params["Ke"] * np.exp(sub.drift * zk)
        params["Kedot"] = params["Kedot"] * np.exp(sub.drift * zd)
    if sub.common_wander > 0:
        g = np.exp(sub.common_wander * clip(z["common"]))
        params["Ke"], params["Kedot"] = params["Ke"] * g, params["Kedot"] * g
    if sub.Ke_wander > 0:
        params["Ke"] = params["Ke"] * np.exp(sub.Ke_wander * clip(z["ke"]))
    if sub.nms_wander > 0:
        params["wnm"] = params["wnm"] * np.exp(sub.nms_wander * clip(z["wnm"]))
        params["zeta_nm"] = params["zeta_nm"] * np.exp(sub.nms_wander * clip(z["zeta"]))
    if sub.tau_wander > 0:  # on the sample grid, never below 0.1 s
        params["tau"] = np.maximum(0.1, sub.tau + np.rint(sub.tau_wander * clip(z["tau"]) / dt) * dt)
    if lapse is not None:
        params["Ke"], params["Kedot"] = params["Ke"] * lapse[0], params["Kedot"] * lapse[1]


def lapse_events(rng: np.random.Generator, N: int, dt: float, sub: Subject) -> tuple[np.ndarray, np.ndarray]:
    """The lapses of a flight of ``N`` samples: their starts and durations [s] (a Poisson process
    of ``lapse_rate`` per minute, exponential durations of mean ``lapse_dur`` clipped to 0.3-4 s)."""
    T = N * dt
    k = rng.poisson(sub.lapse_rate * T / 60.0)
    starts = rng.uniform(0.0, T, k)
    durs = np.clip(rng.exponential(sub.lapse_dur, k), 0.3, 4.0)
    return starts, durs


def lapse_gain(t: np.ndarray, events, sub: Subject) -> np.ndarray:
    """Multiplier of both gains at times ``t``: 1, dropping to ``1 - lapse_depth`` during each
    lapse of ``events`` (:func:`lapse_events`), with raised-cosine edges of 0.2 s."""
    g = np.ones(t.size)
    edge = 0.2
    for t0, d in zip(*events):
        x = np.clip(np.minimum(t - t0, t0 + d - t) / edge, 0.0, 1.0)  # 0 outside, 1 inside
        g *= 1.0 - sub.lapse_depth * 0.5 * (1.0 - np.cos(np.pi * x))
    return g


def stack_truth(items: list[tuple[dict, np.ndarray]], dt: float) -> PilotTruth:
    """Build a batch :class:`PilotTruth` (Kn = 0, set later by the runner) from per-run traces."""
    g = lambda k: np.stack([np.broadcast_to(p[k], r.shape) for p, r in items]).astype(float)  # noqa: E731
    wander = any(np.ndim(p["tau"]) for p, _ in items)  # a delay that varies within a run
    observe = np.array([bool(p.get("observe", False)) for p, _ in items])
    return PilotTruth(
        Ke=g("Ke"),
        Kedot=g("Kedot"),
        wnm=g("wnm"),
        zeta_nm=g("zeta_nm"),
        tau=g("tau") if wander else np.array([p["tau"] for p, _ in items], dtype=float),
        dt=dt,
        remnant_unit=np.stack([r for _, r in items]),
        Kn=np.zeros(len(items)),
        observe=observe if observe.any() else None,
        tau_max=np.array([p.get("tau_max", np.max(p["tau"])) for p, _ in items], dtype=float),
    )


def pick_subject(subject: int, seed: int, variant: str = DEFAULT_VARIANT) -> Subject:
    """Subject 0 is Zaal's nominal operator; 1-8 come from the seeded population ``variant``."""
    if subject == 0:
        return nominal_subject(0)
    subs = population(seed, variant=variant)
    if not 1 <= subject <= len(subs):
        raise ValueError(f"--subject must be 0 (nominal) or 1..{len(subs)}, got {subject}")
    return subs[subject - 1]
