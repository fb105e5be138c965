"""Detector names and the defaults of each command (no numerics, cheap to import: the CLI's
argument parser reads them). Build a detector by name with
:func:`hoid_fsim.detect.registry.make_detector`."""

from __future__ import annotations

NAMES = ("PCUSUM", "CUSUM", "GLR", "LOOP", "LOOP-W", "MA-Kedot", "MA-Ke", "TICA-Kedot", "TICA-Ke")
#: the detectors of a one-station run (``run``, ``stack``, ``session``): LOOP-W (re-arming, its
#: null the pilot's own variation: the most changes found and the fewest false alarms over whole
#: flights, on every population of ``hoid-fsim benchmark``), the tuned PCUSUM, the log-Kedot
#: CUSUM and the paper's MA-Kedot (the README's "Which detector for what" says which is for what)
DEFAULT_NAMES = ("LOOP-W", "PCUSUM", "CUSUM", "MA-Kedot")
#: the bus monitor node's default, for many stations: LOOP-W (compiled in the batched monitor)
#: and the cheap ones (PCUSUM adds a second estimator per station; docs/scaling.md)
BUS_NAMES = ("LOOP-W", "CUSUM", "MA-Kedot")
#: the same, as the comma-separated ``--detect`` value
DEFAULT_DETECT, BUS_DETECT = ",".join(DEFAULT_NAMES), ",".join(BUS_NAMES)


def parse_names(spec: str) -> list[str]:
    """``"PCUSUM, MA-Kedot"`` -> ``["PCUSUM", "MA-Kedot"]``; an unknown name is a ValueError.

    >>> parse_names("PCUSUM, MA-Kedot")
    ['PCUSUM', 'MA-Kedot']
    """
    return check_names(s.strip() for s in spec.split(",") if s.strip())


#: names registered at run time (:func:`hoid_fsim.detect.registry.register`): a user's own
REGISTERED: list[str] = []


def known() -> tuple[str, ...]:
    """Every detector name: the shipped ones and those registered since."""
    return NAMES + tuple(REGISTERED)


def check_names(names) -> list[str]:
    """The names as a list; a ValueError naming the first unknown one (before any run starts)."""
    names = list(names)
    for n in names:
        if n not in known():
            raise ValueError(f"unknown detector {n!r} (choose from {', '.join(known())})")
    return names
