"""What the monitoring station knows about each station (no I/O, no clock of its own).

Messages come in from the bus or a replay through :meth:`Views.on_message`; the server takes
one :meth:`Views.frame` per browser frame (the new samples since the last frame, decimated,
and the current values) and a :meth:`Views.snapshot` for a browser that (re)connects.
Bad messages are counted by reason and never reach a view.
"""

from __future__ import annotations

import math
import threading
from collections import deque

from ..bus.schema import MessageError, check, decode, view_kind
from ..bus.wire import is_number, loop_samples
from ..params import ESTIMATED

TOPIC_SCHEMA = {
    "loop": "hoid.loop",
    "loops": "hoid.loops",  # several loop samples in one message: each is shown as a hoid.loop
    "estimate": "hoid.estimate",
    "alert": "hoid.alert",
    "event": "hoid.event",
}
EST = ESTIMATED
RMS_WINDOW_S = 10.0
#: what the page gets of an alert (``hoid.alert``: its lifecycle fields included)
ALERT_FIELDS = (
    "kind", "severity", "text", "t", "detector", "t_d", "t_alarm", "stamp",
    "id", "n", "state", "before", "after", "t_settled",
)  # fmt: skip


def _num(v):
    return v if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


class StationView:
    """One station: the last ``history_s`` of loop samples and estimates, detector states,
    alerts, events and button pushes of the current run, RMS(e) and freshness."""

    def __init__(self, station: str, history_s: float = 60.0, decimate: int = 2):
        self.station = station
        self.decimate = max(1, int(decimate))  # loop samples kept for the browser: every Nth
        n = int(history_s * 100 / self.decimate) + 1
        self.loop: deque[tuple] = deque(maxlen=n)  # (t, e, u)
        self.est: deque[tuple] = deque(maxlen=n)  # (t, Ke, Kedot, wnm, zeta_nm, tau, status)
        self.det: dict[
            str, deque
        ] = {}  # name -> (t, a, b, c): band (center, delta, level), CUSUM (stat, h, alarm)
        self.det_kind: dict[str, str] = {}
        self.alerts: deque = deque(maxlen=500)  # a flight of an hour: every change raised and settled
        self._alert_keys: set = set()  # (id, state) of the adaptation alerts of this run
        self.events: deque = deque(maxlen=100)
        self.pushes: deque = deque(maxlen=100)
        self._n = n
        self.run: str | None = None
        self.scenario: str | None = None
        self.start: dict | None = None
        self.rx_loop: float | None = None  # receive time of the last loop sample [server clock]
        self.rx_any: float | None = None
        self.last_stamp: float | None = None  # sender stamp of the last loop sample
        self.last_t: float | None = None
        self.last_est: dict | None = None
        self.last_det: dict[str, dict] = {}
        self.monitor: dict | None = None  # the monitor's status (data quality), polled
        self.samples = 0
        self._button = False
        self._sq = 0.0  # sum e^2 inside the measurement window
        self._nw = 0
        self._recent: deque = deque()  # (t, e^2) of the last RMS_WINDOW_S
        self._recent_sum = 0.0
        self.pending = self._empty()

    @staticmethod
    def _empty() -> dict:
        return {"loop": [], "est": [], "det": {}, "alerts": [], "events": [], "pushes": []}

    # ------------------------------------------------------------------ input
    def _new_run(self, run: str | None) -> None:
        self.run = run
        for q in (self.loop, self.est, self.alerts, self.events, self.pushes):
            q.clear()
        self._alert_keys.clear()
        self.det.clear()
        self.det_kind.clear()
        self.start, self.scenario, self.last_est = None, None, None
        self.last_det = {}
        self.samples, self._sq, self._nw, self._button = 0, 0.0, 0, False
        self._recent.clear()
        self._recent_sum = 0.0
        self.pending = self._empty()
        self.pending["reset"] = True

    def add(self, topic: str, msg: dict, rx: float) -> None:
        run = msg.get("run")
        if (
            topic in ("loop", "event", "estimate")
            and run != self.run
            and (topic != "event" or msg.get("kind") == "start" or self.run is None)
        ):
            self._new_run(run)
        elif run != self.run:  # an alert or stick of another run: not this run's view
            return
        self.rx_any = rx
        getattr(self, "_" + topic)(msg, rx)

    def _loop(self, m: dict, rx: float) -> None:
        t, e, u = m["t"], m["e"], m["u"]
        self.rx_loop, self.last_stamp, self.last_t = rx, m.get("stamp"), t
        self.samples += 1
        b = bool(m.get("button", False))
        if b and not self._button:
            self.pushes.append(t)
            self.pending["pushes"].append(t)
        self._button = b
        if self.start is None or t >= self.start.get("t_window", 0.0):
            self._sq += e * e
            self._nw += 1
        self._recent.append((t, e * e))
        self._recent_sum += e * e
        while self._recent and self._recent[0][0] < t - RMS_WINDOW_S:
            self._recent_sum -= self._recent.popleft()[1]
        if self.samples % self.decimate == 0:
            row = (t, e, u)
            self.loop.append(row)
            self.pending["loop"].append(row + (m.get("stamp"),))

    def _estimate(self, m: dict, rx: float) -> None:
        row = (m["t"], *(_num(m.get(k)) for k in EST), m.get("status"))
        self.last_est = dict(zip(("t", *EST, "status"), row))
        keep = m["sample"] % self.decimate == 0
        if keep:
            self.est.append(row)
            self.pending["est"].append(row)
        for name, d in (m.get("detectors") or {}).items():
            if not isinstance(d, dict):
                continue
            if view_kind(d) == "band":
                kind, vals = "band", (_num(d.get("center")), _num(d.get("delta")), d.get("level"))
            else:
                kind, vals = "cusum", (_num(d.get("stat")), _num(d.get("h")), bool(d.get("alarm")))
            if name not in self.det:
                self.det[name] = deque(maxlen=self._n)
                self.det_kind[name] = kind
            r = (m["t"], *vals)
            if keep:
                self.det[name].append(r)
                self.pending["det"].setdefault(name, []).append(r)
            self.last_det[name] = {
                "kind": kind,
                "t": m["t"],
                "v": vals,
                "alarm": d.get("alarm"),
                "t_d": _num(d.get("t_d")),
                "t_alarm": _num(d.get("t_alarm")),
            }

    def _alert(self, m: dict, rx: float) -> None:
        # an adaptation alert is one id published twice, raised then settled (the page counts
        # the raised ones); one delivered again (a restarted monitor, a replay) is not a new one
        key = (m.get("id"), m.get("state"))
        if key[0] is not None:
            if key in self._alert_keys:
                return
            self._alert_keys.add(key)
        a = {k: m.get(k) for k in ALERT_FIELDS}
        self.alerts.append(a)
        self.pending["alerts"].append(a)

    def _event(self, m: dict, rx: float) -> None:
        ev = {k: v for k, v in m.items() if k not in ("schema", "version", "run")}
        if m["kind"] == "start":
            dt = _num(m.get("dt")) or 0.01
            self.start = dict(ev, t_window=(m.get("i_window") or 0) * dt)
            self.scenario = m.get("scenario")
        self.events.append(ev)
        self.pending["events"].append(ev)

    # ------------------------------------------------------------------ output
    def scalars(self, now: float) -> dict:
        rms_w = math.sqrt(self._sq / self._nw) if self._nw else None
        rms_r = math.sqrt(max(self._recent_sum, 0.0) / len(self._recent)) if self._recent else None
        ended = bool(self.events) and self.events[-1].get("kind") == "end"
        return {
            "run": self.run,
            "scenario": self.scenario,
            "samples": self.samples,
            "t": self.last_t,
            "rms_window": rms_w,
            "rms_recent": rms_r,
            "age_s": None if self.rx_loop is None else max(0.0, now - self.rx_loop),
            "ended": ended,
            "est": self.last_est,
            "det": self.last_det,
            "M": (self.start or {}).get("M"),
            "t_window": (self.start or {}).get("t_window"),
            "monitor": self.monitor,
        }

    def take(self, now: float) -> dict:
        p, self.pending = self.pending, self._empty()
        p["now"] = self.scalars(now)
        return p

    def snapshot(self, now: float) -> dict:
        return {
            "reset": True,
            "loop": [r + (None,) for r in self.loop],
            "est": list(self.est),
            "det": {k: list(v) for k, v in self.det.items()},
            "alerts": list(self.alerts),
            "events": list(self.events),
            "pushes": list(self.pushes),
            "now": self.scalars(now),
        }


class Views:
    """Every station seen on the bus (thread-safe: bus callbacks and the server's frames)."""

    def __init__(self, history_s: float = 60.0, decimate: int = 2, max_stations: int = 256):
        self.history_s, self.decimate, self.max_stations = history_s, decimate, max_stations
        self.stations: dict[str, StationView] = {}
        self.rejected: dict[str, int] = {}
        self.nodes: dict[str, set[str]] = {}  # station -> live node names
        self._lock = threading.Lock()

    def reject(self, reason: str) -> None:
        with self._lock:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def on_message(self, station: str, topic: str, payload: bytes | dict, rx: float) -> bool:
        """One bus message; False (and counted) when rejected."""
        schema = TOPIC_SCHEMA.get(topic)
        if schema is None:
            return False
        try:  # a replayed message (a dict) is checked as if it came from the bus
            msg = check(payload, schema) if isinstance(payload, dict) else decode(payload, schema)
            samples = loop_samples(msg) if topic == "loops" else [msg]
        except MessageError as exc:
            self.reject(exc.reason)
            return False
        if topic == "loops":  # each sample as a hoid.loop: one whose numbers are not finite is refused alone
            whole = [m for m in samples if all(is_number(m[k]) for k in ("t", "e", "u"))]
            for _ in range(len(samples) - len(whole)):
                self.reject("nonfinite")
            samples, topic = whole, "loop"
            if not samples:
                return False
        with self._lock:
            v = self.stations.get(station)
            if v is None:
                if len(self.stations) >= self.max_stations:
                    self.rejected["too_many_stations"] = self.rejected.get("too_many_stations", 0) + 1
                    return False
                v = self.stations[station] = StationView(station, self.history_s, self.decimate)
            for m in samples:
                v.add(topic, m, rx)
        return True

    def on_status(self, station: str, payload: bytes) -> bool:
        """A reply of the monitor's status queryable: the station's data quality."""
        try:
            msg = decode(payload, "hoid.status")
        except MessageError as exc:
            self.reject(exc.reason)
            return False
        rej: dict = msg["rejected"] if isinstance(msg.get("rejected"), dict) else {}
        summary: dict = {k: msg.get(k) for k in ("accepted", "missing", "gaps", "lost", "runs")}
        summary["rejected"] = sum(v for v in rej.values() if isinstance(v, int))
        est: dict = msg["estimator"] if isinstance(msg.get("estimator"), dict) else {}
        summary["healthy"] = est.get("healthy")
        with self._lock:
            v = self.stations.get(station)
            if v is not None:
                v.monitor = summary
        return True

    def on_token(self, station: str, name: str, alive: bool) -> None:
        with self._lock:
            s = self.nodes.setdefault(station, set())
            (s.add if alive else s.discard)(name)

    def frame(self, now: float) -> dict:
        with self._lock:
            return {
                "stations": {k: v.take(now) for k, v in self.stations.items()},
                "nodes": {k: sorted(v) for k, v in self.nodes.items()},
                "rejected": dict(self.rejected),
            }

    def snapshot(self, now: float) -> dict:
        with self._lock:
            return {
                "stations": {k: v.snapshot(now) for k, v in self.stations.items()},
                "nodes": {k: sorted(v) for k, v in self.nodes.items()},
                "rejected": dict(self.rejected),
            }

    def summary(self, now: float) -> dict:
        with self._lock:
            return {
                "stations": {k: v.scalars(now) for k, v in self.stations.items()},
                "nodes": {k: sorted(v) for k, v in self.nodes.items()},
                "rejected": dict(self.rejected),
            }
