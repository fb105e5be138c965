"""The monitor node: one :class:`~hoid_fsim.monitor.Monitor` per station, fed from
``hoid/*/loop``, publishing ``hoid/S/estimate`` and ``hoid/S/alert``, answering
``hoid/S/monitor/status``.

:class:`StationMonitor` is the per-station core without any zenoh: it checks every payload,
keeps the sequence bookkeeping and decides what to publish; the node only moves bytes. What it
does with bad input (everything is counted in the status):

=================  ===========================================================================
input              handling
=================  ===========================================================================
malformed, wrong   rejected (reason ``malformed`` / ``schema`` / ``version`` / ``field``);
schema / version   the estimator never sees it
NaN / Inf / null   rejected (``nonfinite``); the sample counts as missing: the estimator
in e or u          refills its history, the detectors' clock moves on
duplicate seq      dropped (``duplicate``)
older seq          dropped (``out_of_order``): the ARX regression is causal
missing seqs       ``missing`` += gap; the estimator refills its history (theta, P kept); a
                   gap longer than ``max_gap`` samples restarts the station's estimator
new ``run``        a new run: fresh estimator and detectors (``runs`` += 1)
no sample for      ``stream_lost`` alert (also at once when the sim's or pilot's liveliness
``timeout`` s      token goes); ``stream_resumed`` when samples come back
flood              samples wait in a bounded FIFO (``max_queue``); when it is full the hub feels
                   the back-pressure (a publisher with congestion control DROP loses samples,
                   which then count as ``missing``; one with BLOCK is slowed down)
=================  ===========================================================================
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections import deque

from ..bus import keys
from ..bus.schema import REASONS, MessageError, decode, encode, encoding_for
from ..detect.lifecycle import AlertBook
from ..ident.d2c import Status
from ..monitor import Monitor
from ..params import ESTIMATED
from .base import Outlet, undeclare

HEALTHY = (Status.OK, Status.IDLE)


class StationMonitor:
    """Sequencing, rejection and alerts for one station's loop stream (no I/O)."""

    def __init__(
        self,
        station: str,
        make_monitor,
        timeout: float = 1.0,
        max_gap: int = 500,
        health_after: float = 2.0,
        estimate_every: int = 1,
    ):
        self.station = station
        self.make_monitor = make_monitor  # (t0, freqs=None) -> Monitor: hoid_fsim.monitor.monitor_factory
        self.timeout, self.max_gap = float(timeout), int(max_gap)
        self.health_after, self.estimate_every = float(health_after), max(1, int(estimate_every))
        self.rejected = {r: 0 for r in REASONS}
        self.rejected.update(duplicate=0, out_of_order=0)
        self.received = self.accepted = self.missing = self.gaps = self.runs = self.restarts = 0
        self.run: str | None = None
        self.freqs: list[float] | None = None  # the run's forcing frequencies (its start event)
        self.monitor: Monitor | None = None
        self.last_seq: int | None = None
        self.last_t: float | None = None
        self.last_rx: float | None = None
        self.recent: deque = deque(maxlen=256)
        self.lost = False
        self.ended = False
        self.book = AlertBook("", 0.01)  # the run's adaptation alerts, raised and settled
        self.settle = 10.0  # [s] from raised to settled
        self.alerts: deque = deque(maxlen=50)
        self.bad_since: float | None = None  # sample time the estimate went unhealthy
        self.health_alerted = False
        self.seen_ok = False

    # ------------------------------------------------------------------ helpers
    def _alert(self, out, kind, severity, text, **fields):
        a = dict(kind=kind, severity=severity, text=text, **fields)
        self.alerts.append(a)
        out.append(("alert", a))

    def _new_run(self, run: str, t: float, freqs=None) -> None:
        self.run = run
        self.runs += 1
        self.freqs = freqs
        self.monitor = self.make_monitor(t, freqs=freqs)
        self.book = AlertBook(run, self.monitor.dt, settle=self.settle)
        self.last_seq = None
        self.recent.clear()
        self.ended = False
        self.bad_since, self.health_alerted, self.seen_ok = None, False, False

    # ------------------------------------------------------------------ input
    def on_loop(self, payload: bytes, now: float) -> list[tuple[str, dict]]:
        """One ``hoid/S/loop`` payload -> messages to publish ``[(topic, fields)]``."""
        out: list[tuple[str, dict]] = []
        self.received += 1
        try:
            msg = decode(payload, "hoid.loop")
        except MessageError as exc:
            if exc.reason != "nonfinite":
                self.rejected[exc.reason] += 1
                return out
            msg = _loose(payload)  # a NaN sample still has a valid envelope: a missing sample
            if msg is None:
                self.rejected["malformed"] += 1
                return out
            self.rejected["nonfinite"] += 1
            bad = True
        else:
            bad = False
        run, seq = msg.get("run", ""), msg["seq"]
        if run != self.run:
            if bad:  # a rejected sample never starts a run (nor resets one)
                return out
            self._new_run(run, float(msg["t"]))
        if self.last_seq is not None:
            if seq <= self.last_seq:
                self.rejected["duplicate" if seq in self.recent else "out_of_order"] += 1
                return out
            gap = seq - self.last_seq - 1
            if gap > 0:
                self.missing += gap
                self.gaps += 1
                if gap > self.max_gap:  # too long to bridge: start the estimator again
                    self.restarts += 1
                    self.monitor = self.make_monitor(
                        float(msg["t"]) if not bad else self.monitor.t0 + seq * self.monitor.dt,
                        freqs=self.freqs,
                    )
                else:
                    self.monitor.skip(gap)
        self.last_seq = seq
        self.recent.append(seq)
        self.last_rx = now
        if self.lost:
            self.lost = False
            self._alert(out, "stream_resumed", "info", "loop stream resumed", t=None if bad else msg["t"])
        if bad:
            self.monitor.skip(1)
            self._settled(out, msg.get("t"), None)
            return out
        self.accepted += 1
        self.last_t = msg["t"]
        m = self.monitor
        x = m.update(msg["e"], msg["u"])
        self._health(out, x, msg["t"])
        self._settled(out, msg["t"], x)
        for d in m.detectors:
            # the first alarm on its sample; later ones of a re-arming detector within 0.1 s
            # (a detector's events list is not rebuilt on every sample)
            if d.t_alarm is not None and (d.name not in self.book.count or seq % 10 == 0):
                self._adaptations(out, d, msg["t"])
        if seq % self.estimate_every == 0:
            out.append(
                (
                    "estimate",
                    dict(
                        sample=seq,
                        t=msg["t"],
                        status=x.status.name,
                        Ke=_fin(x.Ke),
                        Kedot=_fin(x.Kedot),
                        wnm=_fin(x.wnm),
                        zeta_nm=_fin(x.zeta_nm),
                        tau=_fin(x.tau),
                        detectors={name: _clean(v) for name, v in m.views().items()},
                    ),
                )
            )
        return out

    def _adaptations(self, out, d, t: float) -> None:
        """A raised ``adaptation`` alert for each detection of ``d`` not alerted yet: one for a
        latching detector, one per change for a re-arming one (GLR); see
        :class:`~hoid_fsim.detect.lifecycle.AlertBook`."""
        for ev in d.events[self.book.count.get(d.name, 0) :]:
            a = self.book.raise_(d.name, ev, t)
            self.alerts.append(a)
            out.append(("alert", a))

    def _settled(self, out, t, x) -> None:
        """The alerts that settle at this sample (``x`` None: a missing one)."""
        if t is None or not isinstance(t, (int, float)):
            return
        for a in self.book.sample(float(t), x):
            self.alerts.append(a)
            out.append(("alert", a))

    def _health(self, out, x, t: float) -> None:
        """Estimator health: an alert when no usable estimate for ``health_after`` s (after the
        first one), another when it recovers."""
        if x.status in HEALTHY:
            self.seen_ok = True
            self.bad_since = None
            if self.health_alerted:
                self.health_alerted = False
                self._alert(out, "estimator_health", "info", "estimates usable again", t=t)
            return
        if not self.seen_ok:
            return
        if self.bad_since is None:
            self.bad_since = t
        elif not self.health_alerted and t - self.bad_since >= self.health_after:
            self.health_alerted = True
            self._alert(
                out,
                "estimator_health",
                "warning",
                f"no usable estimate for {t - self.bad_since:.1f}s ({x.status.name})",
                t=t,
                status=x.status.name,
            )

    def on_event(self, msg: dict) -> list:
        out: list = []
        if msg.get("kind") == "start" and msg.get("run") != self.run:
            self._new_run(msg["run"], float(msg.get("t") or 0.0), _frequencies(msg.get("forcing_w")))
        elif msg.get("kind") == "end" and msg.get("run") == self.run:
            self.ended = True
        return out

    def node_left(self, name: str, now: float) -> list:
        """A liveliness token of this station went away."""
        out: list = []
        if name in ("sim", "pilot", "display") and self.run is not None and not self.ended and not self.lost:
            self.lost = True
            self._alert(
                out,
                "stream_lost",
                "critical",
                f"loop stream lost ({name} node left)",
                t=self.last_t,
                reason=f"{name} left",
            )
        return out

    def watchdog(self, now: float) -> list:
        """A ``stream_lost`` alert when no sample for ``timeout`` s (of a run not ended)."""
        out: list = []
        if self.run is None or self.ended or self.lost or self.last_rx is None:
            return out
        last = self.last_rx
        if now - last > self.timeout:
            self.lost = True
            self._alert(
                out,
                "stream_lost",
                "critical",
                f"loop stream lost (no sample for {now - last:.1f}s)",
                t=self.last_t,
                reason="timeout",
            )
        return out

    def status(self) -> dict:
        m = self.monitor
        est = None
        if m is not None:
            x = m.last
            est = {
                "samples": m.i,
                "status": x.status.name if x is not None else None,
                "rejected": dict(m.est.rejected),
                "nk": m.nk,
                "healthy": not self.health_alerted,
                "last": None if x is None else {k: getattr(x, k) for k in ESTIMATED},
            }
        return dict(
            station=self.station,
            run=self.run,
            received=self.received,
            accepted=self.accepted,
            rejected=dict(self.rejected),
            missing=self.missing,
            gaps=self.gaps,
            runs=self.runs,
            restarts=self.restarts,
            last_seq=self.last_seq,
            last_t=self.last_t,
            lost=self.lost,
            ended=self.ended,
            estimator=est,
            detections={
                d.name: {"t_d": d.t_d, "t_alarm": d.t_alarm} for d in (m.detectors if m is not None else [])
            },
            alerts=list(self.alerts),
            adaptations=list(self.book.alerts.values()),
        )


def _frequencies(w) -> list[float] | None:
    """The start event's forcing frequencies [rad/s], or None (the paper's) when absent or not a
    list of positive finite numbers."""
    if not isinstance(w, list) or not w or len(w) > 64:
        return None
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and 0 < x < 1e4 for x in w):
        return None
    return [float(x) for x in w]


def _fin(x: float):
    """A finite float, else None (so that the strict JSON encoder takes its fast path)."""
    return x if x - x == 0.0 else None


def _clean(d: dict) -> dict:
    return {k: (_fin(v) if type(v) is float else v) for k, v in d.items()}


def _loose(payload: bytes) -> dict | None:
    """The envelope of a sample whose numbers are not finite (None if even that is broken)."""
    try:
        msg = json.loads(payload)
    except ValueError:
        return None
    if not isinstance(msg, dict):
        return None
    seq, run = msg.get("seq"), msg.get("run", "")
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0 or not isinstance(run, str):
        return None
    msg.setdefault("run", "")
    return msg


class MonitorNode:
    """Serves every station on the bus (``hoid/<pattern>/loop``) from one process."""

    name = "monitor"

    def __init__(
        self,
        session,
        make_monitor,
        stations: str = "*",
        timeout: float = 1.0,
        max_stations: int = 1024,
        max_queue: int = 100_000,
        estimate_every: int = 1,
    ):
        import zenoh

        self.session, self.make_monitor = session, make_monitor
        self.timeout, self.max_stations, self.max_queue = timeout, max_stations, max_queue
        self.estimate_every = estimate_every
        self.stations: dict[str, StationMonitor] = {}
        self.pubs: dict[tuple[str, str], Outlet] = {}  # (station, topic) -> its publisher
        self.unroutable = 0
        self.over_limit = 0
        self._key_station: dict[str, str] = {}
        self.stop = threading.Event()
        self._lock = threading.Lock()
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.processed = 0
        self.queries = 0
        self._warm_up()
        pat = f"{keys.ROOT}/{stations}"
        # samples wait in zenoh's own FIFO (no Python callback per sample, no GIL ping-pong);
        # when it is full the hub feels the back-pressure
        self._loop_sub = session.declare_subscriber(f"{pat}/loop", zenoh.handlers.FifoChannel(max_queue))
        self._event_sub = session.declare_subscriber(f"{pat}/event", zenoh.handlers.FifoChannel(1024))
        self._subs = [
            self._loop_sub,
            self._event_sub,
            session.liveliness().declare_subscriber(f"{pat}/node/*", self._on_token, history=True),
            session.declare_queryable(f"{pat}/monitor/status", self._on_query),
        ]
        self._zenoh = zenoh
        self._token = session.liveliness().declare_token(
            keys.node_token(keys.ANY_STATION if stations == "*" else stations, "monitor")
        )

    def _warm_up(self) -> None:
        """Compile the numerical kernels before the node is announced (the first real sample
        must not wait seconds for the JIT)."""
        m = self.make_monitor(0.0)
        for i in range(64):
            m.update(0.01 * (i % 7), 0.001 * (i % 5))
        m.skip(2)

    # -------------------------------------------------------------- zenoh threads
    def _on_token(self, sample) -> None:
        try:
            station, rest = keys.split(str(sample.key_expr))
        except ValueError:
            return
        if sample.kind == self._zenoh.SampleKind.DELETE:
            self._q.put(("left", str(sample.key_expr), rest.rsplit("/", 1)[-1].encode(), time.monotonic()))

    def _on_query(self, query) -> None:
        with self._lock:
            for name, st in list(self.stations.items()):
                k = keys.status_key(name)
                if self._zenoh.KeyExpr(k).intersects(query.key_expr):
                    body = dict(
                        schema="hoid.status",
                        version=1,
                        seq=self.queries,
                        stamp=time.time(),
                        node=self.node_status(),
                    )
                    body.update(st.status())
                    body["run"] = st.run or ""
                    self.queries += 1
                    query.reply(k, encode(body), encoding=self._zenoh.Encoding(encoding_for("hoid.status")))

    # -------------------------------------------------------------- worker
    def station(self, name: str) -> StationMonitor | None:
        st = self.stations.get(name)
        if st is None:
            if len(self.stations) >= self.max_stations:
                self.over_limit += 1
                return None
            st = StationMonitor(name, self.make_monitor, self.timeout, estimate_every=self.estimate_every)
            self.stations[name] = st
        return st

    def node_status(self) -> dict:
        return {
            "stations": len(self.stations),
            "unroutable": self.unroutable,
            "station_limit": self.over_limit,
            "processed": self.processed,
        }

    def _publish(self, station: str, items) -> None:
        st = self.stations.get(station)
        for topic, fields in items:
            out = self.pubs.get((station, topic))
            if out is None:
                out = self.pubs[(station, topic)] = Outlet(
                    self.session, keys.key(station, topic), f"hoid.{topic}"
                )
            out.run = (st.run if st else "") or ""
            out.put(**fields)

    def handle(self, topic: str, key_expr: str, payload: bytes, now: float) -> None:
        station = self._key_station.get(key_expr)
        if station is None:
            try:
                station, _ = keys.split(key_expr)
            except ValueError:
                self.unroutable += 1
                return
            if len(self._key_station) < 65536:  # a key seen once is parsed once
                self._key_station[key_expr] = station
        with self._lock:
            st = self.station(station) if topic != "left" else self.stations.get(station)
            if st is None:
                return
            if topic == "loop":
                out = st.on_loop(payload, now)
            elif topic == "event":
                try:
                    out = st.on_event(decode(payload, "hoid.event"))
                except MessageError:
                    out = []
            else:  # "left"
                out = st.node_left(payload.decode(), now)
            self.processed += 1
        if out:
            self._publish(station, out)

    def serve(self, until=None, tick: float = 0.1) -> None:
        """Process messages until :attr:`stop` (or ``until()`` is true); the watchdog runs every
        ``tick`` seconds."""
        loop_sub, event_sub, ctl = self._loop_sub, self._event_sub, self._q
        mono = time.monotonic
        next_tick = mono() + tick
        while not self.stop.is_set() and not (until and until()):
            n = 0
            while n < 2000:
                sample = loop_sub.try_recv()
                if sample is None:
                    break
                self.handle("loop", str(sample.key_expr), sample.payload.to_bytes(), mono())
                n += 1
            while (sample := event_sub.try_recv()) is not None:
                self.handle("event", str(sample.key_expr), sample.payload.to_bytes(), mono())
                n += 1
            while not ctl.empty():
                self.handle(*ctl.get_nowait())
                n += 1
            now = mono()
            if now >= next_tick:
                next_tick = now + tick
                with self._lock:
                    due = [(s, st.watchdog(now)) for s, st in self.stations.items()]
                for s, out in due:
                    if out:
                        self._publish(s, out)
            if n == 0:
                time.sleep(0.0005)

    def close(self) -> None:
        for o in self.pubs.values():
            o.close()
        undeclare(*self._subs, self._token)
