"""The ``[airframe]`` and ``[[event]]`` tables of an airframe scenario, checked (no engine here:
the engine that flies them is :class:`hoid_fsim.plant.airframe.AirframeEngine`)."""

from __future__ import annotations

from dataclasses import dataclass, fields

from ..validate import NUM, REQUIRED, all_of, finite, one_of, positive, take

EVENT_KINDS = ("elevator_effectiveness", "cg_shift", "sas_off")


@dataclass(frozen=True)
class AirframeSpec:
    model: str = "c172r"
    altitude_ft: float = 5000.0
    speed_kts: float = 100.0
    stick_gain: float = 0.35
    sas_kq: float = 0.0  # elevator-cmd-norm per rad/s of pitch rate
    sas_ktheta: float = 0.0  # elevator-cmd-norm per deg of attitude deviation
    kphi: float = 0.03  # aileron-cmd-norm per deg of bank
    kp: float = 0.3  # aileron-cmd-norm per rad/s of roll rate
    pilot_Ke0: float = 1.0  # the pilot's behaviour on this airframe: state 1 scaled by these
    pilot_Kedot0: float = 0.1
    pilot_Ke: float = 1.0  # and after adapting to the event: the scalings multiply again
    pilot_Kedot: float = 2.0


@dataclass(frozen=True)
class Event:
    t: float
    kind: str
    value: float = 0.0
    mass: int = -1
    weight: float | None = None


_POSITIVE = ("speed_kts", "stick_gain")
_AIRFRAME = {
    f.name: (
        (str, None, f.default)
        if f.name == "model"
        else (NUM, all_of(finite, positive) if f.name in _POSITIVE else finite, f.default)
    )
    for f in fields(AirframeSpec)
}


def parse_airframe(table: dict, events: list, file: str, duration: float, error=ValueError):
    """Validate ``[airframe]`` and ``[[event]]`` tables; raise ``error`` naming the key."""
    spec = AirframeSpec(**take(table, _AIRFRAME, "airframe", file, error))
    if not isinstance(events, list) or not events:
        raise error(f"{file}: an [airframe] scenario needs at least one [[event]]")
    inside = lambda t: None if 0 < t < duration else f"must lie inside the run (0, {duration})"  # noqa: E731
    out = []
    for j, ev in enumerate(events):
        where = f"event[{j}]"
        elev = isinstance(ev, dict) and ev.get("kind") == "elevator_effectiveness"
        d = take(
            ev,
            {
                "t": (NUM, inside, REQUIRED),
                "kind": (str, one_of(*EVENT_KINDS), REQUIRED),
                "value": (
                    NUM,
                    (lambda v: None if 0 < v <= 1 else "must be a fraction in (0, 1]") if elev else finite,
                    0.0,
                ),
                "mass": (int, None, -1),
                "weight": (NUM, all_of(finite, positive), None),
            },
            where,
            file,
            error,
        )
        out.append(Event(d["t"], d["kind"], d["value"], d["mass"], d["weight"]))
    return spec, tuple(sorted(out, key=lambda e: e.t))
