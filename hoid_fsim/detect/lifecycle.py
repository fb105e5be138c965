"""The adaptation alerts of one flight, each raised and then settled (numerics only, no I/O).

A detector reports a detection (:class:`~hoid_fsim.detect.event.DetectionEvent`); the monitor
turns it into an alert with a lifecycle that is the same for every detector:

- **raised** at the sample the detection is seen: an ``id`` (``run:detector:n``), the onset
  ``t_d``, the alarm ``t_alarm`` and ``before``, the pilot's parameters before the change: the
  median of the monitor's usable estimates (status OK) over the ``settle`` s before ``t_d``;
- **settled** ``settle`` s later (default 10 s: a change the pilot is still making is not yet
  "the new behaviour"; the paper's estimator has a memory of 2.6 s, so after 10 s it has
  forgotten the old one), with ``after``: the median of the usable estimates over those
  seconds, and ``t_settled``.

The medians are of the monitor's own estimate (not the detector's internal one, which may be a
slower estimator), so that ``before`` and ``after`` mean the same for every detector. A run that
ends or is replaced leaves an alert raised: it was never settled.

>>> from types import SimpleNamespace
>>> from hoid_fsim.detect.event import DetectionEvent
>>> book = AlertBook("r1", dt=0.1, settle=1.0)
>>> x = lambda ke: SimpleNamespace(Ke=ke, Kedot=0.04, wnm=11.0, zeta_nm=0.35, status=Status.OK)
>>> for i in range(20): _ = book.sample(i * 0.1, x(0.09))
>>> a = book.raise_("GLR", DetectionEvent(t_d=1.95, t_alarm=2.0), 2.0)
>>> a["id"], a["state"], round(a["before"]["Ke"], 3)
('r1:GLR:1', 'raised', 0.09)
>>> done = [s for i in range(20, 31) for s in book.sample(i * 0.1, x(0.05))]
>>> done[0]["state"], round(done[0]["after"]["Ke"], 3), round(done[0]["t_settled"], 1)
('settled', 0.05, 3.0)
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from ..ident.d2c import Status
from ..params import PARAMS
from .event import DetectionEvent

_OK = Status.OK


class AlertBook:
    """Raised and settled adaptation alerts of run ``run`` (see the module docstring).

    ``sample(t, x)`` after every estimate returns the alerts that settle at ``t``;
    ``raise_(detector, event, t)`` returns the raised alert. ``alerts`` lists the flight's
    alerts in order (their latest state), the newest ``keep``."""

    def __init__(self, run: str, dt: float, settle: float = 10.0, history: float = 40.0, keep: int = 1000):
        if not settle > 0 or not history >= settle:
            raise ValueError("settle must be > 0 and history >= settle")
        self.run, self.dt, self.settle, self.keep = run, float(dt), float(settle), int(keep)
        n = max(2, int(round(history / dt)))
        self._x = np.full((n, len(PARAMS)), np.nan)  # ring of the last ``history`` s
        self._t = np.full(n, np.nan)
        self._k = 0
        # samples recorded but not yet in the ring: the ring is only read when an alert is
        # raised, so with none open a block of samples costs an append (see :meth:`_sync`)
        self._pend_t: list[float] = []
        self._pend_x: list[np.ndarray] = []
        # raised, not settled: (alert, its estimates since, in blocks of rows)
        self._open: list[tuple[dict, list[np.ndarray]]] = []
        self.alerts: OrderedDict[str, dict] = OrderedDict()
        self.count: dict[str, int] = {}  # detector -> alerts raised

    def _values(self, x) -> list[float]:
        if x is None or x.status != _OK:
            return [np.nan] * len(PARAMS)
        return [float(getattr(x, p)) for p in PARAMS]

    def sample(self, t: float, x) -> list[dict]:
        """Record one estimate (None: a missing sample); returns the alerts settled now."""
        return self._record(t, self._values(x))

    def samples(self, t, X) -> list[tuple[int, dict]]:
        """Record estimates in order: times ``t`` (m,) and their parameters ``X`` (m, 4), NaN
        where an estimate is not usable; returns the alerts settled, each with the index of the
        sample it settled at, in the order ``sample`` called for each would give them (by
        sample, then in the order they were raised). The samples wait for the ring in a list
        (it is read only when an alert is raised: :meth:`_sync`), and each open alert takes its
        rows up to the one it settles at."""
        if len(t) == 0:
            return []
        out: list[tuple[int, int, dict]] = []
        Xc = np.array(X, float)  # a copy: X may be a view of a larger block
        if self._open:
            ts = t.tolist() if isinstance(t, np.ndarray) else list(t)
            still, due_at = [], []
            for order, (alert, buf) in enumerate(self._open):
                due = alert["t"] + self.settle
                k = next((i for i, ti in enumerate(ts) if ti + 1e-9 >= due), None)
                if k is None:
                    buf.append(Xc)
                    still.append((alert, buf))
                else:
                    buf.append(Xc[: k + 1])
                    due_at.append((k, order, alert, buf))
            self._open = still
            due_at.sort(key=lambda a: (a[0], a[1]))  # settled (and stored) in the per-sample order
            out = [(k, order, self._settle(alert, buf, float(ts[k]))) for k, order, alert, buf in due_at]
        self._pend_t.extend(t)
        self._pend_x.append(Xc)
        if len(self._pend_t) >= self._t.size:
            self._sync()
        return [(k, a) for k, _, a in out]

    def __getstate__(self) -> dict:
        """A checkpoint's copy (monitoring.checkpoint): the pending samples in the ring first, so
        that it holds the ring alone and no list of small blocks besides."""
        self._sync()
        return self.__dict__

    def _sync(self) -> None:
        """Write the pending samples into the ring."""
        if self._pend_t:
            t, X = np.asarray(self._pend_t, float), np.concatenate(self._pend_x)
            self._pend_t, self._pend_x = [], []
            self._ring(t, X)

    def _ring(self, t: np.ndarray, X: np.ndarray) -> None:
        """Write samples into the ring of the last ``history`` s in one step."""
        n = self._t.size
        m = t.size
        t, X = t[-n:], X[-n:]
        self._k += m - t.size  # samples older than the ring: written over at once
        j0 = self._k % n
        if j0 + t.size <= n:
            self._x[j0 : j0 + t.size], self._t[j0 : j0 + t.size] = X, t
        else:
            j = (j0 + np.arange(t.size)) % n
            self._x[j], self._t[j] = X, t
        self._k += t.size

    def _record(self, t: float, v: list[float]) -> list[dict]:
        if self._pend_t:
            self._sync()
        j = self._k % self._t.size
        self._x[j], self._t[j] = v, t
        self._k += 1
        if not self._open:
            return []
        out = []
        still = []
        row = np.array([v], float)
        for alert, buf in self._open:
            buf.append(row)
            if t + 1e-9 >= alert["t"] + self.settle:
                out.append(self._settle(alert, buf, t))
            else:
                still.append((alert, buf))
        self._open = still
        return out

    @staticmethod
    def warm_up() -> None:
        """numpy's first median costs about 26 ms (its lazy imports): pay it before the first
        alert is due, not in it."""
        np.median(np.zeros((2, len(PARAMS))), axis=0)

    def _median(self, rows: np.ndarray) -> dict:
        good = np.isfinite(rows).all(axis=1) if rows.size else np.zeros(0, bool)
        if not good.any():
            return {}
        med = np.median(rows[good], axis=0)
        return {p: float(v) for p, v in zip(PARAMS, med)}

    def raise_(self, detector: str, ev: DetectionEvent, t: float) -> dict:
        """The alert of a new detection ``ev`` of ``detector``, seen at ``t``."""
        n = self.count.get(detector, 0) + 1
        self.count[detector] = n
        self._sync()
        m = (self._t >= ev.t_d - self.settle) & (self._t < ev.t_d)
        alert = dict(
            kind="adaptation",
            state="raised",
            severity="warning",
            text=f"{detector} adaptation t_d={ev.t_d:.2f}s alarm={ev.t_alarm:.2f}s"
            + (f" (#{n})" if n > 1 else ""),
            t=t,
            detector=detector,
            t_d=ev.t_d,
            t_alarm=ev.t_alarm,
            id=f"{self.run}:{detector}:{n}",
            n=n,
            before=self._median(self._x[m]),
        )
        self._open.append((alert, []))
        self._store(alert)
        return alert

    def _settle(self, raised: dict, blocks: list[np.ndarray], t: float) -> dict:
        after = self._median(np.concatenate(blocks) if blocks else np.zeros((0, len(PARAMS))))
        b = raised["before"]
        change = ", ".join(
            f"{p} {b[p]:.3g}->{after[p]:.3g}" for p in ("Ke", "Kedot") if p in b and p in after
        )
        alert = {
            **raised,
            "state": "settled",
            "severity": "info",
            "text": f"{raised['detector']} adaptation #{raised['n']} settled"
            + (f": {change}" if change else ""),
            "t": t,
            "after": after,
            "t_settled": t,
        }
        self._store(alert)
        return alert

    def _store(self, alert: dict) -> None:
        self.alerts[alert["id"]] = alert
        self.alerts.move_to_end(alert["id"])
        while len(self.alerts) > self.keep:
            self.alerts.popitem(last=False)
