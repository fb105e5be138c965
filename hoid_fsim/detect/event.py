"""One detected change, as every detector reports it (no I/O)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class DetectionEvent:
    """Onset ``t_d`` and alarm ``t_alarm`` [s]; a detector that knows them also gives the
    parameters (exp of the mean log estimates) of its reference window ``before`` and its test
    window ``after``, and its statistic ``stat`` at the alarm."""

    t_d: float
    t_alarm: float
    before: dict = field(default_factory=dict)
    after: dict = field(default_factory=dict)
    stat: float | None = None

    def asdict(self) -> dict:
        """The event for JSON: a parameter without a value (no continuous equivalent of the
        window's fit: NaN) is None, so that summaries stay strict JSON."""
        if self.stat is None and not self.before and not self.after:
            return {"t_d": self.t_d, "t_alarm": self.t_alarm}
        return {
            "t_d": self.t_d,
            "t_alarm": self.t_alarm,
            "before": {k: _finite(v) for k, v in self.before.items()},
            "after": {k: _finite(v) for k, v in self.after.items()},
            "stat": _finite(self.stat),
        }


def _finite(v):
    return None if v is None or not math.isfinite(v) else v


def latched(t_d: float | None, t_alarm: float | None) -> list[DetectionEvent]:
    """The events of a detector that latches its first alarm: none, or that one."""
    if t_alarm is None:
        return []
    # every latching detector sets its onset no later than its alarm; the alarm stands in otherwise
    return [DetectionEvent(t_alarm if t_d is None else t_d, t_alarm)]


def statistic_view(d, stat, h: float) -> dict:
    """The published view of a detector with a statistic and a threshold (CUSUM, PCUSUM, GLR):
    :class:`~hoid_fsim.contracts.StatisticView`."""
    out = {"alarm": d.t_alarm is not None, "t_alarm": d.t_alarm, "t_d": d.t_d}
    if stat is not None:
        out.update(stat=float(stat), h=float(h))
    return out


class LoopSample:
    """One sample of the loop, what a ``loop`` detector reads (:mod:`.loop`): display error ``e``
    and stick ``u`` (NaN: no sample)."""

    __slots__ = ("e", "u")

    def __init__(self, e: float = math.nan, u: float = math.nan):
        self.e, self.u = e, u
