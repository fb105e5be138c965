"""What the participant is told between runs: the RMS of the tracking error over the run's
measurement window (seed paper, Sec. III.D: "After each run, the RMS of the tracking error e was
reported to motivate the participant")."""

from __future__ import annotations

import math


class RunFeedback:
    """Collects the displayed e by sample index for the current run."""

    def __init__(self):
        self.run: str | None = None
        self.i_window = 0
        self.n_window: int | None = None
        self.e: dict[int, float] = {}
        self.finished = False
        self.scenario: str | None = None

    def start(self, run: str, scenario: str | None, i_window: int, n_window: int | None) -> None:
        self.run, self.scenario = run, scenario
        self.i_window, self.n_window = int(i_window), (int(n_window) if n_window else None)
        self.e = {}
        self.finished = False

    def sample(self, run: str, i: int, e: float) -> None:
        if run != self.run:  # a display of a run whose start we missed: collect it anyway
            self.start(run, None, 0, None)
        if math.isfinite(e):
            self.e[i] = e

    def end(self, run: str) -> None:
        if run == self.run:
            self.finished = True

    def rms(self) -> float | None:
        """RMS(e) [deg] over the measurement window (all samples if the window is unknown);
        None before any sample."""
        hi = self.i_window + self.n_window if self.n_window else None
        v = [e for i, e in self.e.items() if i >= self.i_window and (hi is None or i < hi)]
        if not v:
            return None
        return math.sqrt(sum(x * x for x in v) / len(v))
