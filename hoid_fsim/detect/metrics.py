"""Evaluation of detections exactly as the seed paper defines it (Sec. II.C.2 and III.E).

Times are seconds from the start of the measurement window; ``M`` = 40.96 s.

- time-varying run: TP if ``M < t_d < t_max`` (60 s), FP if a detection lies outside that
  interval, FN if there is none;
- time-invariant run: FP if there is any detection, TN if there is none;
- accuracy (Eq. 16) = (TP + TN) / (TP + FP + TN + FN);
- MSE (Eq. 14) = mean over runs of (M - t_d)^2, with t_d = 0 for an early (t_d < M) or missing
  detection (the largest possible error);
- detection lag of a TP = t_d - M; alarm latency = t_alarm - M.
"""

from __future__ import annotations

import numpy as np

M_PAPER = 40.96
T_MAX = 60.0


def classify(t_d, time_varying, M: float = M_PAPER, t_max: float = T_MAX) -> np.ndarray:
    """'TP' / 'FP' / 'FN' / 'TN' per run (``t_d`` NaN = no detection)."""
    t_d = np.asarray(t_d, dtype=float)
    tv = np.broadcast_to(np.asarray(time_varying, dtype=bool), t_d.shape)
    det = np.isfinite(t_d)
    inside = det & (t_d > M) & (t_d < t_max)
    out = np.where(tv, np.where(inside, "TP", np.where(det, "FP", "FN")), np.where(det, "FP", "TN"))
    return out


def counts(labels) -> dict:
    labels = np.asarray(labels)
    c: dict[str, float] = {k: int(np.sum(labels == k)) for k in ("TP", "FP", "FN", "TN")}
    n = sum(c.values())
    c["sum"] = n
    c["acc"] = 100.0 * (c["TP"] + c["TN"]) / n if n else float("nan")
    return c


def mse(t_d, M: float = M_PAPER) -> float:
    """Eq. (14) over time-varying runs: early or missing detections count as t_d = 0."""
    t_d = np.asarray(t_d, dtype=float)
    t = np.where(np.isfinite(t_d) & (t_d >= M), t_d, 0.0)
    return float(np.mean((M - t) ** 2)) if t.size else float("nan")


def lags(t, labels, M: float = M_PAPER) -> np.ndarray:
    """t - M of the true positives."""
    t = np.asarray(t, dtype=float)
    return t[np.asarray(labels) == "TP"] - M


def no_change_peaks(stat: np.ndarray, dt: float, t_end=None) -> np.ndarray:
    """Per run, the largest detector statistic ``stat`` (n, T) on its no-change data: samples
    before ``t_end`` [s] per run (None: the whole run)."""
    stat = np.atleast_2d(stat)
    if t_end is not None:
        stat = np.where(np.arange(stat.shape[1])[None, :] * dt < np.asarray(t_end)[:, None], stat, 0.0)
    return stat.max(axis=1)


def threshold_for(peaks: np.ndarray, fa_rate: float) -> float:
    """The threshold for a false-alarm rate ``fa_rate`` per run: just above the ``1 - fa_rate``
    quantile of the runs' no-change peaks (:func:`no_change_peaks`)."""
    return float(np.quantile(peaks, 1.0 - fa_rate, method="higher")) + 1e-9
