"""Summaries of estimate traces (no I/O): final values, medians over the last seconds, status."""

from __future__ import annotations

import numpy as np

from ..params import PARAMS as _PILOT
from .d2c import Status

PARAMS = (*_PILOT, "tau")


def _f(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def summarize_traces(t: np.ndarray, tr: dict, last: float = 20.0) -> dict:
    """``tr``: 1-D traces by field name over times ``t``. Medians skip samples without
    parameters (status not OK), and say how many samples had which status."""
    st = np.asarray(tr["status"]).astype(int)
    tail = t >= t[-1] - last + 1e-9
    ok = st == Status.OK
    out = {
        "final": {k: _f(tr[k][-1]) for k in PARAMS},
        "median_last_20s" if last == 20.0 else f"median_last_{last:g}s": {
            k: _f(np.median(tr[k][tail & ok])) if np.any(tail & ok) else None for k in PARAMS
        },
        "status_counts": {Status(s).name: int(c) for s, c in zip(*np.unique(st, return_counts=True))},
        "fraction_ok_last_20s": float(np.mean(ok[tail])),
    }
    return out
