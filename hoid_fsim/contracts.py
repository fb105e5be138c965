"""The written contracts between the layers: small structural types (``typing.Protocol``; a
class meets one by having the methods, nothing to inherit) and the typed views on the bus.

Who provides and who consumes each:

- :class:`PilotPort` - ``act(i, e) -> u``. Provided by the simulated pilot
  (:class:`~hoid_fsim.pilot.model.SimulatedPilot`) and the sim node's bus adapter
  (:class:`~hoid_fsim.nodes.sim.BusPilot`); consumed by the one loop, :func:`hoid_fsim.sim.loop.loop`.
- :class:`Engine` - the controlled element or airframe, ``y`` and ``step(u, Kc, wc)``. Provided by
  :mod:`hoid_fsim.plant` (``make_engine``); consumed by the loop.
- :class:`StreamEstimator` - one pilot stream, one sample at a time. Provided by
  :func:`hoid_fsim.ident.select.make_estimator`; consumed by :class:`hoid_fsim.monitoring.stream.Monitor`.
- :class:`Detector` - reads one estimate per sample and reports its events. Provided by
  :func:`hoid_fsim.detect.registry.make_detector`; consumed by the monitor. ``lam`` is the spec of
  the estimator it reads: None for the monitor's own, else a forgetting factor; the monitor, the
  trace replay and the experiment's analysis all build that estimator from it. A detector with
  ``loop`` True reads the loop's sample instead, and no estimator
  (:class:`~hoid_fsim.detect.event.LoopSample`: ``e``, ``u``, NaN for a sample that never
  arrived).
- :data:`DetectorView` - what a detector publishes on the bus after a sample (inside
  ``hoid.estimate``); consumed by the station and the MAVLink bridge, which tell the two shapes
  apart with :func:`hoid_fsim.bus.schema.view_kind`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol, TypedDict, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from .detect.event import DetectionEvent
    from .ident.estimator import Estimate


@runtime_checkable
class PilotPort(Protocol):
    def act(self, i: int, e: np.ndarray) -> np.ndarray:
        """The stick (one value per run) answering display error ``e`` of sample ``i``."""
        ...


@runtime_checkable
class Engine(Protocol):
    y: np.ndarray  # attitude [deg] per run, before the next step

    def step(self, u, Kc, wc) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class StreamEstimator(Protocol):
    nk: int | str  # the ARX delay in samples, or "auto" (a delay bank)
    lam: float

    def update(self, e: float, u: float) -> Estimate:
        """Feed one sample; a rejected sample leaves the state untouched (its status says why)."""
        ...

    def gap(self, samples: int = 1) -> None:
        """``samples`` samples were lost: refill the history before updating again (theta and P
        kept); an estimator with a sample clock moves it on."""
        ...

    @property
    def row(self) -> np.ndarray:
        """The last estimate as one row of :data:`hoid_fsim.ident.rls.FIELDS`."""
        ...

    @property
    def rejected(self) -> dict[str, int]: ...


@runtime_checkable
class Detector(Protocol):
    name: str
    lam: float | None
    loop: bool
    t0: float

    def update(self, t: float, est) -> object:
        """One estimate (anything with attributes Ke, Kedot, wnm, zeta_nm), or for a ``loop``
        detector one :class:`~hoid_fsim.detect.event.LoopSample`; returns the state that
        :meth:`view` turns into the published view."""
        ...

    @property
    def t_d(self) -> float | None:
        """Onset of the first detection [s], or None."""
        ...

    @property
    def t_alarm(self) -> float | None: ...

    @property
    def events(self) -> list[DetectionEvent]:
        """Every detection so far (a latching detector has at most one)."""
        ...

    def view(self, state) -> DetectorView: ...


class _Rows(Protocol):
    def grow(self, n: int) -> None:
        """Room for ``n`` streams (the rows kept)."""
        ...

    def reset(self, k: int) -> None:
        """Stream ``k`` starts afresh."""
        ...


class RaggedOnEstimates(_Rows, Protocol):
    """The optional batched form of a detector on estimates (``detector.ragged(n)``; see
    :mod:`hoid_fsim.detect.ragged`): many streams' state in shared rows, advanced block by
    block in one compiled call."""

    def run(self, slot, off, cnt, rows_by_lam: dict) -> Any:
        """Advance the streams ``slot`` through their blocks (``off``, ``cnt`` into the rows of
        estimates of each forgetting factor); returns what :meth:`view` reads."""
        ...

    def clocks(self, slot) -> np.ndarray:
        """Per stream: samples seen, the alarm's sample index and the onset's (-1: none)."""
        ...

    def view(self, out, r: int, alarm: bool, t_alarm, t_d) -> DetectorView: ...


class RaggedOnLoop(_Rows, Protocol):
    """The optional batched form of a detector on the loop's samples (``loop`` True)."""

    h: float

    def run(self, slot, off, cnt, e, u) -> tuple[np.ndarray, dict[int, list[np.ndarray]]]:
        """The statistic after each sample, and each stream's detection rows."""
        ...

    def event(self, r: np.ndarray, dt: float, t0: float = 0.0) -> DetectionEvent:
        """A detection row of :meth:`run` as an event."""
        ...


class _View(TypedDict):
    alarm: bool
    t_alarm: float | None
    t_d: float | None


class BandView(_View, total=False):
    """TICA / MA: the band centre and half-width, and the level (0 inside the band, 1 outside,
    2 outside for longer than dT)."""

    center: float | None
    delta: float
    level: int


class StatisticView(_View, total=False):
    """CUSUM / PCUSUM / GLR: the statistic and its threshold (an alarm when ``stat > h``)."""

    stat: float | None
    h: float


DetectorView = BandView | StatisticView
