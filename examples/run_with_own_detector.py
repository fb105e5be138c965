"""Fly a scenario in-process with a detector of your own beside the shipped ones.

A detector is a small class with ``update(t, x) -> state``, ``t_d``, ``t_alarm``, ``events`` and
``view(state)``; ``loop = True`` makes the monitor feed it the loop's samples (``x.e``, ``x.u``)
rather than the pilot estimates. Registered under a name, it runs wherever the shipped ones do
(the monitor, a recorded run's replay, the bus alerts).

    python examples/run_with_own_detector.py [SCENARIO]
"""

import sys

import numpy as np

import hoid_fsim
from hoid_fsim.detect.event import DetectionEvent, statistic_view


class StickActivity:
    """Alarms when the stick's variance over 5 s is 3x that of the 30 s before: a pilot who
    works harder (a crude cue: the shipped LOOP-W tests the pilot's whole behaviour)."""

    loop = True  # reads the loop's e, u
    lam = None

    def __init__(self, dt, t0=0.0, keep=True, ratio=3.0):
        self.name, self.dt, self.ratio = "ACTIVITY", dt, ratio
        self.u = []
        self.events = []
        self.quiet_until = 0.0

    @property
    def t_d(self):
        return self.events[0].t_d if self.events else None

    @property
    def t_alarm(self):
        return self.events[0].t_alarm if self.events else None

    def update(self, t, x):
        self.u.append(x.u)
        n5, n30 = int(5 / self.dt), int(30 / self.dt)
        if len(self.u) < n5 + n30 or t < self.quiet_until:
            return 0.0
        recent, before = np.array(self.u[-n5:]), np.array(self.u[-n5 - n30 : -n5])
        r = float(np.nanvar(recent) / max(np.nanvar(before), 1e-12))
        if r > self.ratio:
            self.events.append(DetectionEvent(t - 5.0, t, stat=r))
            self.quiet_until = t + 30.0  # re-arm 30 s later
        return r

    def view(self, state):
        return statistic_view(self, state, self.ratio)


hoid_fsim.register_detector(hoid_fsim.DetectorSpec("ACTIVITY", StickActivity))
sc = hoid_fsim.load_scenario(sys.argv[1] if len(sys.argv) > 1 else "tv12f-t5")
res = hoid_fsim.run_scenario(
    sc, engine="native", monitor_factory=hoid_fsim.monitor_factory(detectors=["ACTIVITY", "LOOP-W"])
)
print(f"{sc.name}: M = {res.summary['M']:.2f} s")
for name, events in res.summary["detection_events"].items():
    print(
        f"  {name:9s}"
        + (
            ", ".join(f"alarm {e['t_alarm']:.2f} s (onset {e['t_d']:.2f} s)" for e in events)
            or "no detection"
        )
    )
