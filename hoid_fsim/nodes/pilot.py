"""The pilot node: the simulated pilot behind the same stick interface a human device uses.

It answers each ``hoid/S/display`` sample ``i`` with one ``hoid/S/stick`` message
``{u, button, ref: i, truth}``. ``button`` is pressed for 0.3 s from each of ``pushes`` (run
times in seconds, so that push evaluation can be tested with known pushes); ``truth`` holds the
simulated pilot's true parameters at that sample, so a recording carries its own ground truth (a
human's stick has none). A display sent
again for the same ``i`` (the sim re-asks after a loss) gets the same answer again; a new
``run`` restarts the pilot.
"""

from __future__ import annotations

import threading

import numpy as np

from ..bus import keys
from ..bus.schema import MessageError, decode
from ..pilot.population import DEFAULT_VARIANT, pick_subject
from ..sim.loop import PilotCursor, RunSpec, prepare
from ..task.scenario import Scenario
from .base import Node


class SimulatedPilotNode(Node):
    name = "pilot"

    PUSH_S = 0.3  # a simulated push holds the button this long

    def __init__(
        self,
        session,
        station: str,
        scenario: Scenario,
        subject: int = 1,
        seed: int = 0,
        pushes=(),
        variant: str = DEFAULT_VARIANT,
    ):
        super().__init__(session, station)
        self.pushes = sorted(float(p) for p in pushes)  # run time [s] of each button push
        sub = pick_subject(subject, seed, variant)
        self.prep = prepare([RunSpec(scenario, sub, seed=seed, rep=0)])  # truth + remnant gain
        self.N = self.prep.N
        self.rejected: dict[str, int] = {}
        self.answered = 0
        self._lock = threading.Lock()
        self._reset("")
        self.stick = self.outlet("stick", "hoid.stick")
        self._sub = session.declare_subscriber(keys.key(station, "display"), self._on_display)
        self.announce()

    def _reset(self, run: str) -> None:
        self.run = run
        self.pilot = PilotCursor(self.prep)  # the truth a chunk at a time, as the run goes
        self.next_i = 0
        self.last: dict | None = None

    def _on_display(self, sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), "hoid.display")
        except MessageError as exc:
            with self._lock:
                self.rejected[exc.reason] = self.rejected.get(exc.reason, 0) + 1
            return
        with self._lock:
            i, run = msg["i"], msg["run"]
            if run != self.run:
                self._reset(run)
            if self.last is not None and i == self.next_i - 1:  # asked again: same answer
                self.stick.put(**self.last)
                return
            if i != self.next_i or i >= self.N:
                self.rejected["out_of_order"] = self.rejected.get("out_of_order", 0) + 1
                return
            u = float(self.pilot.act(i, np.array([msg["e"]]))[0])
            self.stick.run = run
            t = i * self.prep.dt
            button = any(p <= t + 1e-9 < p + self.PUSH_S for p in self.pushes)
            self.last = dict(u=u, button=button, ref=i, truth=self.pilot.truth_at(i))
            self.stick.put(**self.last)
            self.next_i += 1
            self.answered += 1
