"""Scenario files: the task conditions as validated TOML.

A CE scenario (the paper's Table 2) looks like::

    name = "TV12F-T5"
    condition = "TV12F"
    description = "H_c1 -> H_c2, fast transition, 5 s run-in"

    [run]
    dt = 0.01        # [s]
    run_in = 5.0     # [s] before the measurement window
    T_m = 81.92      # [s] measurement window

    [forcing]
    shift = 10.5     # [s] backward shift of Table 1's signal

    [ce]             # H_c = Kc / (s^2 + wc s)
    Kc1 = 90.0
    wc1 = 6.0
    Kc2 = 30.0       # Kc2, wc2, G, M absent: time-invariant
    wc2 = 0.2
    G = 100.0        # [1/s] maximum rate of change of the sigmoid, Eq. (2)
    M = 40.96        # [s] from the start of the measurement window

A flight with several transitions lists them instead of ``Kc2`` .. ``M``, each from the values
before it, and may last longer than one window (``run.duration``; the forcing repeats)::

    [[ce.transition]]
    M = 60.0         # [s] from the start of the measurement window
    Kc = 30.0
    wc = 0.2
    G = 100.0

An airframe scenario has an ``[airframe]`` table and ``[[event]]`` tables instead of ``[ce]``
(see :mod:`hoid_fsim.plant.airframe`).

Every key is checked: an unknown key, a wrong type or an impossible value raises
:class:`ScenarioError` naming the file, the key and the reason.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..params import ENGINES
from ..validate import NUM, REQUIRED, ConfigError, all_of, finite, nonneg, one_of, positive, take
from .airframe import parse_airframe
from .expect import parse_expect
from .forcing import T_M, Forcing, sigmoid


class ScenarioError(ConfigError):
    """A scenario file is missing, unreadable or invalid (the message names file and key)."""


# ---------------------------------------------------------------- schema (see hoid_fsim.validate)
_TOP = {
    "name": (str, None, REQUIRED),
    "condition": (str, None, ""),
    "description": (str, None, ""),
}
_RUN = {
    "dt": (NUM, all_of(finite, positive), 0.01),
    "run_in": (NUM, all_of(finite, nonneg), 5.0),
    "T_m": (NUM, all_of(finite, positive), T_M),
    "duration": (NUM, all_of(finite, positive), None),
    "engine": (str, one_of(*ENGINES), None),
}
_FORCING = {
    "shift": (NUM, finite, 10.5),
    "scale": (NUM, all_of(finite, nonneg), 1.0),
}
_CE = {
    "Kc1": (NUM, all_of(finite, positive), REQUIRED),
    "wc1": (NUM, all_of(finite, nonneg), REQUIRED),
    "Kc2": (NUM, all_of(finite, positive), None),
    "wc2": (NUM, all_of(finite, nonneg), None),
    "G": (NUM, all_of(finite, positive), None),
    "M": (NUM, finite, None),
}
_TRANSITION = {
    "M": (NUM, finite, REQUIRED),
    "Kc": (NUM, all_of(finite, positive), REQUIRED),
    "wc": (NUM, all_of(finite, nonneg), REQUIRED),
    "G": (NUM, all_of(finite, positive), REQUIRED),
}
_PILOT = {
    "remnant": (NUM, lambda v: None if 0 <= v < 0.9 else "must be in [0, 0.9)", None),
    "adapt": (bool, None, True),
}


def _take(table: dict, spec: dict, where: str, file: str) -> dict:
    return take(table, spec, where, file, error=ScenarioError)


# ---------------------------------------------------------------- model
@dataclass(frozen=True)
class Transition:
    """One change of the controlled element: to ``Kc``, ``wc`` on the sigmoid of Eq. (2) with
    rate ``G`` [1/s] centred at ``M`` [s from the start of the measurement window]."""

    M: float
    Kc: float
    wc: float
    G: float


@dataclass(frozen=True)
class CESchedule:
    """Controlled element H_c = Kc / (s^2 + wc s): ``Kc1``, ``wc1``, then each transition in turn.

    The paper's runs have one transition (``Kc2``, ``wc2``, ``G``, ``M`` name it); a long flight
    may list several, each a sigmoid from the previous values. Time-invariant without any.
    """

    Kc1: float
    wc1: float
    transitions: tuple[Transition, ...] = ()

    @property
    def time_varying(self) -> bool:
        return bool(self.transitions)

    def _first(self, key: str):
        return getattr(self.transitions[0], key) if self.transitions else None

    Kc2 = property(lambda self: self._first("Kc"), doc="Kc after the first transition (or None)")
    wc2 = property(lambda self: self._first("wc"), doc="wc after the first transition (or None)")
    G = property(lambda self: self._first("G"), doc="rate of the first transition (or None)")
    M = property(lambda self: self._first("M"), doc="centre of the first transition (or None)")

    def at(self, t_m) -> tuple[np.ndarray, np.ndarray]:
        """(Kc, wc) at times ``t_m`` from the start of the measurement window."""
        t_m = np.asarray(t_m, dtype=float)
        if not self.time_varying:
            return np.full(t_m.shape, self.Kc1), np.full(t_m.shape, self.wc1)
        tr = self.transitions[0]
        Kc = sigmoid(t_m, self.Kc1, tr.Kc, tr.G, tr.M)
        wc = sigmoid(t_m, self.wc1, tr.wc, tr.G, tr.M)
        for prev, tr in zip(self.transitions, self.transitions[1:]):  # each from the one before
            Kc = Kc + sigmoid(t_m, 0.0, tr.Kc - prev.Kc, tr.G, tr.M)
            wc = wc + sigmoid(t_m, 0.0, tr.wc - prev.wc, tr.G, tr.M)
        return Kc, wc

    def states(self) -> list[tuple[float, float]]:
        """(Kc, wc) before the first transition and after each."""
        return [(self.Kc1, self.wc1)] + [(tr.Kc, tr.wc) for tr in self.transitions]


@dataclass(frozen=True)
class Scenario:
    """One validated scenario. Times: ``t`` from the run start; ``t_m = t - run_in``."""

    name: str
    path: str
    dt: float
    run_in: float
    T_m: float
    duration: float
    forcing: Forcing
    ce: CESchedule | None = None
    airframe: Any = None
    events: tuple = ()
    engine: str | None = None
    condition: str = ""
    description: str = ""
    pilot: dict = field(default_factory=dict)
    expect: Any = None  # the [expect] table: hoid_fsim.task.expect.Expectations

    @property
    def n_samples(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def t(self) -> np.ndarray:
        """Sample times [s] from the run start."""
        return np.arange(self.n_samples) * self.dt

    @property
    def i_window(self) -> int:
        """Index of the first sample of the measurement window."""
        return int(round(self.run_in / self.dt))

    @property
    def n_window(self) -> int:
        return int(round(self.T_m / self.dt))

    @property
    def M_abs(self) -> float | None:
        """Moment of the first transition M [s from run start], None for time-invariant CE."""
        if self.ce is not None and self.ce.time_varying and self.ce.M is not None:
            return self.run_in + self.ce.M
        if self.events:
            return float(self.events[0].t)
        return None

    @property
    def transitions_abs(self) -> list[float]:
        """The centre of every CE transition [s from run start] (none for an airframe)."""
        return [] if self.ce is None else [self.run_in + tr.M for tr in self.ce.transitions]

    @property
    def time_varying(self) -> bool:
        return self.M_abs is not None

    def t_m(self, t) -> np.ndarray:
        """Time from the start of the measurement window for run times ``t`` on the sample grid,
        computed from integer sample numbers so that it is bit-identical for every run-in."""
        k = np.rint(np.asarray(t, dtype=float) / self.dt) - self.i_window
        return k * self.dt

    def forcing_at(self, t) -> np.ndarray:
        """f_t [deg] at run times ``t`` (on the sample grid)."""
        return self.forcing(self.t_m(t))

    def ce_at(self, t) -> tuple[np.ndarray, np.ndarray]:
        """(Kc, wc) at run times ``t`` (CE scenarios only)."""
        if self.ce is None:
            raise ScenarioError(f"{self.path}: not a controlled-element scenario")
        return self.ce.at(self.t_m(t))


def _parse_ce(table: dict, run: dict, duration: float, file: str) -> CESchedule:
    """``[ce]``: one transition as ``Kc2``, ``wc2``, ``G``, ``M`` (the paper's runs), or any number
    as ``[[ce.transition]]`` tables (``M``, ``Kc``, ``wc``, ``G`` each; a long flight)."""
    if not isinstance(table, dict):
        raise ScenarioError(f"{file}: [ce] must be a table")
    listed = table.get("transition")
    c = _take({k: v for k, v in table.items() if k != "transition"}, _CE, "ce", file)
    tv = [k for k in ("Kc2", "wc2", "G", "M") if c[k] is not None]
    if tv and listed is not None:
        raise ScenarioError(f"{file}: give ce.{tv[0]} or [[ce.transition]] tables, not both")
    if tv and len(tv) < 4:
        missing = sorted({"Kc2", "wc2", "G", "M"} - set(tv))
        raise ScenarioError(f"{file}: a time-varying [ce] needs Kc2, wc2, G and M; missing ce.{missing[0]}")
    if tv:
        if not (0.0 < c["M"] < run["T_m"]):
            raise ScenarioError(
                f"{file}: ce.M = {c['M']} s must lie inside the measurement window (0, {run['T_m']})"
            )
        return CESchedule(c["Kc1"], c["wc1"], (Transition(c["M"], c["Kc2"], c["wc2"], c["G"]),))
    if listed is None:
        return CESchedule(c["Kc1"], c["wc1"])
    if not isinstance(listed, list) or not listed:
        raise ScenarioError(f"{file}: ce.transition must be a list of [[ce.transition]] tables")
    end = duration - run["run_in"]
    out: list[Transition] = []
    for j, tab in enumerate(listed):
        where = f"ce.transition[{j}]"
        d = _take(tab, _TRANSITION, where, file)
        if not 0.0 < d["M"] < end:
            raise ScenarioError(f"{file}: {where}.M = {d['M']} s must lie inside the flight after the "
                                f"run-in (0, {end}) s from the start of the measurement window")  # fmt: skip
        if out and d["M"] <= out[-1].M:
            raise ScenarioError(f"{file}: {where}.M = {d['M']} s must come after the transition before it")
        out.append(Transition(d["M"], d["Kc"], d["wc"], d["G"]))
    return CESchedule(c["Kc1"], c["wc1"], tuple(out))


def with_duration(sc: Scenario, duration: float) -> Scenario:
    """The scenario flown for ``duration`` s: longer (the forcing function repeats, the last
    dynamics go on) or shorter (the changes after the end are left out)."""
    from dataclasses import replace

    if not (math.isfinite(duration) and duration > sc.run_in):
        raise ScenarioError(
            f"{sc.path}: a duration of {duration} s is not longer than the run-in ({sc.run_in} s)"
        )
    ce = sc.ce
    if ce is not None:
        ce = replace(ce, transitions=tuple(tr for tr in ce.transitions if sc.run_in + tr.M < duration))
    events = tuple(ev for ev in sc.events if ev.t < duration)
    if sc.airframe is not None and not events:
        raise ScenarioError(f"{sc.path}: {duration} s ends before the first [[event]]")
    return replace(sc, duration=float(duration), ce=ce, events=events)


def parse_scenario(data: dict, file: str = "<scenario>") -> Scenario:
    """Validate the parsed TOML ``data`` and build a :class:`Scenario`."""
    sections = ("run", "forcing", "ce", "airframe", "event", "pilot", "expect")
    top = {k: v for k, v in data.items() if k not in sections}
    unknown = sorted(set(top) - set(_TOP))
    if unknown:  # a misspelt table lands here: name the tables too
        raise ScenarioError(
            f"{file}: unknown key or table {unknown[0]!s} (keys: {', '.join(sorted(_TOP))}; tables: "
            f"{', '.join(f'[{t}]' for t in sections if t != 'event')}, [[event]])"
        )
    top = _take(top, _TOP, "", file)
    run = _take(data.get("run", {}), _RUN, "run", file)
    forcing = _take(data.get("forcing", {}), _FORCING, "forcing", file)
    pilot = _take(data.get("pilot", {}), _PILOT, "pilot", file)
    duration = run["duration"] if run["duration"] is not None else run["run_in"] + run["T_m"]
    if run["run_in"] >= duration:
        raise ScenarioError(
            f"{file}: run.run_in = {run['run_in']} s is not shorter than the run ({duration} s)"
        )
    if run["dt"] > 0.1:
        raise ScenarioError(f"{file}: run.dt = {run['dt']} s is too coarse for this task (<= 0.1)")
    ce = airframe = None
    events: tuple = ()
    if "ce" in data and "airframe" in data:
        raise ScenarioError(f"{file}: a scenario has either [ce] or [airframe], not both")
    if "ce" in data:
        ce = _parse_ce(data["ce"], run, duration, file)
    elif "airframe" in data:
        if run["engine"] is not None:
            raise ScenarioError(f"{file}: an [airframe] scenario runs on its own engine; remove run.engine")
        airframe, events = parse_airframe(
            data["airframe"], data.get("event", []), file, duration, ScenarioError
        )
        run["engine"] = "airframe"
    else:
        raise ScenarioError(f"{file}: needs a [ce] or an [airframe] table")
    if "event" in data and airframe is None:
        raise ScenarioError(f"{file}: [[event]] tables belong to [airframe] scenarios")
    sc = Scenario(
        name=top["name"],
        condition=top["condition"] or top["name"],
        description=top["description"],
        path=file,
        dt=run["dt"],
        run_in=run["run_in"],
        T_m=run["T_m"],
        duration=duration,
        forcing=Forcing(shift=forcing["shift"], T_m=run["T_m"], scale=forcing["scale"]),
        ce=ce,
        airframe=airframe,
        events=events,
        engine=run["engine"],
        pilot={k: v for k, v in pilot.items() if v is not None},
    )
    if "expect" in data:
        from dataclasses import replace

        sc = replace(sc, expect=parse_expect(data["expect"], sc, file, ScenarioError))
    return sc


def builtin_scenarios() -> dict[str, Path]:
    """Scenario files installed with the package, by stem (``tv12f-t5`` -> path)."""
    root = resources.files("hoid_fsim.scenarios")
    return {Path(p.name).stem: Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}


def load_scenario(spec: str | Path) -> Scenario:
    """Load a scenario from a file path or the name of an installed one (e.g. ``tv12f-t5``)."""
    path = Path(spec)
    if not path.exists():
        known = builtin_scenarios()
        key = path.stem.lower() if path.suffix == ".toml" else str(spec).lower()
        if key in known and (path.suffix in ("", ".toml")) and len(path.parts) <= 2:
            path = known[key]
        else:
            raise ScenarioError(
                f"{spec}: no such scenario file (installed scenarios: {', '.join(sorted(known))})"
            )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    return parse_scenario(data, str(path))


def ce_scenario_names() -> list[str]:
    """The paper's eight conditions in Table 2 order."""
    return ["ti1", "ti2", "tv12s-t5", "tv12s-t10", "tv12s-t15", "tv12f-t5", "tv12f-t10", "tv12f-t15"]
