"""Detector names and the defaults of each command (no numerics, cheap to import: the CLI's
argument parser reads them). Build a detector by name with
:func:`hoid_fsim.detect.registry.make_detector`."""

from __future__ import annotations

NAMES = ("PCUSUM", "CUSUM", "GLR", "LOOP", "LOOP-W", "MA-Kedot", "MA-Ke", "TICA-Kedot", "TICA-Ke")
#: the detectors of a one-station run (``run``, ``stack``, ``session``): the tuned PCUSUM (the
#: most accurate by the paper's per-run rules), the log-Kedot CUSUM, the paper's MA-Kedot, and
#: LOOP (re-arming, no per-vehicle training, the fewest false alarms and the most changes found
#: over a whole flight: README, "The benchmark")
DEFAULT_NAMES = ("PCUSUM", "CUSUM", "MA-Kedot", "LOOP")
#: the bus monitor node's default, for many stations: the cheap ones (PCUSUM adds a second
#: estimator per station), LOOP compiled in the batched monitor (README, "Many stations")
BUS_NAMES = ("CUSUM", "MA-Kedot", "LOOP")
#: the same, as the comma-separated ``--detect`` value
DEFAULT_DETECT, BUS_DETECT = ",".join(DEFAULT_NAMES), ",".join(BUS_NAMES)


def parse_names(spec: str) -> list[str]:
    """``"PCUSUM, MA-Kedot"`` -> ``["PCUSUM", "MA-Kedot"]``; an unknown name is a ValueError.

    >>> parse_names("PCUSUM, MA-Kedot")
    ['PCUSUM', 'MA-Kedot']
    """
    return check_names(s.strip() for s in spec.split(",") if s.strip())


def check_names(names) -> list[str]:
    """The names as a list; a ValueError naming the first unknown one (before any run starts)."""
    names = list(names)
    for n in names:
        if n not in NAMES:
            raise ValueError(f"unknown detector {n!r} (choose from {', '.join(NAMES)})")
    return names
