"""One station's monitoring without any zenoh (the monitor node, :mod:`hoid_fsim.nodes.monitor`,
only moves bytes): :class:`StationMonitor` holds a :class:`~hoid_fsim.monitoring.stream.Monitor`
per run of the station's ``hoid/S/loop(s)`` stream, and decides what to publish on
``hoid/S/estimate`` and ``hoid/S/alert`` and what ``hoid/S/monitor/status`` answers;
:class:`StationBank` is the same for many stations, advanced in one compiled call per tick
(:mod:`.bank`); :class:`Ownership` says which monitor of a group serves a station.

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
new ``run``        a new run: fresh estimator and detectors (``runs`` += 1), at the sample time
                   of the run's start event (``dt``; without one, the monitor's ``--dt``); a
                   batched monitor runs every station at its ``--dt`` and raises a
                   ``stream_rate`` warning for a run that announces another
no sample for      ``stream_lost`` alert (also at once when the sim's or pilot's liveliness
``timeout`` s      token goes); ``stream_resumed`` when samples come back
flood              samples wait in a bounded FIFO (``max_queue``); when it is full the hub feels
                   the back-pressure (a publisher with congestion control DROP loses samples,
                   which then count as ``missing``; one with BLOCK is slowed down)
=================  ===========================================================================
"""

from __future__ import annotations

import hashlib
import math
from collections import deque

from ..bus.schema import MAX_LIST, REASONS, MessageError, decode, loads
from ..bus.wire import (
    LOOPS_EXTRA,
    announced_frequencies,
    clean,
    finite_or_none,
    is_number,
    loose_envelope,
    sample_time,
    unpack_loops,
)
from ..detect.lifecycle import AlertBook
from ..ident.d2c import Status
from ..ident.rls import F_KD, F_KE, F_STATUS, F_TAU, F_WNM, F_ZETA
from ..params import ESTIMATED
from .bank import BankSlot, MonitorBank
from .stream import Monitor, MonitorSpec

HEALTHY = (Status.OK, Status.IDLE)
_HEALTHY_CODES = frozenset(float(h.value) for h in HEALTHY)  # as the estimate rows hold them
_STATUS_NAMES = {s.value: s.name for s in Status}


class StationMonitor:
    """Sequencing, rejection and alerts for one station's loop stream (no I/O)."""

    def __init__(self, station: str, spec: MonitorSpec, make=None, fixed_dt: float | None = None, **changes):
        """``spec``: the monitor's settings (:func:`~hoid_fsim.monitoring.stream.monitor_factory`);
        ``changes``: fields of it changed for this station (e.g. ``timeout``). ``make``: what
        builds each run's monitor, ``(t0, freqs=None, dt_=None)`` (default the spec itself; a
        :class:`StationBank` gives its slots). ``fixed_dt``: the one sample time ``make``
        builds for (the batched monitor's); None: each run's monitor takes the sample time its
        start event announces."""
        spec = spec.with_(**changes) if changes else spec
        self.station, self.spec = station, spec
        self.make_monitor = make or spec
        self.fixed_dt = fixed_dt
        self.stream_dt: float | None = None  # the run's sample time from its start event
        self.timeout, self.max_gap = float(spec.timeout), int(spec.max_gap)
        self.health_after, self.estimate_every = float(spec.health_after), max(1, int(spec.estimate_every))
        self.rejected = {r: 0 for r in REASONS}
        self.rejected.update(duplicate=0, out_of_order=0)
        self.received = self.accepted = self.missing = self.gaps = self.runs = self.restarts = 0
        self.run: str | None = None
        self.freqs: list[float] | None = None  # the run's forcing frequencies (its start event)
        # the run's monitor: a Monitor per sample, a BankSlot in a StationBank (the same
        # sequencing and status names); None before the first run
        self.monitor: Monitor | BankSlot | None = None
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

    # ------------------------------------------------------------------ checkpoints
    #: what a station's own settings hold, not its state: a restored station keeps its own
    _CONFIG = frozenset(
        {
            "station",
            "spec",
            "make_monitor",
            "fixed_dt",
            "timeout",
            "max_gap",
            "health_after",
            "estimate_every",
            "settle",
        }
    )

    def state(self) -> dict:
        """The station's monitoring state: sequencing, counters, the alert book and the run's
        monitor (what a checkpoint holds, :mod:`.checkpoint`)."""
        return {k: v for k, v in vars(self).items() if k not in self._CONFIG}

    def restore(self, state: dict, now: float) -> None:
        """Continue from ``state`` (:meth:`state` of this station in another monitor of the same
        build and settings). ``now``: this process's clock (the stream's silence is timed from
        it: the writer's monotonic clock means nothing here)."""
        from .checkpoint import CheckpointError

        cur = self.state()
        if not isinstance(state, dict) or set(state) != set(cur):
            got = sorted(state) if isinstance(state, dict) else type(state).__name__
            raise CheckpointError("malformed", f"station state with fields {got}, not {sorted(cur)}")
        odd = [
            k
            for k, v in cur.items()
            if v is not None and state[k] is not None and type(v) is not type(state[k])
        ]
        if odd:
            raise CheckpointError(
                "malformed", f"station state whose {', '.join(sorted(odd))} are of other types"
            )
        self.__dict__.update(state)
        self.last_rx = now

    # ------------------------------------------------------------------ helpers
    def _core(self) -> Monitor | BankSlot:
        """The run's monitor (a run has begun: every admitted sample has one)."""
        if self.monitor is None:
            raise RuntimeError(f"station {self.station}: no run has started")
        return self.monitor

    def _stream(self) -> Monitor:
        """The run's per-sample monitor (this station is not in a :class:`StationBank`)."""
        m = self.monitor
        if not isinstance(m, Monitor):
            raise TypeError(f"station {self.station}: its monitor is batched ({type(m).__name__})")
        return m

    def _alert(self, out, kind, severity, text, **fields):
        out.append(("alert", dict(kind=kind, severity=severity, text=text, **fields)))

    @staticmethod
    def warm_up() -> None:
        """What a station's first alert would pay once per process (numpy's first median)."""
        AlertBook.warm_up()

    def _emitted(self, out: list) -> list:
        """``out`` as published: its alerts kept in the recent-alert list, in order."""
        self.alerts.extend(f for topic, f in out if topic == "alert")
        return out

    def _make(self, t0: float):
        if self.stream_dt is None:
            return self.make_monitor(t0, freqs=self.freqs)
        return self.make_monitor(t0, freqs=self.freqs, dt_=self.stream_dt)

    def _new_run(self, run: str, t: float, freqs=None, dt=None) -> None:
        self.run = run
        self.runs += 1
        self.freqs = freqs
        self.stream_dt = dt
        self.monitor = self._make(t)
        self.book = AlertBook(run, self.monitor.dt, settle=self.settle)
        self.last_seq = None
        self.recent.clear()
        self.ended = False
        self.bad_since, self.health_alerted, self.seen_ok = None, False, False

    # ------------------------------------------------------------------ input
    def samples(self, payload: bytes) -> list[tuple]:
        """The samples of one ``hoid/S/loop`` (``hoid.loop``: one) or ``hoid/S/loops``
        (``hoid.loops``: several) payload as ``(run, seq, t, e, u, bad)``; a rejected payload
        gives none and is counted by reason. ``bad``: a sample whose numbers are not finite
        (counted ``nonfinite``; it stands for a missing sample)."""
        try:
            msg = decode(payload)
        except MessageError as exc:
            self.received += 1
            if exc.reason != "nonfinite":
                self.rejected[exc.reason] += 1
                return []
            env = loose_envelope(payload)  # a NaN sample still has a valid envelope: a missing sample
            if env is None:
                self.rejected["malformed"] += 1
                return []
            self.rejected["nonfinite"] += 1
            return [(env.get("run", ""), env["seq"], env.get("t"), None, None, True)]
        name = msg["schema"]
        if name == "hoid.loop":
            self.received += 1
            return [(msg.get("run", ""), msg["seq"], msg["t"], msg["e"], msg["u"], False)]
        if name != "hoid.loops":
            self.received += 1
            self.rejected["schema"] += 1
            return []
        try:
            rows = unpack_loops(msg)
        except MessageError as exc:
            self.received += 1
            self.rejected[exc.reason] += 1
            return []
        self.received += len(rows)
        run = msg.get("run", "")
        out = []
        for seq, t, e, u in rows:
            bad = not (is_number(t) and is_number(e) and is_number(u))
            if bad:
                self.rejected["nonfinite"] += 1
            out.append((run, seq, t if is_number(t) else None, e, u, bad))
        return out

    def admit(self, run: str, seq: int, t, bad: bool, now: float, out: list) -> bool:
        """Sequencing of one sample: False if it is dropped (counted); otherwise the missing
        samples before it have been given to the monitor (or the monitor restarted) and the
        sample is the next one. A new ``run`` starts a fresh monitor."""
        if run != self.run:
            if bad:  # a rejected sample never starts a run (nor resets one)
                return False
            self._new_run(run, float(t))
        if self.last_seq is not None:
            if seq <= self.last_seq:
                self.rejected["duplicate" if seq in self.recent else "out_of_order"] += 1
                return False
            gap = seq - self.last_seq - 1
            if gap > 0:
                self.missing += gap
                self.gaps += 1
                if gap > self.max_gap:  # too long to bridge: start the estimator again
                    self.restarts += 1
                    m = self._core()
                    self.monitor = self._make(float(t) if not bad else m.t0 + seq * m.dt)
                else:
                    self._core().skip(gap)
        self.last_seq = seq
        self.recent.append(seq)
        self.last_rx = now
        if self.lost:
            self.lost = False
            self._alert(out, "stream_resumed", "info", "loop stream resumed", t=None if bad else t)
        return True

    def needs_fresh(self, run: str, seq: int, bad: bool) -> bool:
        """Whether this sample will start a fresh monitor (a new run, or a gap too long)."""
        if run != self.run:
            return not bad
        return self.last_seq is not None and seq - self.last_seq - 1 > self.max_gap

    def on_loop(self, payload: bytes, now: float) -> list[tuple[str, dict]]:
        """One ``hoid/S/loop`` (or ``loops``) payload -> messages to publish ``[(topic, fields)]``."""
        out: list[tuple[str, dict]] = []
        for run, seq, t, e, u, bad in self.samples(payload):
            if not self.admit(run, seq, t, bad, now, out):
                continue
            m = self._stream()
            if bad:
                m.skip(1)
                self._settled(out, t, None)
                continue
            self.accepted += 1
            self.last_t = t
            x = m.update(e, u)
            self._health(out, x.status, t)
            self._settled(out, t, x)
            for d in m.detectors:
                # the first alarm on its sample; later ones of a re-arming detector within 0.1 s
                # (a detector's events list is not rebuilt on every sample)
                if d.t_alarm is not None and (d.name not in self.book.count or seq % 10 == 0):
                    self._raise(out, d.name, d.events, t)
            if seq % self.estimate_every == 0:
                est = _estimate(seq, t, x.status.name, x.Ke, x.Kedot, x.wnm, x.zeta_nm, x.tau, m.views())
                out.append(("estimate", est))
        return self._emitted(out)

    def post(self, q: Queued, blk) -> list[tuple[str, dict]]:
        """The messages of a block of samples the batched monitor has just advanced (the same
        as :meth:`on_loop` would have given sample by sample). ``q``: the samples admitted
        since the last flush (:class:`Queued`); ``blk``: their :class:`~hoid_fsim.monitoring.bank.Block`."""
        rows = blk.rows
        n = len(q.seq)
        plain = q.n_bad == 0 and n == rows.shape[0]  # no gap, no bad sample: op j is row j
        if (  # the common block: estimates, and alerts that settle in it
            plain
            and not q.early
            and not blk.events
            and blk.healthy
            and not self.health_alerted
            and self.bad_since is None
        ):
            self.seen_ok = True
            settled = self.book.samples(q.t, blk.params)
            est = [
                (r, ("estimate", self._block_estimate(q, rows, r, views))) for r, views in blk.views.items()
            ]
            if not settled:
                return [m for _, m in est]
            merged = sorted(
                [(k, 2, ("alert", a)) for k, a in settled] + [(r, 4, m) for r, m in est], key=lambda x: x[:2]
            )  # stable: the book's order
            return self._emitted([m for _, _, m in merged])
        tagged: list[tuple[int, int, tuple[str, dict]]] = [(j, 0, m) for j, m in q.early]
        good = range(n) if plain else [j for j, b in enumerate(q.bad) if not b]
        if plain and blk.healthy and not self.health_alerted and self.bad_since is None:
            self.seen_ok = True
        elif good:
            codes = rows[:, F_STATUS].tolist()
            self._health_block([codes[q.row[j]] for j in good], [q.t[j] for j in good], good, tagged)
        # the alert book: every sample with a time, an alert raised at the sample it is seen
        if plain:
            booked, X, ts = good, blk.params, q.t
        else:
            booked = [j for j in range(n) if not q.bad[j] or is_number(q.t[j])]
            X = blk.params[[q.row[j] for j in booked]]
            ts = [float(q.t[j]) for j in booked]
        row_op = {q.row[j]: j for j in good} if (blk.events or blk.views) and not plain else None
        at = sorted(
            (((r if row_op is None else row_op[r]), name, evs) for r, name, evs in blk.events),
            key=lambda a: a[0],
        )  # stable: detector order
        pos = None if plain else {j: i for i, j in enumerate(booked)}
        i = 0
        for j, name, evs in [*at, (None, None, None)]:
            end = len(booked) if j is None else (j if pos is None else pos[j]) + 1
            for k, a in self.book.samples(ts[i:end], X[i:end]):
                tagged.append((booked[i + k], 2, ("alert", a)))
            i = end
            if j is not None and name is not None:  # evs: the detections new at this row
                tagged.extend((j, 3, ("alert", self.book.raise_(name, ev, q.t[j]))) for ev in evs or ())
        for r, views in blk.views.items():
            j = r if row_op is None else row_op[r]
            tagged.append((j, 4, ("estimate", self._block_estimate(q, rows, r, views, j))))
        tagged.sort(key=lambda x: (x[0], x[1]))
        return self._emitted([m for _, _, m in tagged])

    @staticmethod
    def _block_estimate(q: Queued, rows, r: int, views: dict, j: int | None = None) -> dict:
        """The estimate message of row ``r`` of a block (its sample: op ``j``, default ``r``)."""
        j = r if j is None else j
        v = rows[r].tolist()
        status = _STATUS_NAMES[int(v[F_STATUS])]
        return _estimate(q.seq[j], q.t[j], status, v[F_KE], v[F_KD], v[F_WNM], v[F_ZETA], v[F_TAU], views)

    def _health_block(self, codes: list, ts: list, js, tagged: list) -> None:
        """:meth:`_health` over a block of accepted samples (status ``codes``, times ``ts``, op
        indices ``js``), the same alerts at the same samples: only the samples where the
        health can change are looked at one by one (the first of each run of usable or unusable
        estimates, and the one where the unusable run reaches ``health_after``). Plain lists:
        a block is a few samples per station, where numpy's per-call cost dominates."""
        ok = [c in _HEALTHY_CODES for c in codes]
        n = len(ts)
        if not self.seen_ok and not any(ok):
            return
        if self.seen_ok and not self.health_alerted and self._quiet_block(ok, ts):
            return
        edges = [0, *(i for i in range(1, n) if ok[i] != ok[i - 1]), n]
        for a, b in zip(edges[:-1], edges[1:]):
            look = [a]
            if not ok[a] and self.seen_ok and not self.health_alerted:
                start = a + 1 if self.bad_since is None else a
                bad_since = float(ts[a]) if self.bad_since is None else self.bad_since
                wait = self.health_after
                late = next((r for r in range(start, b) if float(ts[r]) - bad_since >= wait), None)
                if late is not None:
                    look.append(late)
            for r in dict.fromkeys(look):
                h: list = []
                self._health(h, Status(int(codes[r])), ts[r])
                tagged.extend((js[r], 1, m) for m in h)

    def _quiet_block(self, ok: list, ts: list) -> bool:
        """The steady case of :meth:`_health_block`: estimates seen usable and no alert out,
        and no unusable run in the block that reaches ``health_after``; then no alert is due
        and only ``bad_since`` moves. False (nothing changed) otherwise."""
        since = self.bad_since if ok and not ok[0] else None  # a run that began in an earlier block
        for i, good in enumerate(ok):
            if good:
                since = None
                continue
            if since is None:
                since = float(ts[i])
            if float(ts[i]) - since >= self.health_after:
                return False
        self.bad_since = since
        return True

    def _raise(self, out, name: str, events, t: float) -> None:
        """A raised ``adaptation`` alert for each detection of ``name`` not alerted yet: one for
        a latching detector, one per change for a re-arming one (GLR); see
        :class:`~hoid_fsim.detect.lifecycle.AlertBook`."""
        for ev in events[self.book.count.get(name, 0) :]:
            out.append(("alert", self.book.raise_(name, ev, t)))

    def _settled(self, out, t, x) -> None:
        """The alerts that settle at this sample (``x`` None: a missing one)."""
        if not is_number(t):
            return
        for a in self.book.sample(float(t), x):
            out.append(("alert", a))

    def _health(self, out, status: Status, t: float) -> None:
        """Estimator health: an alert when no usable estimate for ``health_after`` s (after the
        first one), another when it recovers."""
        if status in HEALTHY:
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
                f"no usable estimate for {t - self.bad_since:.1f}s ({status.name})",
                t=t,
                status=status.name,
            )

    def on_event(self, msg: dict) -> list:
        out: list = []
        if msg.get("kind") == "start" and msg.get("run") != self.run:
            dt = sample_time(msg.get("dt"))
            fixed = self.fixed_dt
            if fixed is not None and dt is not None and abs(dt - fixed) > 1e-6 * fixed:
                self._alert(
                    out,
                    "stream_rate",
                    "warning",
                    f"run {msg['run']} samples at {1.0 / dt:.4g} Hz; this batched monitor takes every "
                    f"station at {1.0 / fixed:.4g} Hz (--dt {fixed:g}): its estimates and detections "
                    "are not valid; watch it with a per-sample monitor",
                    t=0.0,
                )
            own = dt if fixed is None else None
            freqs = announced_frequencies(msg.get("forcing_w"))
            self._new_run(msg["run"], float(msg.get("t") or 0.0), freqs, own)
        elif msg.get("kind") == "end" and msg.get("run") == self.run:
            self.ended = True
        return self._emitted(out)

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
        return self._emitted(out)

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
        return self._emitted(out)

    def status(self) -> dict:
        m = self.monitor
        est = None
        if m is not None:
            x = m.last
            est = {
                "samples": m.i,
                "status": x.status.name if x is not None else None,
                "rejected": dict(m.rejected),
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


def _estimate(seq: int, t: float, status: str, Ke, Kedot, wnm, zeta_nm, tau, views: dict) -> dict:
    """The fields of one ``hoid.estimate`` message."""
    return dict(
        sample=seq,
        t=t,
        status=status,
        Ke=finite_or_none(Ke),
        Kedot=finite_or_none(Kedot),
        wnm=finite_or_none(wnm),
        zeta_nm=finite_or_none(zeta_nm),
        tau=finite_or_none(tau),
        detectors={name: clean(v) for name, v in views.items()},
    )


class Queued:
    """The samples one station admitted since the batched monitor's last flush, as parallel
    lists: ``bad`` (a rejected sample standing for a missing one), ``row`` (its row in the
    bank's block), ``seq``, ``t``; ``early``: messages from admitting them ``[(index, msg)]``."""

    __slots__ = ("bad", "row", "seq", "t", "early", "n_bad")

    def __init__(self):
        self.bad: list[bool] = []
        self.row: list[int] = []
        self.seq: list[int] = []
        self.t: list = []
        self.early: list = []
        self.n_bad = 0

    def add(self, bad: bool, row: int, seq: int, t) -> None:
        self.bad.append(bad)
        self.row.append(row)
        self.seq.append(seq)
        self.t.append(t)
        self.n_bad += bad

    def extend(self, row0: int, seqs: list[int], ts: list[float]) -> None:
        n = len(seqs)
        self.bad.extend([False] * n)
        self.row.extend(range(row0, row0 + n))
        self.seq.extend(seqs)
        self.t.extend(ts)


class StationBank:
    """Many stations' :class:`StationMonitor` sequencing with their numerics batched
    (:class:`~hoid_fsim.monitoring.bank.MonitorBank`; no I/O): :meth:`feed` admits each sample as it
    arrives (every check and rejection as in :meth:`StationMonitor.on_loop`), :meth:`flush`
    advances every station's queued samples in one compiled call and returns the messages, the
    same as the per-sample path would have given. Anything that starts a fresh monitor (a new
    run, a gap too long, a run's start event) flushes first, so each block belongs to one run."""

    def __init__(self, spec: MonitorSpec, **changes):
        """``spec``: every station's monitor settings; ``changes``: fields of it changed."""
        self.spec = spec.with_(**changes) if changes else spec
        self.bank = MonitorBank(self.spec, every=self.spec.estimate_every)
        self.stations: dict[str, StationMonitor] = {}
        self._q: dict[str, Queued] = {}  # station -> the samples it admitted since the flush
        self._slots: dict = {}  # station -> its bank slot

    def station(self, name: str) -> StationMonitor:
        st = self.stations.get(name)
        if st is None:
            slot = self._slots[name] = self.bank.open()
            st = StationMonitor(
                name, self.spec, make=lambda t0, freqs=None: self.bank.reset(slot, t0), fixed_dt=self.bank.dt
            )
            self.stations[name] = st
        return st

    @staticmethod
    def _slot(st: StationMonitor) -> BankSlot:
        """A station's bank slot (every station of this bank has one once a run began)."""
        slot = st.monitor
        if not isinstance(slot, BankSlot):
            raise TypeError(f"station {st.station}: no bank slot ({type(slot).__name__})")
        return slot

    @staticmethod
    def _fast(st: StationMonitor, payload: bytes, now: float, q: Queued) -> bool:
        """The batched monitor's common case in one step: a ``hoid.loops`` message of finite
        samples that continue this run's stream with no gap (what :meth:`admit` would do for
        each of them, and then queue them on the station's bank slot). False, with nothing
        changed, for any other payload: it then goes sample by sample."""
        if b'"hoid.loops"' not in payload[:40] or st.lost or st.last_seq is None:
            return False
        try:
            msg = loads(payload)
            seqs, t, e, u = msg["seqs"], msg["t"], msg["e"], msg["u"]
        except (ValueError, TypeError, KeyError):
            return False
        stamp = msg.get("stamp")
        if (  # the envelope, as bus.schema.check has it; anything else: the slow path decides
            msg.get("schema") != "hoid.loops"
            or type(msg.get("version")) is not int
            or msg["version"] not in (1, 2)
            or (  # v2's further fields, as check has them (none: v1's nine fields are all there)
                (len(msg) != 9 or "run" not in msg)
                and (
                    any(type(v := msg.get(k, [])) is not list or len(v) > MAX_LIST for k in LOOPS_EXTRA)
                    or type(msg.get("truth", {})) is not dict
                )
            )
            or type(msg.get("seq")) is not int
            or msg["seq"] < 0
            or type(stamp) is not float
            or stamp - stamp != 0.0
            or type(seqs) is not list
            or type(t) is not list
            or type(e) is not list
            or type(u) is not list
            or len(seqs) > MAX_LIST
        ):
            return False
        n = len(seqs)
        if (
            msg.get("run", "") != st.run
            or n == 0
            or not (n == len(t) == len(e) == len(u))
            or seqs != list(range(st.last_seq + 1, st.last_seq + 1 + n))
            or {*map(type, t), *map(type, e), *map(type, u)} != {float}
            or not math.isfinite(sum(t) + sum(e) + sum(u))  # NaN or Inf anywhere (or huge: slow path)
        ):
            return False
        st.received += n
        st.accepted += n
        st.last_seq, st.last_t, st.last_rx = seqs[-1], t[-1], now
        st.recent.extend(seqs)
        slot = StationBank._slot(st)
        r0 = len(slot.seq)
        q.extend(r0, seqs, t)
        slot.e.extend(e)
        slot.u.extend(u)
        slot.seq.extend(seqs)
        return True

    def state(self, name: str) -> dict:
        """Station ``name``'s state for a checkpoint, its bank slot's rows included (nothing may
        be queued: :meth:`flush` first)."""
        st = self.stations[name]
        s = st.state()
        if st.monitor is not None:
            s["monitor"] = self.bank.slot_state(self._slot(st))
        return s

    def restore(self, name: str, state: dict, now: float) -> StationMonitor:
        """Station ``name`` continued from ``state`` (:meth:`state` in another batched monitor
        of this build and settings), in a slot of this bank."""
        st = self.station(name)
        slot = self._slots[name]
        own = dict(state) if isinstance(state, dict) else state
        ms = None
        if isinstance(own, dict):
            ms, own["monitor"] = own.get("monitor"), None
        try:
            if ms is not None:  # the slot first: a refused one leaves the station as it was
                self.bank.load_slot(slot, ms)
            st.restore(own, now)
        except Exception:
            self.release(name)  # the next sample starts it afresh
            raise
        st.monitor = None if ms is None else slot
        self._q.pop(name, None)
        return st

    def release(self, name: str) -> None:
        """Forget a station (another monitor watches it now); its slot is reused."""
        self.stations.pop(name, None)
        self._q.pop(name, None)
        slot = self._slots.pop(name, None)
        if slot is not None:
            self.bank.close(slot)

    def warm_up(self) -> None:
        """Compile (or load) the batched kernels on a slot of no station."""
        slot = self.bank.open()
        for i in range(64):
            slot.push(i, 0.01 * (i % 7), 0.001 * (i % 5))
        slot.skip(2)
        self.bank.run()
        self.bank.close(slot)

    def feed(self, name: str, payload: bytes, now: float) -> list[tuple[str, list]]:
        """Admit one payload's samples; returns messages only if a flush was needed first."""
        st = self.station(name)
        flushed: list[tuple[str, list]] = []
        q = self._q.get(name)
        if q is None:
            q = self._q[name] = Queued()
        if self._fast(st, payload, now, q):
            return flushed
        for run, seq, t, e, u, bad in st.samples(payload):
            if st.needs_fresh(run, seq, bad) and q.seq:
                flushed += self.flush()
                q = self._q[name] = Queued()
            early: list = []
            if not st.admit(run, seq, t, bad, now, early):
                continue
            slot = self._slot(st)
            q.early.extend((len(q.seq), m) for m in early)
            q.add(bad, len(slot.seq), seq, t)
            if bad:
                slot.skip(1)
            else:
                st.accepted += 1
                st.last_t = t
                slot.push(seq, e, u)
        return flushed

    def flush(self) -> list[tuple[str, list]]:
        """Advance every queued sample; the messages of each station ``[(station, out)]``."""
        if not self._q:
            return []
        blocks = self.bank.run()
        out = []
        for name, q in self._q.items():
            if q.seq:
                st = self.stations[name]
                out.append((name, st.post(q, blocks[self._slot(st).k])))
        self._q = {}
        return out


class Ownership:
    """Which live monitor of a group watches which station: rendezvous (highest random weight)
    hashing (no I/O). Every monitor computes the same owner from the same set of live members,
    with no messages between them; when a member leaves, only its stations move (each to the
    member with the next-highest weight), and when one joins it takes only the stations it now
    weighs highest on.

    >>> o = Ownership("m1", ["m1", "m2", "m3"])
    >>> owners = {s: o.owner(s) for s in ("a", "b", "c", "d", "e", "f")}
    >>> o2 = Ownership("m1", ["m1", "m3"])          # m2 left
    >>> all(o2.owner(s) == w for s, w in owners.items() if w != "m2")
    True
    """

    def __init__(self, me: str, members=()):
        self.me = me
        self.members = set(members) | {me}
        self._cache: dict[str, str] = {}
        self._heirs: dict[str, str | None] = {}

    @staticmethod
    def weight(member: str, station: str) -> int:
        return int.from_bytes(hashlib.blake2b(f"{member}\0{station}".encode(), digest_size=8).digest(), "big")

    def owner(self, station: str) -> str:
        w = self._cache.get(station)
        if w is None:
            w = self._cache[station] = max(self.members, key=lambda m: (self.weight(m, station), m))
        return w

    def heir(self, station: str) -> str | None:
        """The member that takes ``station`` over if its owner leaves (None if it is alone)."""
        if station not in self._heirs:
            rest = self.members - {self.owner(station)}
            self._heirs[station] = max(rest, key=lambda m: (self.weight(m, station), m)) if rest else None
        return self._heirs[station]

    def mine(self, station: str) -> bool:
        return self.owner(station) == self.me

    def update(self, members) -> None:
        self.members = set(members) | {self.me}
        self._cache.clear()
        self._heirs.clear()
