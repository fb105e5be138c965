"""Summaries of estimate traces (no I/O): final values, medians over the last seconds, status."""

from __future__ import annotations

import numpy as np

from ..params import E_MAX, U_MAX
from ..params import PARAMS as _PILOT
from .d2c import Status

PARAMS = (*_PILOT, "tau")


def _f(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def summarize_traces(t: np.ndarray, tr: dict, last: float = 20.0, counts: dict | None = None) -> dict:
    """``tr``: 1-D traces by field name over times ``t``. Medians skip samples without
    parameters (status not OK), and say how many samples had which status (``counts``, status
    -> samples, when ``tr`` holds only the flight's end: see
    :class:`~hoid_fsim.monitoring.stream.TraceDigest`)."""
    st = np.asarray(tr["status"]).astype(int)
    tail = t >= t[-1] - last + 1e-9
    counted = sorted(counts.items()) if counts is not None else zip(*np.unique(st, return_counts=True))
    ok = st == Status.OK
    out = {
        "final": {k: _f(tr[k][-1]) for k in PARAMS},
        "median_last_20s" if last == 20.0 else f"median_last_{last:g}s": {
            k: _f(np.median(tr[k][tail & ok])) if np.any(tail & ok) else None for k in PARAMS
        },
        "status_counts": {Status(s).name: int(c) for s, c in counted},
        "fraction_ok_last_20s": float(np.mean(ok[tail])),
    }
    return out


#: why a sample was dropped, as a user reads it
REJECTION_REASONS = {
    Status.REJECTED_NONFINITE.name: "not a finite number",
    Status.REJECTED_RANGE.name: f"out of range (|e| > {E_MAX:g} deg or |u| > {U_MAX:g})",
}


def bad_column(e: float, u: float) -> str:
    """Which of a dropped sample's ``e``, ``u`` is not finite or out of range."""
    return "e" if not abs(e) <= E_MAX else "u"


def rejections(status: np.ndarray) -> dict[str, list[int]]:
    """The samples the estimator dropped, by status name: their indices (0 = the first sample)."""
    st = np.asarray(status).astype(int)
    return {name: np.flatnonzero(st == Status[name].value).tolist() for name in REJECTION_REASONS}


def no_estimate_reason(s: dict, dt: float) -> str | None:
    """Why a stream's summary ``s`` (:func:`summarize_traces`) has no usable estimate at all, or
    None when it has one."""
    counts = s["status_counts"]
    if counts.get("OK"):
        return None
    n = sum(counts.values())
    top = max(counts, key=counts.get)
    if top == "IDLE":
        return "the stick or the display error never moved (every sample IDLE): nothing to identify"
    if top == "WARMUP":
        return f"too short: {n} samples ({n * dt:.2f} s) end within the estimator's warm-up"
    if top in REJECTION_REASONS:
        return f"every usable sample was rejected ({counts[top]} {REJECTION_REASONS[top]})"
    return f"no sample had a continuous-time estimate (status {top} in {counts[top]} of {n} samples)"
