"""Named detectors for the online monitor and ``--detect NAME`` (no I/O).

``CUSUM`` uses the configuration that ``hoid-fsim experiment --seed 0`` tuned on its training
subjects (k, Tb) with its threshold for 5 % false alarms on their no-change data; ``MA-Kedot`` /
``MA-Ke`` are the paper's tuned MA detectors. TICA needs reference runs (``--reference``).
"""

from __future__ import annotations

import numpy as np

from .band import BandDetector
from .cusum import CusumConfig, CusumDetector

CUSUM_DEFAULT = CusumConfig(params=("Kedot",), k=0.3, Tb=20.0, h=114.79, scale=1.0, freeze=0.05,
                            log=True)
NAMES = ("CUSUM", "MA-Kedot", "MA-Ke", "TICA-Kedot", "TICA-Ke")


def make_detector(name: str, dt: float = 0.01, reference: dict | None = None):
    """A fresh per-sample detector by name; TICA needs ``reference[param]`` (a trace)."""
    if name == "CUSUM":
        return CusumDetector(CUSUM_DEFAULT, dt, name="CUSUM")
    if name in ("MA-Kedot", "MA-Ke"):
        p = name.split("-")[1]
        return BandDetector(p, {"Kedot": 0.012, "Ke": 0.025}[p], 3.0, dt, ns=1500, name=name)
    if name in ("TICA-Kedot", "TICA-Ke"):
        p = name.split("-")[1]
        if not reference or p not in reference:
            raise ValueError(f"{name} needs reference runs (--reference FILE...)")
        return BandDetector(p, {"Kedot": 0.02, "Ke": 0.05}[p], 3.0, dt,
                            ref=np.asarray(reference[p], float), name=name)
    raise ValueError(f"unknown detector {name!r} (choose from {', '.join(NAMES)})")


def parse_names(spec: str) -> list[str]:
    names = [s.strip() for s in spec.split(",") if s.strip()]
    for n in names:
        if n not in NAMES:
            raise ValueError(f"unknown detector {n!r} (choose from {', '.join(NAMES)})")
    return names


class _Row:
    """One sample of estimate traces with attribute access (what detectors read)."""

    __slots__ = ("Ke", "Kedot", "wnm", "zeta_nm")


def reference_from_traces(traces: list[dict]) -> dict:
    """TICA reference: the sample-by-sample mean of time-invariant runs' Ke and Kedot traces."""
    import warnings

    n = min(t["Ke"].size for t in traces)
    with warnings.catch_warnings():  # a sample with no estimate in any run stays NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        return {p: np.nanmean(np.stack([t[p][:n] for t in traces]), axis=0) for p in ("Ke", "Kedot")}


def detect_on_traces(tr: dict, names: list[str], dt: float, reference: dict | None = None):
    """Feed recorded estimate traces sample by sample through the named online detectors.
    Returns ``(detections, alarms)``: t_d and t_alarm [s from the first sample] or None."""
    dets = [make_detector(n, dt, reference) for n in names]
    row = _Row()
    for i in range(tr["Ke"].size):
        for k in _Row.__slots__:
            setattr(row, k, float(tr[k][i]))
        for d in dets:
            d.update(i * dt, row)
    return ({d.name: d.t_d for d in dets}, {d.name: d.t_alarm for d in dets})
