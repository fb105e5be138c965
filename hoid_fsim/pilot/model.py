"""The simulated human operator (seed paper Eqs. 3-5) as a per-sample stepper with ground truth.

    H_p(s, t) = (Ke(t) + Kedot(t) s) e^(-s tau) H_nm(s, t),
    H_nm(s, t) = wnm^2 / (s^2 + 2 zeta_nm wnm s + wnm^2)

plus remnant: white noise through Kn / (T_n s + 1) (T_n = 0.2 s unless a population variant says
otherwise), added to the control output (McRuer's remnant) or, for a pilot whose ``observe`` flag
is set, to the error the pilot perceives (an observation noise, Levison, Baron & Kleinman 1969).

Discrete implementation (100 Hz). The pilot sees the display error ``e`` held over each sample
(zero-order hold) and delayed by ``d = tau / dt`` samples. The NMS state ``x = [v, dv/dt]`` is
stepped exactly (ZOH) and the output is ``u = Ke v + Kedot dv/dt + n``. Hence ``u[i]`` depends on
``e[i - d - 1], e[i - d - 2], ...``: in ARX terms (Eq. 8) the time-invariant, noise-free pilot is
*exactly* an ARX(2,2) model with ``nk = d + 1``, i.e. a continuous delay ``tau = (nk - 1) dt``
(see :mod:`hoid_fsim.ident.d2c`). Parameters may vary per sample; the pilot is then a linear
time-varying system, which the runner uses to scale the remnant exactly by superposition.

Crossover regression (:class:`Regression`, on the airframe). A real pilot whose loop starts to
oscillate backs off: McRuer & Jex (1967) measured that operators lower their crossover frequency
when the effective delay or the vehicle's phase loss grows, rather than fly near instability.
The simulated pilot does the same online: when the short-term RMS of the error above 3 rad/s
grows beyond a multiple of the level it is used to (learned in flight, and anchored to what the
task's forcing function alone shows there), it scales Ke and Kedot down together (a lower
crossover at the same lead), and recovers slowly when the oscillation is gone. The factor is
written into the truth traces as it is applied, so ``Ke`` and ``Kedot`` are the gains the pilot
flew; the gains before it are kept (``PilotTruth.nominal``), so that the same truth flown again
(a station's next run) starts from them.

A human at a stick implements the same :meth:`act` interface: display error in, stick out.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import lfilter

from ..lti import nms_zoh


@dataclass(frozen=True)
class Regression:
    """The pilot's crossover regression: a gain factor ``g`` in ``[g_min, 1]`` on Ke and Kedot.

    Per sample, with ``h`` the perceived error high-passed at ``w_high`` (a loop's oscillation
    lies above the forcing function's band; a large error below it means the vehicle changed, and
    lower gains would only make it larger):

    - ``s`` and ``l``, exponential means of ``h^2`` with time constants ``T_short`` (what the pilot
      sees now) and ``T_long`` (what it is used to; a sample enters ``l`` clipped at ``ratio^2 l``,
      so an oscillation does not become the norm), both running averages over their first ``T``;
    - ``l`` (a mean square) at most ``anchor`` times ``task_level``, the mean square of ``h`` of
      the forcing function alone (:func:`highpass_level`; one per run of the batch): above
      crossover a loop in control barely follows the target, so its error there is the target's
      own motion (on the c172 its 10 s mean squares lie at 0.9-1.2 times it, training seed 11),
      and a loop that oscillates from the first second does not teach the pilot that the
      oscillation is the norm (``task_level`` None, or 0 for a run with no forcing: no anchor);
    - ``r = sqrt(s / l)``; the target is 1 while ``r <= ratio``, else ``max(g_min, ratio / r)``;
    - ``g`` follows the target down with time constant ``T_down`` and up with ``T_up``.
    """

    w_high: float = 3.0  # [rad/s]
    T_short: float = 1.0  # [s]
    T_long: float = 30.0  # [s]
    ratio: float = 2.0
    T_down: float = 0.5  # [s]
    T_up: float = 10.0  # [s]
    g_min: float = 0.3
    anchor: float = 2.0  # above the 10 s means' 90th percentiles of pilots in control (1.2-1.7, seed 11)
    task_level: tuple[float, ...] | None = None  # [e^2] each run's task's own h^2 (set by the loop)

    def __post_init__(self):
        keys = ("w_high", "T_short", "T_long", "T_down", "T_up", "ratio", "anchor")
        bad = [k for k in keys if not getattr(self, k) > 0]
        if self.task_level is not None:
            lv = tuple(float(x) for x in np.atleast_1d(np.asarray(self.task_level, float)))
            object.__setattr__(self, "task_level", lv)  # a tuple: the rule stays hashable
            if not (len(lv) and all(np.isfinite(x) and x >= 0 for x in lv)):
                bad.append("task_level")
        if bad or not 0 < self.g_min <= 1 or not self.ratio >= 1:
            raise ValueError(
                "Regression: times, ratio and anchor must be > 0 (ratio >= 1), task_level finite and "
                f">= 0, 0 < g_min <= 1: {self}"
            )

    @property
    def l_max(self) -> float | np.ndarray:
        """The most the level each pilot is used to may be (per run, or inf: no anchor)."""
        if self.task_level is None:
            return np.inf
        lv = np.asarray(self.task_level)
        return np.where(lv > 0, self.anchor * lv, np.inf)

    def take(self, idx) -> Regression:
        """The rule of a sub-batch (rows ``idx``): its runs' task levels."""
        if self.task_level is None:
            return self
        return replace(self, task_level=tuple(np.asarray(self.task_level)[np.atleast_1d(idx)]))


def highpass(x: np.ndarray, dt: float, w_high: float) -> np.ndarray:
    """``x`` through :class:`Regression`'s high-pass ``s / (s + w_high)`` (backward Euler, as the
    pilot filters its error), from rest."""
    a = 1.0 / (1.0 + w_high * dt)
    return lfilter([a, -a], [1.0, -a], np.asarray(x, float))


def highpass_level(x: np.ndarray, dt: float, w_high: float) -> float:
    """The mean square of :func:`highpass` of ``x`` over the whole of ``x``."""
    return float(np.mean(highpass(x, dt, w_high) ** 2))


class _Regressing:
    """The state of :class:`Regression` for ``n`` pilots (numerics of :class:`SimulatedPilot`)."""

    def __init__(self, rule: Regression, n: int, dt: float):
        self.rule, self.dt = rule, dt
        self.a = 1.0 / (1.0 + rule.w_high * dt)  # backward-Euler high-pass s / (s + w_high)
        self.l_max = rule.l_max
        if np.ndim(self.l_max) and np.size(self.l_max) != n:
            raise ValueError(f"Regression: {np.size(self.l_max)} task levels for {n} pilots")
        self.e_prev = np.zeros(n)
        self.h = np.zeros(n)
        self.s = np.zeros(n)
        self.l = np.zeros(n)
        self.g = np.ones(n)
        self.lowest = np.ones(n)

    def update(self, i: int, e: np.ndarray) -> np.ndarray:
        """The factor for sample ``i`` after perceiving ``e`` (n,)."""
        r, dt = self.rule, self.dt
        e = np.where(np.isfinite(e), e, self.e_prev)
        if i == 0:  # the high-pass starts from the first error: a flight's start is not a jump
            self.e_prev = e
        self.h = self.a * (self.h + e - self.e_prev)
        self.e_prev = e
        e2 = self.h**2
        self.s += max(dt / r.T_short, 1.0 / (i + 1)) * (e2 - self.s)
        clip = np.where(self.l > 0, r.ratio**2 * self.l, e2)  # until l has a value, e2 enters whole
        self.l += max(dt / r.T_long, 1.0 / (i + 1)) * (np.minimum(e2, clip) - self.l)
        np.minimum(self.l, self.l_max, out=self.l)
        ratio = np.sqrt(self.s / np.maximum(self.l, 1e-300))
        target = np.where(ratio > r.ratio, np.maximum(r.g_min, r.ratio / np.maximum(ratio, 1e-300)), 1.0)
        rate = np.where(target < self.g, dt / r.T_down, dt / r.T_up)
        self.g += np.minimum(rate, 1.0) * (target - self.g)
        np.minimum(self.lowest, self.g, out=self.lowest)
        return self.g


@dataclass
class PilotTruth:
    """Ground truth of a batch of ``n`` simulated pilots over ``N`` samples.

    Ke, Kedot, wnm, zeta_nm: arrays (n, N); tau: (n,) [s], a multiple of dt, or (n, N) when the
    delay wanders within the run; remnant_unit: (n, N) unit-variance remnant (before the gain Kn);
    Kn: (n,) remnant gain, or (n, N) when it changes over the run (a time-varying CE: one gain per
    phase); observe: (n,) bool, the remnant enters at the perceived error instead of the output
    (None: at the output for every pilot).
    """

    Ke: np.ndarray
    Kedot: np.ndarray
    wnm: np.ndarray
    zeta_nm: np.ndarray
    tau: np.ndarray
    dt: float
    remnant_unit: np.ndarray
    Kn: np.ndarray
    observe: np.ndarray | None = None
    regression: Regression | None = None
    nominal: tuple[np.ndarray, np.ndarray] | None = None  # (Ke, Kedot) before the regression
    tau_max: np.ndarray | None = None  # (n,) [s] the longest delay of the whole flight (a chunk's truth)

    @property
    def n(self) -> int:
        return self.Ke.shape[0]

    @property
    def d(self) -> np.ndarray:
        """Pure delay in samples, tau / dt: (n,), or (n, N) when it varies within the run."""
        return np.rint(self.tau / self.dt).astype(int)

    def tau_at(self, i: int) -> np.ndarray:
        """The delay [s] of every pilot at sample ``i``."""
        return self.tau if self.tau.ndim == 1 else self.tau[:, i]

    def tau_trace(self, N: int) -> np.ndarray:
        """The delay [s] as (n, N) traces."""
        return np.broadcast_to(self.tau if self.tau.ndim == 2 else self.tau[:, None], (self.n, N))

    def span(self, a: int, b: int) -> PilotTruth:
        """Samples ``a`` to ``b`` of every run (views: a chunk of a long flight)."""
        cut = lambda x: x if x.ndim == 1 else x[:, a:b]  # noqa: E731
        return PilotTruth(
            self.Ke[:, a:b],
            self.Kedot[:, a:b],
            self.wnm[:, a:b],
            self.zeta_nm[:, a:b],
            cut(self.tau),
            self.dt,
            self.remnant_unit[:, a:b],
            cut(self.Kn),
            self.observe,
            self.regression,
            None if self.nominal is None else (self.nominal[0][:, a:b], self.nominal[1][:, a:b]),
            self.tau_max,
        )

    def take(self, idx) -> PilotTruth:
        """A sub-batch (rows ``idx``)."""
        idx = np.atleast_1d(idx)
        return PilotTruth(
            self.Ke[idx],
            self.Kedot[idx],
            self.wnm[idx],
            self.zeta_nm[idx],
            self.tau[idx],
            self.dt,
            self.remnant_unit[idx],
            self.Kn[idx],
            None if self.observe is None else self.observe[idx],
            None if self.regression is None else self.regression.take(idx),
            None if self.nominal is None else (self.nominal[0][idx], self.nominal[1][idx]),
            None if self.tau_max is None else self.tau_max[idx],
        )


class SimulatedPilot:
    """Batch of simulated pilots stepping one sample at a time.

    >>> import numpy as np
    >>> N = 400
    >>> truth = PilotTruth(*(np.full((1, N), v) for v in (0.09, 0.036, 11.25, 0.35)),
    ...                    tau=np.array([0.28]), dt=0.01, remnant_unit=np.zeros((1, N)),
    ...                    Kn=np.zeros(1))
    >>> p = SimulatedPilot(truth)
    >>> u = [float(p.act(i, np.ones(1))[0]) for i in range(N)]
    >>> u[28] == 0.0 and u[29] > 0.0     # the step reaches the output after d + 1 = 29 samples
    True
    >>> round(u[-1], 4)                  # static gain Ke
    0.09
    """

    def __init__(self, truth: PilotTruth, remnant: bool = True):
        self.remnant = remnant
        n = truth.n
        self.L = 1
        self.buf = np.zeros((n, self.L))
        self.x = np.zeros((n, 2))
        self.rows = np.arange(n)
        rule = truth.regression
        self.regressing = None if rule is None else _Regressing(rule, n, truth.dt)
        self.feed(truth, 0)

    def feed(self, truth: PilotTruth, start: int) -> None:
        """Go on with the traces of ``truth``, whose first column is sample ``start`` (a long
        flight's next chunk; the pilot's state, its delay line and its regression carry on)."""
        self.truth, self.start = truth, int(start)
        self.d = truth.d
        if np.any(self.d < 0):
            raise ValueError("pilot delay must be >= 0")
        longest = self.d.max() if truth.tau_max is None else np.rint(truth.tau_max / truth.dt).max()
        L = int(max(self.d.max(), longest)) + 1
        if L > self.L:  # the delay line holds the flight's longest delay (tau_max) from the start
            if start > 0:
                raise ValueError(
                    f"the pilot's delay grows to {L - 1} samples at sample {start}, beyond its "
                    f"delay line of {self.L - 1}: give the truth its flight's tau_max"
                )
            self.buf, self.L = np.zeros((truth.n, L)), L
        obs = truth.observe
        self.observe = None if obs is None or not np.any(obs) else np.asarray(obs, bool)
        w, z = truth.wnm, truth.zeta_nm
        self.nms_varies = bool(np.any(w != w[:, :1]) or np.any(z != z[:, :1]))
        if not self.nms_varies:
            self.Ad, self.Bd = nms_zoh(w[:, 0], z[:, 0], truth.dt)
        if truth.regression is not None and truth.nominal is None:  # kept once: a second flight
            truth.nominal = (truth.Ke.copy(), truth.Kedot.copy())  # starts from them

    def act(self, i: int, e: np.ndarray) -> np.ndarray:
        """Observe display error ``e[i]`` (one per pilot) and return the stick output ``u[i]``."""
        tr = self.truth
        j = i - self.start  # the sample's column in the traces fed
        self.buf[:, i % self.L] = e
        d = self.d if self.d.ndim == 1 else self.d[:, j]
        # for i < d the index points at a slot not yet written, which still holds 0 (e = 0 before t0)
        ed = self.buf[self.rows, (i - d) % self.L]
        x = self.x
        if self.regressing is not None and tr.nominal is not None:  # the gains flown, into its truth
            g = self.regressing.update(i, e)
            tr.Ke[:, j] = tr.nominal[0][:, j] * g
            tr.Kedot[:, j] = tr.nominal[1][:, j] * g
        u = tr.Ke[:, j] * x[:, 0] + tr.Kedot[:, j] * x[:, 1]
        if self.remnant:
            n = (tr.Kn if tr.Kn.ndim == 1 else tr.Kn[:, j]) * tr.remnant_unit[:, j]
            if self.observe is None:
                u = u + n
            else:  # observation noise is perceived with the error; output noise adds to u
                ed = ed + np.where(self.observe, n, 0.0)
                u = u + np.where(self.observe, 0.0, n)
        if self.nms_varies:
            Ad, Bd = nms_zoh(tr.wnm[:, j], tr.zeta_nm[:, j], tr.dt)
        else:
            Ad, Bd = self.Ad, self.Bd
        x0 = Ad[:, 0, 0] * x[:, 0] + Ad[:, 0, 1] * x[:, 1] + Bd[:, 0] * ed
        x1 = Ad[:, 1, 0] * x[:, 0] + Ad[:, 1, 1] * x[:, 1] + Bd[:, 1] * ed
        self.x = np.stack([x0, x1], axis=1)
        return u


def pilot_frequency_response(w, Ke, Kedot, tau, wnm, zeta_nm):
    """Continuous describing function H_p(jw) of Eq. (5) (scalars or broadcastable arrays)."""
    s = 1j * np.asarray(w, dtype=float)
    Hnm = wnm**2 / (s**2 + 2 * zeta_nm * wnm * s + wnm**2)
    return (Ke + Kedot * s) * np.exp(-s * tau) * Hnm


def ce_frequency_response(w, Kc, wc):
    s = 1j * np.asarray(w, dtype=float)
    return Kc / (s**2 + wc * s)


def crossover(Ke, Kedot, tau, wnm, zeta_nm, Kc, wc, w=None):
    """Crossover frequency [rad/s] and phase margin [deg] of the open loop H_p H_c.

    The first crossing of |H_p H_c| = 1 from above on a fine log grid, refined by interpolation.
    """
    if w is None:
        w = np.logspace(-1, 1.5, 20000)
    L = pilot_frequency_response(w, Ke, Kedot, tau, wnm, zeta_nm) * ce_frequency_response(w, Kc, wc)
    mag = np.abs(L)
    idx = np.nonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
    if idx.size == 0:
        return float("nan"), float("nan")
    k = idx[0]
    lw = np.interp(0.0, [np.log(mag[k + 1]), np.log(mag[k])], [np.log(w[k + 1]), np.log(w[k])])
    phase = np.degrees(np.unwrap(np.angle(L[: k + 2])))
    ph = np.interp(lw, np.log(w[k : k + 2]), phase[k : k + 2])
    # the unwrapped phase starts near -90 deg at low frequency (integrating CE)
    ph -= 360.0 * np.round((phase[0] + 90.0) / 360.0)
    return float(np.exp(lw)), float(180.0 + ph)
