"""The ``[airframe]`` and ``[[event]]`` tables of an airframe scenario, checked (no engine here:
the engine that flies them is :class:`hoid_fsim.plant.airframe.AirframeEngine`)."""

from __future__ import annotations

from dataclasses import dataclass, fields

from ..validate import NUM, REQUIRED, all_of, finite, one_of, positive, take

EVENT_KINDS = ("elevator_effectiveness", "cg_shift", "sas_off", "sas_on")


@dataclass(frozen=True)
class AirframeSpec:
    model: str = "c172r"
    altitude_ft: float = 5000.0
    speed_kts: float = 100.0
    stick_gain: float = 0.35
    sas_kq: float = 0.0  # elevator-cmd-norm per rad/s of pitch rate
    sas_ktheta: float = 0.0  # elevator-cmd-norm per deg of attitude deviation
    kphi: float = 0.03  # roll-trim-cmd-norm per deg of bank (the wings leveller)
    kp: float = 0.3  # roll-trim-cmd-norm per rad/s of roll rate
    pilot_Ke0: float = 1.0  # the pilot's behaviour on this airframe: state 1 scaled by these
    pilot_Kedot0: float = 0.1
    pilot_Ke: float = 1.0  # and after adapting to the event: the scalings multiply again
    pilot_Kedot: float = 2.0
    pilot_regression: bool = True  # the pilot backs off an oscillation (pilot.model.Regression)
    # "scaled": the pilot's gains are its H_c1 state scaled by pilot_Ke0 / pilot_Kedot0, and again
    # by pilot_Ke / pilot_Kedot after an event; "crossover": on every vehicle configuration the
    # gains the crossover model gives (hoid_fsim.sim.spectra.crossover_gains), the scalings unused
    pilot_adapt: str = "scaled"
    # the vehicle's configuration before the first event: point mass cg_mass moved cg_shift
    # inches aft (with cg_weight lb if given) before the trim
    cg_mass: int = -1
    cg_shift: float = 0.0
    cg_weight: float | None = None


@dataclass(frozen=True)
class Event:
    t: float
    kind: str
    value: float = 0.0
    mass: int = -1
    weight: float | None = None
    pilot_Ke: float | None = None  # the pilot's gain scalings after this event (None: see
    pilot_Kedot: float | None = None  # pilot_schedule)


_POSITIVE = ("speed_kts", "stick_gain")
#: the [airframe] keys that are not a finite number: their (type, check, default)
_OTHER = {
    "model": (str, None, AirframeSpec.model),
    "pilot_regression": (bool, None, AirframeSpec.pilot_regression),
    "pilot_adapt": (str, one_of("scaled", "crossover"), AirframeSpec.pilot_adapt),
    "cg_mass": (int, None, AirframeSpec.cg_mass),
    "cg_weight": (NUM, all_of(finite, positive), None),
}
_AIRFRAME = {
    f.name: _OTHER.get(f.name, (NUM, all_of(finite, positive) if f.name in _POSITIVE else finite, f.default))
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
                "pilot_Ke": (NUM, all_of(finite, positive), None),
                "pilot_Kedot": (NUM, all_of(finite, positive), None),
            },
            where,
            file,
            error,
        )
        out.append(Event(**d))
    return spec, tuple(sorted(out, key=lambda e: e.t))


def event_label(ev: Event) -> str:
    """A short name of what an event does: ``SAS off``, ``elevator 0.4``, ``CG +40 in``."""
    if ev.kind == "elevator_effectiveness":
        return f"elevator {ev.value:g}"
    if ev.kind == "cg_shift":
        return f"CG {ev.value:+g} in"
    return {"sas_off": "SAS off", "sas_on": "SAS on"}[ev.kind]


def vehicle_states(spec: AirframeSpec, events) -> list[tuple]:
    """The vehicle's configuration before the first event and after each (elevator
    effectiveness, SAS engaged, the CG shifts per point mass): what tells a change from an event
    that changes nothing (an effectiveness of 1.0 on an intact elevator, SAS off without SAS)."""
    eff, sas = 1.0, spec.sas_kq != 0.0 or spec.sas_ktheta != 0.0
    cg: dict = {spec.cg_mass: (spec.cg_shift, spec.cg_weight)} if spec.cg_shift or spec.cg_weight else {}
    out: list[tuple] = [(eff, sas, tuple(sorted(cg.items())))]
    for ev in events:
        if ev.kind == "elevator_effectiveness":
            eff = ev.value
        elif ev.kind == "sas_off":
            sas = False
        elif ev.kind == "sas_on":
            sas = spec.sas_kq != 0.0 or spec.sas_ktheta != 0.0
        elif ev.kind == "cg_shift":
            shift, weight = cg.get(ev.mass, (0.0, None))
            cg[ev.mass] = (shift + ev.value, ev.weight if ev.weight is not None else weight)
        out.append((eff, sas, tuple(sorted((m, v) for m, v in cg.items() if v != (0.0, None)))))
    return out


def pilot_schedule(spec: AirframeSpec, events) -> list[tuple[float, dict]]:
    """When the simulated pilot's behaviour changes, and to what: ``(t, {"Ke": s, "Kedot": s})``
    with ``s`` the scaling of its airframe gains (``pilot_Ke0``, ``pilot_Kedot0``).

    After an event that leaves the vehicle degraded (less elevator, SAS off where there is one,
    the CG moved) the pilot flies with the airframe's ``pilot_Ke`` / ``pilot_Kedot``; after one
    that restores it (``sas_on``, effectiveness back to 1.0, the CG shifted back) with 1.0 / 1.0.
    An event's own ``pilot_Ke`` / ``pilot_Kedot`` override either. Only the events after which
    the scaling differs from the one before are listed."""
    states = vehicle_states(spec, events)
    nominal = states[0]
    cur = {"Ke": 1.0, "Kedot": 1.0}
    out = []
    for ev, st in zip(events, states[1:]):
        degraded = st != nominal
        own = {"Ke": ev.pilot_Ke, "Kedot": ev.pilot_Kedot}
        dflt = {"Ke": spec.pilot_Ke, "Kedot": spec.pilot_Kedot} if degraded else {"Ke": 1.0, "Kedot": 1.0}
        new = {k: dflt[k] if v is None else v for k, v in own.items()}
        if new != cur:
            out.append((float(ev.t), new))
            cur = new
    return out
