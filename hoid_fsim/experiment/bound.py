"""The information limit of every change of a scenario, for the simulated pilots that fly it:
``hoid-fsim bound``.

For each change, with each pilot's exact nominal models before and after (the behaviour state
of the vehicle before and after, no wander; :mod:`hoid_fsim.detect.limit` holds the
numerics), it gives the Kullback-Leibler rate ``I`` of the pilot's post-change model against
the pre-change one, on post-change data, and Lai's bound on the mean detection delay at one
false alarm per hour, ``ln(3600 / dt) / I``.

The data model is the one the simulator flies (:mod:`hoid_fsim.pilot.model`,
:mod:`hoid_fsim.plant.native`), sample by sample:

- the controlled element, the exact zero-order hold of ``Kc / (s^2 + wc s)`` (state ``[y, y']``);
- the pilot ``u = [Ke, Kedot] x + n`` with ``x[i+1] = Ad x[i] + Bd (e[i - d] (+ n))``, the NMS's
  exact ZOH, ``d = tau / dt``;
- the remnant ``n = Kn r``, ``r`` unit-variance first-order noise of time constant ``T_n``
  (``r[i] = a r[i-1] + sqrt(1 - a^2) w[i]``), added to the stick or, for an observation remnant,
  to the error the pilot perceives.

Conditional on the error ``e`` the pilot's stick has the innovations of
``u - H_p e = N w``; the models differ in ``H_p`` and ``N``. In the closed loop of the
post-change vehicle ``H_c`` the stick is ``u = T f + S N w`` with ``S = 1 / (1 + H_c H_p)``,
``T = S H_p``, and the KL rate of the two models' conditional densities equals that of these
two Gaussian processes (``u`` and ``f`` determine ``e``): :func:`information` evaluates it from
their spectra ``Phi = |S N|^2`` (Whittle) and the forcing lines (``T1 - T0``).
:func:`information_mc` measures it again, as the mean log-likelihood ratio of the two models'
innovations on post-change data from the simulator's own closed loop.

The remnant's level is given twice: as the simulator sets it (a share of the stick's variance
in each behaviour state, which therefore changes with the adaptation; ``as simulated``), and
held at its pre-change level (``equal level``: only the pilot's dynamics carry the change).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from ..detect.limit import (
    HOUR,
    innovations,
    lai_delay,
    line_rate,
    mean_llr,
    midpoint_grid,
    whitening_filter,
    whittle_rate,
)
from ..lti import nms_zoh
from ..pilot.population import Subject, behaviour_state_of
from ..pilot.remnant import REMNANT_CLIP
from ..plant.native import ce_zoh_gains
from ..task.forcing import Forcing

#: frequency grid of the Whittle integral (midpoints of (0, pi))
GRID = 1 << 15


@dataclass(frozen=True)
class PilotModel:
    """One behaviour state of a simulated pilot as the simulator flies it (constant)."""

    Ke: float
    Kedot: float
    wnm: float
    zeta_nm: float
    tau: float  # [s], a multiple of dt
    Kn: float  # remnant gain
    remnant_tau: float  # [s]
    observe: bool = False  # the remnant enters at the perceived error, not the stick

    def with_kn(self, Kn: float) -> PilotModel:
        return replace(self, Kn=float(Kn))


def _z(w: np.ndarray) -> np.ndarray:
    return np.exp(1j * np.asarray(w))


def ce_response(w, Kc: float, wc: float, dt: float) -> np.ndarray:
    """``y / u`` of the controlled element's exact ZOH step at ``w`` [rad per sample]."""
    E, g1, g2 = (float(x) for x in ce_zoh_gains(wc, dt))
    z = _z(w)
    # y[k+1] = y + g1 y' + Kc g2 u ;  y'[k+1] = E y' + Kc g1 u
    yd = Kc * g1 / (z - E)
    return (g1 * yd + Kc * g2) / (z - 1.0)


def nms_response(w, m: PilotModel, dt: float) -> np.ndarray:
    """``[Ke, Kedot] (zI - Ad)^-1 Bd``: the pilot's lead and NMS, without the delay."""
    Ad, Bd = nms_zoh(m.wnm, m.zeta_nm, dt)
    z = _z(w)
    a, b, c, d = Ad[0, 0], Ad[0, 1], Ad[1, 0], Ad[1, 1]
    det = (z - a) * (z - d) - b * c
    x0 = ((z - d) * Bd[0] + b * Bd[1]) / det
    x1 = (c * Bd[0] + (z - a) * Bd[1]) / det
    return m.Ke * x0 + m.Kedot * x1


def pilot_response(w, m: PilotModel, dt: float) -> np.ndarray:
    """``H_p``: ``u / e`` of the noise-free pilot."""
    d = int(round(m.tau / dt))
    return nms_response(w, m, dt) * _z(w) ** (-d)


def remnant_response(w, m: PilotModel, dt: float) -> np.ndarray:
    """``N``: the stick's response to the unit white noise behind the remnant."""
    a = np.exp(-dt / m.remnant_tau)
    r = m.Kn * np.sqrt(1.0 - a * a) / (1.0 - a / _z(w))
    return r * nms_response(w, m, dt) if m.observe else r


@dataclass
class Loop:
    """One pilot model in one vehicle's closed loop, at frequencies ``w`` [rad per sample]."""

    S: np.ndarray  # sensitivity 1 / (1 + H_c H_p)
    T: np.ndarray  # f -> u
    N: np.ndarray  # w -> u (the stochastic part): S times the remnant's response
    Hc: np.ndarray

    @property
    def phi(self) -> np.ndarray:
        """The spectrum of the stick's stochastic part."""
        return np.abs(self.N) ** 2


def closed_loop(w, m: PilotModel, Kc: float, wc: float, dt: float) -> Loop:
    Hc = ce_response(w, Kc, wc, dt)
    S = 1.0 / (1.0 + Hc * pilot_response(w, m, dt))
    return Loop(S, S * pilot_response(w, m, dt), S * remnant_response(w, m, dt), Hc)


def remnant_gain(m: PilotModel, frac: float, Kc: float, wc: float, forcing: Forcing, dt: float) -> float:
    """The remnant gain that makes the remnant ``frac`` of the stick's variance (of the error's
    for an observation remnant) in this loop, in closed form (steady state): ``var = P_f + Kn^2
    P_n``; clipped as the simulator clips it (:data:`~hoid_fsim.pilot.remnant.REMNANT_CLIP`)."""
    if frac <= 0:
        return 0.0
    unit = m.with_kn(1.0)
    w = midpoint_grid(GRID)
    wl = forcing.omega * dt
    cl, lines = closed_loop(w, unit, Kc, wc, dt), closed_loop(wl, unit, Kc, wc, dt)
    A = forcing.amplitude
    if m.observe:  # e = S f - H_c S N w
        P_f = float(np.sum(A**2 / 2 * np.abs(lines.S) ** 2))
        P_n = float(np.mean(np.abs(cl.Hc * cl.N) ** 2))
    else:
        P_f = float(np.sum(A**2 / 2 * np.abs(lines.T) ** 2))
        P_n = float(np.mean(cl.phi))
    frac = min(frac, REMNANT_CLIP / P_n)  # var(r) = 1: the most the loop can reach is 1 / P_n
    return float(np.sqrt(frac * P_f / (1.0 - frac * P_n)))


def information(pre: PilotModel, post: PilotModel, Kc: float, wc: float, forcing: Forcing, dt: float) -> dict:
    """The KL rate [nats per sample] of ``post`` against ``pre`` in the post-change vehicle
    ``Kc / (s^2 + wc s)``, from spectra: ``whittle`` (the stochastic part) + ``lines`` (the
    forcing function)."""
    w = midpoint_grid(GRID)
    c1, c0 = closed_loop(w, post, Kc, wc, dt), closed_loop(w, pre, Kc, wc, dt)
    wl = forcing.omega * dt
    l1, l0 = closed_loop(wl, post, Kc, wc, dt), closed_loop(wl, pre, Kc, wc, dt)
    stoch = whittle_rate(c1.phi, c0.phi)
    lines = line_rate(forcing.amplitude, l1.T, l0.T, l0.phi)
    return {"rate": stoch + lines, "whittle": stoch, "lines": lines}


def information_mc(
    pre: PilotModel,
    post: PilotModel,
    Kc: float,
    wc: float,
    forcing: Forcing,
    dt: float,
    seconds: float = 300.0,
    burn: float = 20.0,
    seed: int = 0,
) -> float:
    """The same rate measured: the mean log-likelihood ratio per sample of the two models'
    conditional innovations on ``seconds`` of post-change flight from the simulator's own loop
    (:func:`hoid_fsim.sim.loop.loop`, :class:`~hoid_fsim.pilot.model.SimulatedPilot`), after
    ``burn`` s of settling."""
    from ..pilot.model import PilotTruth, SimulatedPilot
    from ..pilot.population import ou
    from ..plant.native import NativeCE
    from ..sim.loop import loop

    N = int(round(seconds / dt))
    rng = np.random.default_rng(seed)
    r = ou(rng, N, dt, post.remnant_tau)

    def truth(m: PilotModel, Kn: float) -> PilotTruth:
        full = lambda v: np.full((1, N), float(v))  # noqa: E731
        obs = np.array([m.observe]) if m.observe else None
        return PilotTruth(full(m.Ke), full(m.Kedot), full(m.wnm), full(m.zeta_nm), np.array([m.tau]), dt,
                          r[None, :], np.array([Kn]), obs)  # fmt: skip

    t = np.arange(N) * dt
    f = forcing(t)[None, :]
    e, u, _ = loop(
        NativeCE(1, dt), SimulatedPilot(truth(post, post.Kn)), f, np.full((1, N), Kc), np.full((1, N), wc)
    )
    nfft = 1 << int(np.ceil(np.log2(4 * N)))
    wf = 2 * np.pi * np.arange(nfft) / nfft
    k0 = int(round(burn / dt))
    parts = []
    for m in (post, pre):
        det = SimulatedPilot(truth(m, 0.0), remnant=False)
        up = np.array([det.act(i, e[:, i])[0] for i in range(N)])  # the model's own answer to e
        g, s2 = whitening_filter(np.abs(remnant_response(wf, m, dt)) ** 2)
        parts.append((innovations(u[0] - up, g)[k0:], s2))
    (e1, s1), (e0, s0) = parts
    return mean_llr(e1, s1, e0, s0)


@dataclass
class ChangeBound:
    """The information limit of one change for one pilot."""

    subject: int
    change: int  # its index in the scenario
    t: float  # [s from run start] the vehicle's change
    direction: str  # e.g. "H_c1 -> H_c2"
    rate: float  # [nats / sample] as simulated (the remnant's level follows the adaptation)
    rate_equal: float  # with the remnant held at its pre-change level
    whittle: float
    lines: float
    delay: float  # [s] Lai's bound at 1 false alarm per hour, as simulated
    delay_equal: float  # the same with the remnant's level held equal
    rate_mc: float | None = None  # the rate measured on simulated post-change data
    rate_equal_mc: float | None = None

    def asdict(self) -> dict:
        return asdict(self)


def pilot_model(sub: Subject, state: dict, Kn: float) -> PilotModel:
    return PilotModel(
        Ke=float(state["Ke"]),
        Kedot=float(state["Kedot"]),
        wnm=float(state["wnm"]),
        zeta_nm=float(state["zeta_nm"]),
        tau=float(sub.tau),
        Kn=float(Kn),
        remnant_tau=float(sub.remnant_tau),
        observe=sub.remnant_at == "observation",
    )


def ce_changes(sc) -> list[tuple[float, tuple[float, float], tuple[float, float]]]:
    """``(t [s from run start], (Kc, wc) before, (Kc, wc) after)`` of each change of a CE
    scenario's vehicle."""
    if sc.ce is None:
        raise ValueError(
            f"{sc.name}: the bound of an airframe scenario needs a linear model of the aircraft "
            "(not available yet); CE scenarios only"
        )
    states = sc.ce.states()
    return [(t, a, b) for t, a, b in zip(sc.transitions_abs, states[:-1], states[1:]) if a != b]


def scenario_bounds(
    sc, subjects: list[Subject], mc: bool = False, per_hour: float = 1.0
) -> list[ChangeBound]:
    """:class:`ChangeBound` of every change of scenario ``sc`` for every subject (``mc``: also
    measured on simulated post-change data, about 2 s per change and pilot)."""
    dt = sc.dt
    out = []
    for sub in subjects:
        done: dict[tuple, ChangeBound] = {}  # the same vehicles again: the same nominal models
        for k, (t, before, after) in enumerate(ce_changes(sc)):
            if (before, after) in done:
                out.append(replace(done[before, after], change=k, t=float(t)))
                continue
            s0 = sub.state(behaviour_state_of(*before))
            s1 = sub.state(behaviour_state_of(*after))
            kn0 = remnant_gain(pilot_model(sub, s0, 1.0), sub.remnant, *before, sc.forcing, dt)
            kn1 = remnant_gain(pilot_model(sub, s1, 1.0), sub.remnant, *after, sc.forcing, dt)
            pre = pilot_model(sub, s0, kn0)
            post, post_eq = pilot_model(sub, s1, kn1), pilot_model(sub, s1, kn0)
            sim = information(pre, post, *after, sc.forcing, dt)
            eq = information(pre, post_eq, *after, sc.forcing, dt)
            name = lambda kc_wc: f"H_c{behaviour_state_of(*kc_wc)}"  # noqa: E731
            b = ChangeBound(
                subject=sub.id,
                change=k,
                t=float(t),
                direction=f"{name(before)} -> {name(after)}",
                rate=sim["rate"],
                rate_equal=eq["rate"],
                whittle=sim["whittle"],
                lines=sim["lines"],
                delay=lai_delay(sim["rate"], dt, per_hour),
                delay_equal=lai_delay(eq["rate"], dt, per_hour),
            )
            if mc:
                b.rate_mc = information_mc(pre, post, *after, sc.forcing, dt, seed=1000 * sub.id + k)
                b.rate_equal_mc = information_mc(pre, post_eq, *after, sc.forcing, dt, seed=1000 * sub.id + k)
            done[before, after] = b
            out.append(b)
    return out


def summarize(bounds: list[ChangeBound]) -> dict:
    """Median and worst Lai bound per direction, as simulated and with the remnant's level
    held equal."""
    out: dict = {}
    for d in sorted({b.direction for b in bounds}):
        bs = [b for b in bounds if b.direction == d]
        dl = np.array([b.delay for b in bs])
        de = np.array([b.delay_equal for b in bs])
        out[d] = {
            "n": len(bs),
            "delay_median": float(np.median(dl)),
            "delay_worst": float(np.max(dl)),
            "delay_equal_median": float(np.median(de)),
            "delay_equal_worst": float(np.max(de)),
        }
    return out


def per_hour_gamma(dt: float, per_hour: float = 1.0) -> float:
    """The mean time between false alarms [samples] of ``per_hour`` alarms an hour."""
    return HOUR / (per_hour * dt)
