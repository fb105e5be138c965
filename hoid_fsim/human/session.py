"""An experimenter's session plan: training runs, then measurement blocks whose conditions are
presented in a balanced Latin-square order (seed paper, Sec. III.D). No processes here: the plan
and the order; :mod:`hoid_fsim.nodes.session` runs it.

A plan is a TOML file::

    participant = "P01"          # folder name under `out`
    latin_row = 0                # row of the Latin square for block 1 (default: from participant)
    pilot = "human"              # "human" (the display node) or "simulated" (a dry run)
    subject = 1                  # simulated: which simulated subject, and its seed
    seed = 0
    realtime = true              # default: true for a human, false (lockstep) for a simulated pilot
    rt_priority = 50             # realtime: SCHED_FIFO priority of the sim's loop (0: none)
    engine = "jsbsim"
    detect = "LOOP-W,PCUSUM,CUSUM,MA-Kedot"  # the monitor's detectors (default: those of `hoid-fsim run`)
    settings = ["LOOP-W.skip=15"]  # changes to their settings, as `--set` (default none)
    pause = "enter"              # between runs: "enter" (wait for the experimenter) or seconds
    training = ["ti1", "ti2", "tv12s-t5", "tv12f-t5"]
    blocks = 3
    conditions = ["ti1", "ti2", "tv12s-t5", "tv12s-t10", "tv12s-t15",
                  "tv12f-t5", "tv12f-t10", "tv12f-t15"]
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..detect.names import DEFAULT_DETECT, parse_names
from ..validate import REQUIRED, ConfigError, nonneg, one_of, take

PAPER_PLAN = """# The seed paper's session (Sec. III.D): training with each time-invariant
# condition and the two time-varying conditions (5 s run-in), then three blocks of the eight
# conditions, each block in the order of one row of a balanced Latin square.
participant = "P01"
pilot = "human"
engine = "jsbsim"
detect = "LOOP-W,PCUSUM,CUSUM,MA-Kedot"
pause = "enter"
training = ["ti1", "ti2", "tv12s-t5", "tv12f-t5"]
blocks = 3
conditions = ["ti1", "ti2", "tv12s-t5", "tv12s-t10", "tv12s-t15", "tv12f-t5", "tv12f-t10", "tv12f-t15"]
"""


class PlanError(ConfigError):
    """A session plan is missing or invalid (the message names the file and the key)."""


@dataclass(frozen=True)
class PlannedRun:
    index: int  # 1-based position in the session
    part: str  # "training" or "block N"
    scenario: str

    @property
    def folder(self) -> str:
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(self.scenario).stem)
        return f"{self.index:02d}-{'train' if self.part == 'training' else self.part.replace(' ', '')}-{name}"


@dataclass
class Plan:
    participant: str
    conditions: list[str]
    training: list[str] = field(default_factory=list)
    blocks: int = 3
    latin_row: int | None = None
    pilot: str = "human"
    subject: int = 1
    seed: int = 0
    realtime: bool | None = None
    rt_priority: int = 50
    engine: str | None = None
    detect: str = DEFAULT_DETECT
    settings: list[str] = field(default_factory=list)
    pause: str | float = "enter"
    source: str = ""

    @property
    def row(self) -> int:
        if self.latin_row is not None:
            return self.latin_row
        digits = re.findall(r"\d+", self.participant)
        return max(int(digits[-1]) - 1, 0) if digits else 0

    @property
    def is_realtime(self) -> bool:
        return self.realtime if self.realtime is not None else self.pilot == "human"

    def runs(self) -> list[PlannedRun]:
        out = [PlannedRun(k + 1, "training", s) for k, s in enumerate(self.training)]
        n = len(self.conditions)
        for b in range(self.blocks):
            for j in balanced_latin_square(n)[(self.row + b) % n]:
                out.append(PlannedRun(len(out) + 1, f"block {b + 1}", self.conditions[j]))
        return out


def balanced_latin_square(n: int) -> list[list[int]]:
    """Williams' design: every condition once per row and column, and (for even n) each
    condition immediately follows each other exactly once over the rows. For odd n the rows
    and their mirror images together are balanced; the first n rows are returned."""
    if n < 1:
        raise PlanError("a Latin square needs at least one condition")
    base, lo, hi = [0], 1, n - 1
    while len(base) < n:
        base.append(lo)
        lo += 1
        if len(base) < n:
            base.append(hi)
            hi -= 1
    return [[(b + r) % n for b in base] for r in range(n)]


def _participant(v):
    return None if re.match(r"^[A-Za-z0-9_.-]{1,64}$", v) else "must be 1-64 characters of [A-Za-z0-9_.-]"


def _pause(v):
    return (
        None
        if v == "enter" or (not isinstance(v, str) and v >= 0)
        else "must be 'enter' or a number of seconds >= 0"
    )


def _detect(v):
    try:
        parse_names(v)
    except ValueError as exc:
        return f"is not a detector list: {exc}"
    return None


_SPEC = {
    "participant": (str, _participant, REQUIRED),
    "conditions": (list, None, REQUIRED),
    "training": (list, None, []),
    "blocks": (int, nonneg, 3),
    "latin_row": (int, nonneg, None),
    "pilot": (str, one_of("human", "simulated"), "human"),
    "subject": (int, None, 1),
    "seed": (int, None, 0),
    "realtime": (bool, None, None),
    "rt_priority": (int, None, 50),
    "engine": (str, None, None),
    "detect": (str, _detect, DEFAULT_DETECT),
    "settings": (list, None, []),
    "pause": ((str, int, float), _pause, "enter"),
}


def load_plan(path: str) -> Plan:
    """Read and check a plan (``paper`` names the built-in plan of the seed paper)."""
    if path == "paper":
        text, src = PAPER_PLAN, "paper (built in)"
    else:
        p = Path(path)
        if not p.is_file():
            raise PlanError(f"no plan file at {p} (or use the built-in plan 'paper')")
        text, src = p.read_text(), str(p)
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PlanError(f"{src}: not valid TOML: {exc}") from None
    d = take(d, _SPEC, "", src, PlanError)
    if not d["conditions"]:
        raise PlanError(f"{src}: needs at least one condition")
    from ..detect.registry import check_settings

    try:
        check_settings([str(x) for x in d["settings"]], parse_names(d["detect"]))
    except ValueError as exc:
        raise PlanError(f"{src}: settings: {exc}") from None
    from ..task.scenario import ScenarioError, load_scenario

    base = Path(path).parent if path != "paper" else Path(".")
    resolved = {}
    for s in {*d["conditions"], *d["training"]}:
        if not isinstance(s, str):
            raise PlanError(f"{src}: scenarios are names or paths, got {s!r}")
        cand = base / s
        name = str(cand) if cand.suffix == ".toml" and cand.is_file() else s
        try:
            load_scenario(name)
        except (ScenarioError, FileNotFoundError, ValueError) as exc:
            raise PlanError(f"{src}: scenario {s!r}: {exc}") from None
        resolved[s] = name
    return Plan(
        participant=d["participant"],
        conditions=[resolved[s] for s in d["conditions"]],
        training=[resolved[s] for s in d["training"]],
        blocks=d["blocks"],
        latin_row=d["latin_row"],
        pilot=d["pilot"],
        subject=d["subject"],
        seed=d["seed"],
        realtime=d["realtime"],
        rt_priority=d["rt_priority"],
        engine=d["engine"],
        detect=d["detect"],
        settings=[str(x) for x in d["settings"]],
        pause=d["pause"],
        source=src,
    )
