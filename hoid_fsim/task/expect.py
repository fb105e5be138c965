"""A scenario's ``[expect]`` table: what a regression run of it must show (``hoid-fsim regress``).

::

    [expect]
    detector = "PCUSUM"         # the detector the detection checks read (default PCUSUM)
    detect_within = 10.0        # [s] each change alarmed no later than this after it
    no_false_alarm = true       # no alarm before the first change (in the whole run without one)
    rms_e = [0.4, 1.2]          # [deg] RMS(e) over the measurement window within this range
    max_abs_e = 5.0             # [deg] largest |e| of the run
    estimates_within = 0.3      # final estimates (median, last 20 s) within 30 % of the truth
    estimates = ["Kedot"]       # ... for these parameters (default Ke, Kedot)
    subject = 1                 # the simulated pilot (seed, population, estimator, engine too)

The checks run the simulated pilot in process, seeded: the same numbers on every machine.
A check that the scenario cannot have is an error at load time, not a failed run. Examples: a
detection time on a scenario with no change, or a detector that needs reference runs.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..params import ENGINES, ESTIMATORS, PARAMS
from ..pilot.names import ALL_VARIANT_NAMES, DEFAULT_VARIANT
from ..validate import NUM, all_of, finite, in_range, nonneg, one_of, positive, take
from .airframe import vehicle_states


@dataclass(frozen=True)
class Expectations:
    detector: str = "PCUSUM"
    detect_within: float | None = None
    no_false_alarm: bool | None = None
    rms_e: tuple[float, float] | None = None
    max_abs_e: float | None = None
    estimates_within: float | None = None
    estimates: tuple[str, ...] = ("Ke", "Kedot")
    subject: int = 1
    seed: int = 0
    population: str = DEFAULT_VARIANT
    estimator: str = "rls"
    engine: str | None = None

    @property
    def checks(self) -> list[str]:
        """The names of the checks this table asks for, in the order they are reported."""
        names = ("detect_within", "no_false_alarm", "rms_e", "max_abs_e", "estimates_within")
        return [n for n in names if getattr(self, n) not in (None, False)]


def _range(v):
    if len(v) != 2 or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        return "must be [low, high], two numbers"
    return None if v[0] <= v[1] else "must have low <= high"


def _params(v):
    bad = [p for p in v if p not in PARAMS]
    return f"names unknown parameters {bad} (choose from {', '.join(PARAMS)})" if bad else None


SPEC = {
    "detector": (str, None, "PCUSUM"),  # checked against the registry by hoid-fsim regress
    "detect_within": (NUM, all_of(finite, positive), None),
    "no_false_alarm": (bool, None, None),
    "rms_e": (list, _range, None),
    "max_abs_e": (NUM, all_of(finite, positive), None),
    "estimates_within": (NUM, all_of(finite, in_range(0.0, 10.0, lo_open=True)), None),
    "estimates": (list, _params, ["Ke", "Kedot"]),
    "subject": (int, nonneg, 1),
    "seed": (int, nonneg, 0),
    "population": (str, one_of(*ALL_VARIANT_NAMES), DEFAULT_VARIANT),
    "estimator": (str, one_of(*ESTIMATORS), "rls"),
    "engine": (str, one_of(*ENGINES), None),
}


def change_times(scenario) -> list[float]:
    """When the scenario changes the vehicle [s from the run start]: each CE transition's centre,
    or each airframe event after which the vehicle differs from before (an elevator
    effectiveness of 1.0 on an intact elevator changes nothing; one after a loss restores it)."""
    if scenario.ce is not None:
        return list(scenario.transitions_abs)
    states = vehicle_states(scenario.airframe, scenario.events)
    return [float(ev.t) for ev, a, b in zip(scenario.events, states, states[1:]) if a != b]


def parse_expect(table, scenario, file: str, error=ValueError) -> Expectations:
    """Check an ``[expect]`` table against the scenario it belongs to."""
    d = take(table, SPEC, "expect", file, error)
    if d["detect_within"] is not None and not change_times(scenario):
        raise error(f"{file}: expect.detect_within needs a change to detect; this scenario has none")
    if d["engine"] is not None and scenario.ce is None:
        raise error(f"{file}: expect.engine: an airframe scenario runs on its own engine")
    d["rms_e"] = None if d["rms_e"] is None else (float(d["rms_e"][0]), float(d["rms_e"][1]))
    d["estimates"] = tuple(d["estimates"])
    exp = Expectations(**d)
    if not exp.checks:
        raise error(f"{file}: [expect] asks for no check (detect_within, no_false_alarm, rms_e, "
                    "max_abs_e or estimates_within)")  # fmt: skip
    return exp
