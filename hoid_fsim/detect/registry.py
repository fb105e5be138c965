"""Named detectors for the online monitor and ``--detect NAME`` (no I/O).

``CUSUM`` uses the configuration that ``hoid-fsim experiment --seed 0`` tuned on its training
subjects (k, Tb) with its threshold for 5 % false alarms on their no-change data; ``MA-Kedot`` /
``MA-Ke`` are the paper's tuned MA detectors. TICA needs reference runs (``--reference``).
"""

from __future__ import annotations

import numpy as np

from .band import BandDetector
from .cusum import CusumConfig, CusumDetector

CUSUM_DEFAULT = CusumConfig(params=("Kedot",), k=0.2, Tb=10.0, h=192.07, scale=1.0, freeze=0.05,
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
