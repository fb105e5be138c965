"""The information limit of detection (numerics only, no I/O): how soon any detector can find a
change of a process at a given false-alarm rate.

For any detector whose mean time between false alarms is at least ``gamma`` samples, the mean
delay after a change is at least, to first order as ``gamma`` grows,

    D >= ln(gamma) / I   samples

(Lorden 1971 for i.i.d. data; Lai, IEEE Trans. Inf. Theory 44(7), 1998, for dependent data),
with ``I`` the Kullback-Leibler information rate, per sample, of the post-change model against
the pre-change one, on post-change data. CUSUM reaches it when both models are known, a
window-limited GLR to first order when the post-change model is not (Lai 1998). At 100 Hz and
one false alarm per hour ``ln(360000) = 12.8`` nats must accumulate.

The processes here are Gaussian: a stationary part with spectrum ``Phi(omega)`` and a
deterministic part ``m(t)`` (the response to the forcing function). Per sample, with ``omega``
in rad per sample and spectra normalised so that the variance is ``(1/2 pi) int Phi``, the rate
of model 1 against model 0 is (Whittle's approximation of the Gaussian log-likelihood; the
stationary term is Pinsker's rate, e.g. Basseville & Nikiforov 1993, Sec. 4.1)

    I = (1/4 pi) int_-pi^pi [Phi1/Phi0 - 1 - ln(Phi1/Phi0)] d omega
        + sum_k A_k^2 |T1(omega_k) - T0(omega_k)|^2 / (4 Phi0(omega_k))

where the second term is the mean-shift term ``(1/2N) d' Sigma0^-1 d`` of the deterministic
difference ``d = sum_k A_k |T1 - T0| sin(omega_k t + .)``: a sine of amplitude ``a`` in
noise of spectrum ``Phi`` contributes ``a^2 / (2 Phi(omega))`` to ``(1/N) d' Sigma^-1 d``.

The same rate is measured directly as the mean log-likelihood ratio of the two models'
one-step predictions on data simulated from model 1: each model's innovations come from the
minimum-phase factor of its spectrum (:func:`whitening_filter`, Kolmogorov's cepstral method),
and its one-step prediction error variance is ``exp((1/2 pi) int ln Phi)`` (the Szegő-Kolmogorov
formula).
"""

from __future__ import annotations

import numpy as np

#: the samples of one hour at 100 Hz: one false alarm per hour
HOUR = 3600.0


def whittle_rate(phi1: np.ndarray, phi0: np.ndarray) -> float:
    """``(1/4 pi) int [R - 1 - ln R]`` over ``(-pi, pi)`` with ``R = phi1 / phi0`` given on a
    uniform midpoint grid of ``(0, pi)`` (spectra of real processes are even): nats per sample."""
    r = np.asarray(phi1, float) / np.asarray(phi0, float)
    return float(0.5 * np.mean(r - 1.0 - np.log(r)))


def line_rate(amplitudes, t1, t0, phi0_at_lines) -> float:
    """``sum_k A_k^2 |T1 - T0|^2 / (4 Phi0(omega_k))``: nats per sample from a deterministic
    multisine of amplitudes ``A_k`` seen through responses ``T1``, ``T0`` (complex, at the lines)."""
    a = np.asarray(amplitudes, float)
    d = np.abs(np.asarray(t1) - np.asarray(t0)) ** 2
    return float(np.sum(a**2 * d / (4.0 * np.asarray(phi0_at_lines, float))))


def lai_delay(rate: float, dt: float, per_hour: float = 1.0) -> float:
    """The least mean detection delay [s] at ``per_hour`` false alarms per hour for an
    information rate of ``rate`` nats per sample of ``dt`` s: ``ln(gamma) / I`` samples."""
    gamma = HOUR / (per_hour * dt)
    return float(np.log(gamma) / rate * dt) if rate > 0 else float("inf")


def whitening_filter(phi_full: np.ndarray) -> tuple[np.ndarray, float]:
    """The causal whitening filter of a spectrum given on the full FFT grid ``2 pi k / N``,
    ``k = 0 .. N - 1``: its impulse response ``g`` (``g[0] = 1``, monic) and the one-step
    prediction error variance ``s2 = exp(mean ln Phi)``. Filtering the process by ``g`` gives
    its innovations, white with variance ``s2``.

    Kolmogorov's method: the causal part of the cepstrum of ``ln Phi`` is the log of the
    minimum-phase spectral factor; the factor's inverse is causal and stable."""
    n = phi_full.size
    c = np.fft.ifft(np.log(np.asarray(phi_full, float))).real
    s2 = float(np.exp(c[0]))
    causal = np.zeros(n)
    causal[1 : n // 2] = c[1 : n // 2]
    causal[n // 2] = 0.5 * c[n // 2]
    inv = np.exp(-np.fft.fft(causal))  # 1 / (monic minimum-phase factor)
    return np.fft.ifft(inv).real, s2


def innovations(x: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``x`` filtered causally by the whitening filter ``g`` (zero history before ``x``)."""
    from scipy.signal import oaconvolve

    return oaconvolve(np.asarray(x, float), g[: x.size])[: x.size]


def mean_llr(e1: np.ndarray, s1: float, e0: np.ndarray, s0: float) -> float:
    """The mean log-likelihood ratio per sample of model 1 against model 0 from their
    innovations ``e1``, ``e0`` and one-step prediction error variances ``s1``, ``s0``."""
    llr = 0.5 * np.log(s0 / s1) - e1**2 / (2.0 * s1) + e0**2 / (2.0 * s0)
    return float(np.mean(llr))


def cusum_alarms(llr: np.ndarray, h: float) -> np.ndarray:
    """The alarm indices of a CUSUM ``S = max(0, S + llr)`` restarted at 0 after each alarm
    (an oracle that knows both models: its statistic is their log-likelihood ratio)."""
    out = []
    s = 0.0
    for i, x in enumerate(np.asarray(llr, float)):
        s = max(0.0, s + x)
        if s > h:
            out.append(i)
            s = 0.0
    return np.asarray(out, int)
