"""An unbiased online estimator of the ARX(2,2) pilot model: recursive instrumental variables
with instruments that the forcing function makes noise-free (no I/O).

Why. The paper's RLS is an equation-error fit: with the remnant in the loop, the regressors
``u[i-1]``, ``u[i-2]`` carry the remnant that is also in the equation error ``A(q) n``. One fitted
pole moves towards the remnant's, which biases Kedot, wnm and zeta_nm by tens to hundreds of per
cent (docs/results.md, "Identification accuracy"). Instrumental variables remove that bias if the
instruments are correlated with the regressors but not with the remnant. Forssell & Chou (1998)
show that the best instruments in closed loop are the noise-free parts of the regressors: the
parts driven by the external reference, here the forcing function. Lagged values of ``f_t``
itself are valid instruments too, but weak ones, and gave 2.7x the RLS's trace noise
(``benchmarks/study_iv.py``).

Per sample ``i`` and stream::

    b_i      = [cos(w_j t_i), sin(w_j t_i)]  j = 1..10   (the forcing function's frequencies)
    e^_i     = b_i' C_e,  u^_i = b_i' C_u                 (a priori: the noise-free e and u)
    C_e, C_u <- RLS of e, u on b with forgetting lam_f    (the phasors of the loop's response)

    x_f      = L(q) x  for x in e, u, e^, u^              (a fixed prefilter, see below)
    phi      = [-u_f[i-1], -u_f[i-2], e_f[i-nk], e_f[i-nk-1]]   regressor
    z        = [-u^_f[i-1], -u^_f[i-2], e^_f[i-nk], e^_f[i-nk-1]]  instrument
    k        = P z / (lam + phi' P z)
    theta   <- theta + k (u_f[i] - phi' theta)   (kept only if A(q) stays stable)
    P       <- (P - k phi' P) / lam              (while tr(P) stays bounded, as in the RLS)

This is the phasor part. In a linear loop in steady state, the part of any signal that the
forcing function drives is a sum of sines at the forcing function's ten frequencies. A recursive
least-squares fit on their sines and cosines (20 coefficients per signal, memory
``1 / (1 - lam_f)`` samples, 20 s) gives that part without any model of the controlled element.
It therefore works on the airframe as on the CE. The remnant leaks into the fit only through
its own power at those ten lines, averaged over 20 s. When the pilot adapts, the phasors follow
within their memory. Meanwhile the instruments describe a mix of the old and the new loop: they
stay uncorrelated with the remnant, and only less efficient.

This is the prefilter part. ``L(q) = (1 - p q^-1) / A0(q)`` (unit DC gain). ``A0`` is the
discrete denominator of a nominal neuromuscular system (11.25 rad/s, damping 0.35). ``1 - p
q^-1`` undoes a first-order remnant filter of 0.2 s. Filtering every signal by the same ``L``
leaves the IV estimate consistent. With ``L`` near the inverse of the equation error's colour,
the estimate is less noisy (the refined IV idea of Young, with a fixed filter). An adaptive
``1 / A^`` would feed the estimate back into its own data, and it was unstable in closed loop.
Chosen on training seed 7 (clean and paper populations): ``benchmarks/ident_accuracy.py`` shows
the result on other seeds.

Warm-up. For the first ``t_warm`` seconds (10 s) the phasors converge and the status is WARMUP
(no parameters: a detector would take a switch from a biased RLS estimate to the IV's for an
adaptation). Meanwhile an ordinary RLS runs alongside; its theta fills the row's a1 .. b1. The
IV starts 3 s before the end of the warm-up, from the RLS's theta and a fresh covariance
``100 p0 I`` (under the IV's trace bound). That prior acts as a ridge towards the RLS's biased
theta and fades only as ``lam ** n``, so it is kept weak: a strong one is still visible at the
end of a window with the IV's longer memory. It gets no RLS covariance: that one still carries
the RLS's initial prior, and an IV started on it took tens of seconds to forget the RLS's early
error. The IV gets no start from the first sample either:
with instruments that are not yet converged, its covariance went astray.

Delay bank. The delay bank picks the delay with the smallest recent mean square of a residual
(``mspe``). Here that residual is the prefiltered, whitened one, ``y_f - phi' theta``: the IV
does not minimise the raw one-step error, so that error does not rank delays (it favours longer
ones). Its memory ``lam_sel`` is the IV's own: a criterion that remembers longer than the
models it ranks favours the delays whose models settled first (short ones). ``pe`` and ``vaf``
stay the raw one-step error, as the RLS's.

Everything else is the RLS's: input checks, rejected samples leaving the state untouched, the
history refilled after a gap, idle detection, the d2c conversion, and the output row
(:data:`~hoid_fsim.ident.rls.FIELDS`). The sample clock of the phasors counts every sample, and
also the samples of a gap (:meth:`IVBatch.gap`). Without remnant, the IV and the RLS both
recover an exact ARX(2,2), the IV to 3e-8 at the end of an 81.92 s window (what is left of the
start's prior, which fades as ``lam ** n``; 1e-8 after a second window).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ..task.forcing import Forcing
from .d2c import IDLE, OK, REJ_NONFINITE, REJ_RANGE, WARMUP
from .estimator import BatchEstimator
from .rls import F_STATUS, F_TAU, write_row
from .rls import FIELDS as FIELDS_

#: the prefilter's nominal neuromuscular system [rad/s], its damping, and the remnant filter
#: time constant it whitens [s]
PREFILTER_WN, PREFILTER_ZETA, PREFILTER_TAU_R = 11.25, 0.35, 0.2
LAMBDA_PHASOR = 0.9995  # memory of the phasor fit: 2000 samples, 20 s at 100 Hz
#: the IV's own forgetting factor (500 samples, 5 s at 100 Hz; the paper's RLS has 2.56 s): an
#: unbiased estimate is noisier than a biased one of the same memory, and twice the memory
#: brings its traces to the RLS's noise while it still follows a fast adaptation (docs/detectors.md, "An
#: unbiased estimator", has the figures; chosen on training seed 7)
LAMBDA_IV = 0.998
T_WARM = 10.0  # [s] of valid samples before the IV's estimate is output (the RLS's until then)
T_SETTLE = 3.0  # [s] the IV runs before its estimate is output


def paper_frequencies() -> np.ndarray:
    """The forcing function's frequencies [rad/s] (Table 1, T_m = 81.92 s)."""
    return np.asarray(Forcing().omega, float)


def forcing_frequencies(t, ft, max_lines: int = 16, floor: float = 0.01) -> np.ndarray:
    """The frequencies [rad/s] of a recorded multisine forcing function ``ft`` (sampled at times
    ``t``), one line at a time. Each step takes the peak of the residual's zero-padded spectrum
    (refined by parabolic interpolation), refits every line found so far (least squares, the
    frequencies by damped Gauss-Newton) and subtracts the fit. It stops at the first line whose
    amplitude is below ``floor`` of the largest (the paper's smallest sine has 2 %), or after
    ``max_lines`` lines. ``hoid-fsim identify`` uses it for a recording with an ``ft`` column.

    A ValueError when ``ft`` is not a sum of a few sines (a constant, noise, too short)."""
    t = np.asarray(t, float)
    x = np.asarray(ft, float)
    ok = np.isfinite(x)
    if ok.sum() < 256:
        raise ValueError("the forcing function column has too few finite samples to find its frequencies")
    t, x = t[ok], x[ok] - np.mean(x[ok])
    tc = t - np.mean(t)  # centred: better conditioned (the phases absorb the shift)
    if not np.any(x != 0.0):
        raise ValueError("the forcing function column is constant: no frequencies to find")
    dt = float(np.median(np.diff(t)))
    nfft = 8 * (1 << int(np.ceil(np.log2(x.size))))
    grid = 2.0 * np.pi * np.fft.rfftfreq(nfft, dt)
    # no line below one cycle per record: there the record cannot tell a sine from its mean
    j0 = max(1, int(np.ceil(2.0 * np.pi / (t[-1] - t[0]) / grid[1])))
    w = np.empty(0)
    res = x
    for _ in range(max_lines + 1):
        mag = np.abs(np.fft.rfft(res, nfft))
        j = int(np.argmax(mag[j0:-1])) + j0
        a, b_, c = np.log(mag[j - 1 : j + 2] + 1e-300)
        shift = 0.5 * (a - c) / (a - 2 * b_ + c) if (a - 2 * b_ + c) != 0 else 0.0
        w_new, res_new = _refine(tc, x, np.append(w, grid[j] + shift * grid[1]), grid[1])
        coef, _ = _fit(tc, x, w_new)
        amp = np.hypot(coef[: w_new.size], coef[w_new.size :])
        if w.size and amp[-1] < floor * amp.max():
            break
        if w_new.size > max_lines:
            raise ValueError(f"the forcing function column is not a sum of at most {max_lines} sines")
        w, res = w_new, res_new
    if np.mean(res**2) > 0.01 * np.mean(x**2):
        raise ValueError(
            "the forcing function column is not a sum of sines "
            f"({100 * np.mean(res**2) / np.mean(x**2):.0f} % of its power left unexplained)"
        )
    return np.sort(w)


def _fit(t, x, w):
    B = np.hstack([np.cos(np.outer(t, w)), np.sin(np.outer(t, w))])
    coef = np.linalg.lstsq(B, x, rcond=None)[0]
    return coef, x - B @ coef


def _refine(t, x, w, step: float, iters: int = 6):
    """Damped Gauss-Newton on the frequencies ``w`` of ``x ~ sum c cos(w t) + s sin(w t)`` (the
    amplitudes by least squares at each step; a step moves no line by more than ``step`` and is
    kept only if the residual shrinks). Returns ``(w, residual)``."""
    coef, res = _fit(t, x, w)
    for _ in range(iters):
        c, s = coef[: w.size], coef[w.size :]
        C, S = np.cos(np.outer(t, w)), np.sin(np.outer(t, w))
        J = t[:, None] * (-c * S + s * C)  # d model / d w_k
        dw = np.linalg.lstsq(np.hstack([J, C, S]), res, rcond=None)[0][: w.size]
        dw = np.clip(dw, -step, step)
        for _ in range(4):
            coef_n, res_n = _fit(t, x, w + dw)
            if np.mean(res_n**2) < np.mean(res**2):
                w, coef, res = w + dw, coef_n, res_n
                break
            dw = 0.5 * dw
        else:
            break
    return w, res


def prefilter(dt: float) -> tuple[float, float, float]:
    """``(a1, a2, p)`` of ``L(q) = (1 + a1 + a2) (1 - p q^-1) / (1 + a1 q^-1 + a2 q^-2)``."""
    z = np.exp((-PREFILTER_ZETA + 1j * math.sqrt(1.0 - PREFILTER_ZETA**2)) * PREFILTER_WN * dt)
    return float(-2.0 * z.real), float(abs(z) ** 2), float(math.exp(-dt / PREFILTER_TAU_R))


@njit(cache=True)
def _iv_stream(k, e, u, i0, T, cfg, nk, w, th, P, thr, Pr, C, Pf, hist, ist, fst, out, row0):
    """Run stream ``k`` over ``e[i0:i0+T]``, ``u[i0:i0+T]``; rows to ``out[row0:row0+T]``.

    cfg = (lam, p_max, e_max, u_max, du_idle, dt, lam_sel, lam_f, n_start, n_warm, fa1, fa2, fp, p0);
    ist[k] = (pos, head, valid, clock); fst[k] = (s_pe2, s_u2, s_sel); hist[k] (6, 2L) mirrored
    rings of e, u, and the 1/A0-filtered e, u, e^, u^ (the value j <= L samples ago at h + L - j).
    """
    lam, p_max, e_max, u_max, du_idle, dt, lam_sel, lam_f, n_start, n_warm, fa1, fa2, fp, p0 = cfg
    L = hist.shape[2] // 2
    n = nk[k]
    tau = (n - 1) * dt
    settle = 3.0 / (1.0 - lam)
    # the whitening 1 - p q^-1 shrinks the IV's signals by about 1 - p at the frequencies of the
    # task, so its covariance settles (1 - p)^-2 higher than the RLS's: the bound scales with it
    p_max_iv = p_max / (1.0 - fp) ** 2
    nb = 2 * w.size
    g_dc = 1.0 + fa1 + fa2
    b = np.empty(nb)
    pb = np.empty(nb)
    phi = np.empty(4)
    z = np.empty(4)
    pos, head, valid, clock = ist[k, 0], ist[k, 1], ist[k, 2], ist[k, 3]
    s_pe2, s_u2, s_sel = fst[k, 0], fst[k, 1], fst[k, 2]
    H = hist[k]
    thk, Pk, thrk, Prk, Ck, Pfk = th[k], P[k], thr[k], Pr[k], C[k], Pf[k]
    for i in range(T):
        ei = e[i0 + i]
        ui = u[i0 + i]
        r = row0 + i
        out[r, F_TAU] = tau
        t = clock * dt
        clock += 1
        if not (math.isfinite(ei) and math.isfinite(ui)) or abs(ei) > e_max or abs(ui) > u_max:
            valid = 0
            for j in range(F_STATUS):
                out[r, j] = np.nan
            out[r, F_STATUS] = REJ_NONFINITE if not (math.isfinite(ei) and math.isfinite(ui)) else REJ_RANGE
            continue
        # ---- phasors: the a priori noise-free e and u, then the fit
        for j in range(w.size):
            b[2 * j] = math.cos(w[j] * t)
            b[2 * j + 1] = math.sin(w[j] * t)
        eh = 0.0
        uh = 0.0
        for j in range(nb):
            eh += b[j] * Ck[j, 0]
            uh += b[j] * Ck[j, 1]
        den = lam_f
        for j in range(nb):
            s = 0.0
            for m in range(nb):
                s += Pfk[j, m] * b[m]
            pb[j] = s
            den += b[j] * s
        re, ru = ei - eh, ui - uh
        for j in range(nb):
            gj = pb[j] / den
            Ck[j, 0] += gj * re
            Ck[j, 1] += gj * ru
        for j in range(nb):
            gj = pb[j] / den
            for m in range(j, nb):
                v = (Pfk[j, m] - gj * pb[m]) / lam_f
                Pfk[j, m] = v
                Pfk[m, j] = v
        # ---- the 1/A0 part of the prefilter (the 1 - p q^-1 part is taken in the regressors)
        h = head + L
        vals = (ei, ui, eh, uh)
        for s_ in range(4):
            x = vals[s_]
            if valid >= 2:
                vf = g_dc * x - fa1 * H[2 + s_, h - 1] - fa2 * H[2 + s_, h - 2]
            else:  # after a start or a gap: the filter starts at rest on this value
                vf = x
            H[2 + s_, head] = vf
            H[2 + s_, head + L] = vf
        status = WARMUP
        eps = np.nan
        s_u2 = lam * s_u2 + ui * ui
        if valid >= n + 3:
            u1, u2 = H[1, h - 1], H[1, h - 2]
            e1, e2 = H[0, h - n], H[0, h - n - 1]
            e0 = H[0, h - n + 1] if n > 1 else ei
            if (abs(ui - u1) <= du_idle and abs(u1 - u2) <= du_idle) or (
                abs(e0 - e1) <= du_idle and abs(e1 - e2) <= du_idle
            ):
                status = IDLE
            else:
                # the RLS (the output during warm-up), on the raw regressor
                phi[0], phi[1], phi[2], phi[3] = -u1, -u2, e1, e2
                ot = thrk if pos < n_warm else thk
                # raw one-step prediction error of the output model (delay selection, VAF)
                eps = ui - (phi[0] * ot[0] + phi[1] * ot[1] + phi[2] * ot[2] + phi[3] * ot[3])
                if pos < n_warm:
                    _rls_step(thrk, Prk, phi, ui, lam, p_max)
                if pos == n_start:  # the IV starts from the RLS's theta with a fresh covariance
                    for j in range(4):
                        thk[j] = thrk[j]
                        for m in range(4):
                            Pk[j, m] = 100.0 * p0 if j == m else 0.0  # tr(P) under p_max_iv
                eps_f = 0.0
                if pos >= n_start:
                    # prefiltered (and whitened) target, regressor and instrument
                    yf = H[3, head] - fp * H[3, h - 1]
                    phi[0] = -(H[3, h - 1] - fp * H[3, h - 2])
                    phi[1] = -(H[3, h - 2] - fp * H[3, h - 3])
                    phi[2] = H[2, h - n] - fp * H[2, h - n - 1]
                    phi[3] = H[2, h - n - 1] - fp * H[2, h - n - 2]
                    z[0] = -(H[5, h - 1] - fp * H[5, h - 2])
                    z[1] = -(H[5, h - 2] - fp * H[5, h - 3])
                    z[2] = H[4, h - n] - fp * H[4, h - n - 1]
                    z[3] = H[4, h - n - 1] - fp * H[4, h - n - 2]
                    eps_f = _iv_step(thk, Pk, phi, z, yf, lam, p_max_iv)
                s_pe2 = lam * s_pe2 + eps * eps
                if pos > settle:
                    s_sel = lam_sel * s_sel + (1.0 - lam_sel) * eps_f * eps_f
                status = OK
        H[0, head] = ei
        H[0, head + L] = ei
        H[1, head] = ui
        H[1, head + L] = ui
        head = head + 1 if head + 1 < L else 0
        pos += 1
        if valid < L:
            valid += 1
        ot = thrk if pos <= n_warm else thk  # pos has moved on by one
        if status == OK and pos <= n_warm:  # the IV's estimate is not out yet (pos moved on)
            status = WARMUP
        write_row(out, r, ot[0], ot[1], ot[2], ot[3], eps, s_sel, s_pe2, s_u2, status, dt)
    ist[k, 0], ist[k, 1], ist[k, 2], ist[k, 3] = pos, head, valid, clock
    fst[k, 0], fst[k, 1], fst[k, 2] = s_pe2, s_u2, s_sel


@njit(cache=True)
def _rls_step(th, P, phi, y, lam, p_max):
    """The RLS update (P symmetric), with the covariance bound of :mod:`.rls`."""
    q = P @ phi
    den = lam + phi @ q
    eps = y - phi @ th
    tr = 0.0
    for j in range(4):
        th[j] += q[j] / den * eps
    for j in range(4):
        for m in range(j, 4):
            v = P[j, m] - q[j] * q[m] / den
            P[j, m] = v
            P[m, j] = v
        tr += P[j, j]
    if tr <= p_max * lam:
        P /= lam


@njit(cache=True)
def _iv_step(th, P, phi, z, y, lam, p_max):
    """The recursive IV update; a step that would leave A(q) = 1 + a1 q^-1 + a2 q^-2 outside the
    stability triangle is not taken (theta kept, P updated). Returns the a priori residual."""
    pz = P @ z
    phiP = phi @ P
    den = lam + phi @ pz
    eps = y - phi @ th
    a1 = th[0] + pz[0] / den * eps
    a2 = th[1] + pz[1] / den * eps
    if abs(a2) < 1.0 and abs(a1) < 1.0 + a2:
        for j in range(4):
            th[j] += pz[j] / den * eps
    tr = 0.0
    for j in range(4):
        for m in range(4):
            P[j, m] -= pz[j] / den * phiP[m]
        tr += P[j, j]
    if tr <= p_max * lam:
        P /= lam
    return eps


@njit(cache=True)
def iv_update(e, u, cfg, nk, w, th, P, thr, Pr, C, Pf, hist, ist, fst, out):
    """One time step for every stream: ``e``, ``u`` (n,) -> ``out`` (n, NF)."""
    for k in range(e.shape[0]):
        _iv_stream(k, e, u, k, 1, cfg, nk, w, th, P, thr, Pr, C, Pf, hist, ist, fst, out, k)


@njit(cache=True, parallel=True)
def iv_run(e, u, cfg, nk, w, th, P, thr, Pr, C, Pf, hist, ist, fst, out):
    """T time steps for every stream: ``e``, ``u`` (n, T) -> ``out`` (n, T, NF); the numbers of
    T successive :func:`iv_update` calls."""
    n, T = e.shape
    flat = out.reshape(n * T, out.shape[2])
    ef = e.reshape(n * T)
    uf = u.reshape(n * T)
    for k in prange(n):
        _iv_stream(k, ef, uf, k * T, T, cfg, nk, w, th, P, thr, Pr, C, Pf, hist, ist, fst, flat, k * T)


class IVBatch(BatchEstimator):
    """The IV estimator for ``n`` independent streams, with the interface, statuses and output
    rows of :class:`~hoid_fsim.ident.estimator.BatchEstimator` (so the per-sample
    :class:`~hoid_fsim.ident.estimator.OnlineEstimator` and the
    :class:`~hoid_fsim.ident.estimator.DelayBank` run it unchanged).

    Extra parameters: ``freqs`` the forcing function's frequencies [rad/s] (default: the
    paper's, :func:`paper_frequencies`), ``lam_f`` the phasor fit's forgetting, ``t_warm`` [s]
    of RLS output before the IV takes over, ``pf0`` the phasor fit's initial covariance,
    ``lam_sel`` the delay criterion's forgetting (default ``lam``).
    """

    name = "iv"
    _kernel_update = staticmethod(iv_update)
    _kernel_run = staticmethod(iv_run)

    def __init__(
        self,
        n: int = 1,
        nk=None,
        lam: float = LAMBDA_IV,
        dt: float = 0.01,
        freqs=None,
        lam_f: float = LAMBDA_PHASOR,
        t_warm: float = T_WARM,
        pf0: float = 1e3,
        lam_sel: float | None = None,
        **kw,
    ):
        w = paper_frequencies() if freqs is None else np.asarray(freqs, dtype=float).ravel()
        if w.size < 1 or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise ValueError(f"the IV needs the forcing function's frequencies (> 0 rad/s), got {w}")
        if np.any(w * dt >= np.pi):
            nyq = np.pi / dt
            raise ValueError(f"forcing frequencies must lie below the Nyquist frequency {nyq:.1f} rad/s")
        if not 0.0 < lam_f < 1.0:
            raise ValueError(f"lam_f must be in (0, 1), got {lam_f}")
        self.w, self.lam_f, self.t_warm, self.pf0 = w, float(lam_f), float(t_warm), float(pf0)
        lam_sel = lam if lam_sel is None else lam_sel  # the delay criterion's memory: the IV's own
        super().__init__(n, nk=nk, lam=lam, dt=dt, lam_sel=lam_sel, **kw)

    def reset(self) -> None:
        n, nb = self.n, 2 * self.w.size
        L = int(self.nk.max()) + 4
        self.theta = np.zeros((n, 4))
        self.P = np.tile(np.eye(4) * self.p0, (n, 1, 1))
        self.theta_rls = np.zeros((n, 4))
        self.P_rls = np.tile(np.eye(4) * self.p0, (n, 1, 1))
        self.C = np.zeros((n, nb, 2))
        self.Pf = np.tile(np.eye(nb) * self.pf0, (n, 1, 1))
        self.hist = np.zeros((n, 6, 2 * L))
        self.ist = np.zeros((n, 4), dtype=np.int64)  # pos, head, valid, clock
        self.fst = np.zeros((n, 3))
        self.samples = 0
        self.rejected = {"REJECTED_NONFINITE": 0, "REJECTED_RANGE": 0}
        self._out = np.empty((n, len(FIELDS_)))
        fa1, fa2, fp = prefilter(self.dt)
        n_warm = float(round(self.t_warm / self.dt))
        n_start = float(round(max(0.0, self.t_warm - T_SETTLE) / self.dt))
        self.cfg = (self.lam, self.p_max, self.e_max, self.u_max, self.du_idle, self.dt,
                    self.lam_sel, self.lam_f, n_start, n_warm, fa1, fa2, fp, self.p0)  # fmt: skip
        self.args = (
            self.cfg,
            self.nk,
            self.w,
            self.theta,
            self.P,
            self.theta_rls,
            self.P_rls,
            self.C,
            self.Pf,
            self.hist,
            self.ist,
            self.fst,
        )

    def gap(self, streams=None, samples: int = 1) -> None:
        """``samples`` lost samples: the history is refilled before updates resume (theta, P and
        the phasors kept), and the phasors' clock moves on by ``samples``."""
        rows = slice(None) if streams is None else np.atleast_1d(streams)
        self.ist[rows, 2] = 0
        self.ist[rows, 3] += int(samples)
