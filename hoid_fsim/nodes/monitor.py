"""The monitor node: it serves every station of ``hoid/*/loop(s)`` (or a pattern, or its share of
a group's), with one :class:`~hoid_fsim.monitoring.station.StationMonitor` per station (or a
:class:`~hoid_fsim.monitoring.station.StationBank` for many), publishing what they decide on
``hoid/S/estimate`` and ``hoid/S/alert`` and answering ``hoid/S/monitor/status``. Sessions,
ownership and publishing only: what the monitor does with each message is in
:mod:`hoid_fsim.monitoring.station` (its table of bad input and faults is there)."""

from __future__ import annotations

import os
import queue
import socket
import threading
import time

from ..bus import keys
from ..bus.schema import MessageError, decode, encode, encoding_for
from ..monitoring.checkpoint import CheckpointError
from ..monitoring.handover import Handover
from ..monitoring.station import Ownership, StationBank, StationMonitor
from ..monitoring.stream import MonitorSpec
from .base import Outlet, freeze_survivors, undeclare

#: the batched monitor's drain window, in multiples of its last advance's time (see
#: :meth:`MonitorNode.serve`): receiving a block costs about what advancing it does
DRAIN_K = 2.0


class MonitorNode:
    """Serves every station on the bus (``hoid/<pattern>/loop``) from one process."""

    name = "monitor"

    def __init__(
        self,
        session,
        spec: MonitorSpec,
        stations: str = "*",
        max_stations: int = 1024,
        max_queue: int = 100_000,
        batch: bool = False,
        out_session=None,
        group: str | None = None,
        member: str | None = None,
        checkpoint_every: float = 5.0,
    ):
        """``spec``: every setting of the stations' monitors (:class:`MonitorSpec`, from
        :func:`~hoid_fsim.monitoring.stream.monitor_factory`). ``batch``: a
        :class:`StationBank` advances every station's samples of a tick in one compiled call
        (the same messages as per sample). ``out_session``: a second session to
        publish estimates and alerts on (measured: a session that both receives thousands of
        samples a second and publishes thousands of messages spends about a core in zenoh's own
        threads; two sessions, a few percent); default the one session.

        ``group``: monitors started with the same group (on any host of the zenoh mesh) share
        the stations of ``stations`` between them (:class:`Ownership` over the members'
        liveliness tokens ``hoid/_all/monitors/GROUP/MEMBER``); when one leaves, the others
        take its stations over at their next sample, with a ``monitor_takeover`` alert.
        ``member``: this monitor's name (default host-pid). ``checkpoint_every``: [s] between
        the checkpoints of each station this member owns (``hoid/_all/monitors/GROUP/state/S``);
        the member that would inherit a station keeps the last one and the station's messages
        since, and resumes from them at a takeover; a rebalance hands the state over at once
        (:mod:`~hoid_fsim.monitoring.handover`); 0: no checkpoints, the new owner starts the
        station afresh."""
        import zenoh

        self.session, self.spec = session, spec
        self.out_session = out_session if out_session is not None else session
        self.max_stations, self.max_queue = max_stations, max_queue
        self.bank = StationBank(spec) if batch else None
        self.stations: dict[str, StationMonitor] = self.bank.stations if self.bank else {}
        self.pubs: dict[tuple[str, str], Outlet] = {}  # (station, topic) -> its publisher
        self.unroutable = 0
        self.over_limit = 0
        self._key_station: dict[str, str] = {}
        self.stop = threading.Event()
        self._lock = threading.Lock()
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.processed = 0
        self.queries = 0
        self.group = group
        self.member = member or f"{socket.gethostname()}-{os.getpid()}"
        keys.check_station(self.member)
        self.owners = Ownership(self.member) if group else None
        self.foreign: dict[str, str] = {}  # station -> the member that owned it when last seen
        self.released = self.taken = 0
        self.handover = (
            Handover(spec, "bank" if batch else "stream", self.member, checkpoint_every)
            if group is not None and checkpoint_every
            else None
        )
        self._ckpt_pubs: dict = {}
        self._warm_up()
        pat = f"{keys.ROOT}/{stations}"
        # samples wait in zenoh's own FIFO (no Python callback per sample, no GIL ping-pong);
        # when it is full the hub feels the back-pressure
        self._loop_sub = session.declare_subscriber(f"{pat}/loop", zenoh.handlers.FifoChannel(max_queue))
        self._loops_sub = session.declare_subscriber(f"{pat}/loops", zenoh.handlers.FifoChannel(max_queue))
        self._event_sub = session.declare_subscriber(f"{pat}/event", zenoh.handlers.FifoChannel(1024))
        self._subs = [
            self._loop_sub,
            self._loops_sub,
            self._event_sub,
            session.liveliness().declare_subscriber(f"{pat}/node/*", self._on_token, history=True),
            session.declare_queryable(f"{pat}/monitor/status", self._on_query),
        ]
        self._zenoh = zenoh
        self._token = session.liveliness().declare_token(
            keys.node_token(keys.ANY_STATION if stations == "*" else stations, "monitor")
        )
        # the handover's subscriptions exist before this member is announced: a member that lets
        # stations go to it at once sends their final checkpoints and its notice on them
        self._ckpt_sub = self._alert_sub = self._handed_sub = None
        if self.handover is not None:
            assert group is not None
            base = keys.group_base(group)
            # a ring as long as the stations a monitor may own (each checkpoint about 0.25 MB): a
            # rebalance's burst of final checkpoints fits, a stalled loop drops old ones
            self._ckpt_sub = session.declare_subscriber(
                f"{base}/state/*", zenoh.handlers.RingChannel(max(64, max_stations))
            )
            # the other members' notices after a rebalance (Handover.notice)
            self._handed_sub = session.declare_subscriber(f"{base}/handed/*", zenoh.handlers.FifoChannel(256))
            # the owners' alerts of the stations this member would inherit: a replay after a
            # takeover does not say again what the old owner said
            self._alert_sub = session.declare_subscriber(f"{pat}/alert", zenoh.handlers.FifoChannel(4096))
            self._subs += [self._ckpt_sub, self._alert_sub, self._handed_sub]
        if group is not None:
            base = keys.group_base(group)
            # the members alive now, before the first sample is served (a monitor that starts
            # must not take every station for itself until it hears of the others)
            self._members = {
                str(r.ok.key_expr).rsplit("/", 1)[-1]
                for r in session.liveliness().get(f"{base}/*", timeout=2.0)
                if r.ok is not None
            }
            if self.member in self._members:  # two monitors of one name would both serve its stations
                raise ValueError(
                    f"a monitor named {self.member!r} is already live in group {group!r} "
                    "(give each monitor its own --member)"
                )
            if self.owners is not None:
                self.owners.update(self._members)
            self._subs.append(
                session.liveliness().declare_subscriber(f"{base}/*", self._on_member, history=True)
            )
            self._member_token = session.liveliness().declare_token(f"{base}/{self.member}")
            self._subs.append(self._member_token)

    def _warm_up(self) -> None:
        """Compile the numerical kernels before the node is announced (the first real sample
        must not wait seconds for the JIT)."""
        m = self.spec(0.0)
        for i in range(64):
            m.update(0.01 * (i % 7), 0.001 * (i % 5))
        m.skip(2)
        if self.bank is not None:
            self.bank.warm_up()
        StationMonitor.warm_up()

    # -------------------------------------------------------------- zenoh threads
    def _on_token(self, sample) -> None:
        try:
            station, rest = keys.split(str(sample.key_expr))
        except ValueError:
            return
        if sample.kind == self._zenoh.SampleKind.DELETE:
            self._q.put(("left", str(sample.key_expr), rest.rsplit("/", 1)[-1].encode(), time.monotonic()))

    def _on_member(self, sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        if sample.kind == self._zenoh.SampleKind.DELETE:
            self._members.discard(name)
        else:
            self._members.add(name)
        self._q.put(("members", "", b"", time.monotonic()))

    def _rebalance(self) -> list:
        """The group's membership changed: stations no longer ours are let go (their next
        owner takes them over); the previous owner of every station is remembered, so that the
        one who takes it over can say from whom."""
        assert self.owners is not None
        before = {st: self.owners.owner(st) for st in (*self.stations, *self.foreign)}
        self.owners.update(self._members)
        if self.handover is not None:
            self.handover.forget(self.owners.members)
        out = []
        handed: dict[str, list[str]] = {}  # member -> the stations whose state this one sent it
        leaving = [st for st in before if not self.owners.mine(st) and st in self.stations]
        if self.bank is not None and leaving:
            out += self.bank.flush()  # every station's queued samples: none of their messages lost
        for st, prev in before.items():
            if self.owners.mine(st):
                continue
            self.foreign[st] = prev
            if self.handover is not None and self.member not in (self.owners.heir(st), self.owners.owner(st)):
                self.handover.drop(st)  # neither this member's to own nor to inherit now
            if st in self.stations:
                how = "estimator restarted"
                new = self.owners.owner(st)
                if self.handover is not None and self._send_state(st, final=True):
                    how = "its state handed over"
                    handed.setdefault(new, []).append(st)
                if self.bank is not None:
                    self.bank.release(st)
                else:
                    del self.stations[st]
                self.released += 1
                text = f"monitor {new} takes over from {self.member} (rebalanced): {how}"
                out.append(
                    (st, [("alert", dict(kind="monitor_takeover", severity="info", text=text, t=None))])
                )
        if self.handover is not None and self.group is not None:
            # after the final checkpoints, on the same session (so it arrives after them): a
            # joiner takes at once the stations of which no state comes from this member
            notice = self.handover.notice(self.owners.members, handed)
            self.out_session.put(keys.handed_key(self.group, self.member), notice)
        return out

    def _owned(self, station: str, topic: str, payload: bytes, now: float) -> str | bool | None:
        """False if another member of the group watches ``station`` (its message is kept if
        this member would inherit the station); else the member this one takes it over from
        now (``"?NAME"``: NAME may have watched it, this member did not see it do so), or None
        (no takeover)."""
        if self.owners is None or station in self.stations:
            return None
        if not self.owners.mine(station):
            self.foreign[station] = self.owners.owner(station)
            if self.handover is not None and self.owners.heir(station) == self.member:
                self.handover.foreign(station, topic, payload, now)
            return False
        prev = self.foreign.get(station)
        if self.handover is None:
            return self.foreign.pop(station, None)
        # a station this member never saw may be another's that lets it go because this member
        # joined: the one it would have without this member (its heir now)
        was = prev or self.owners.heir(station)
        if (
            was is not None
            and was in self.owners.members
            and not self.handover.ready(station, was, now, self.owners.members)
        ):
            self.handover.foreign(station, topic, payload, now)  # its final state is on the way
            return False
        self.foreign.pop(station, None)
        return prev or f"?{was or ''}"

    def _take_over(self, station: str, prev: str, now: float) -> list:
        """Station ``station`` is this member's now (``prev`` watched it; ``"?NAME"``: NAME may
        have): resume from its checkpoint and replay the messages since (a fresh start without
        one). Publishes the takeover alert (none for a station that no member was seen to watch
        and no checkpoint came of); returns the replay's messages ``[(station, out)]``."""
        how: str | None = "estimator restarted"
        replay: list[tuple[str, bytes]] = []
        seen = not prev.startswith("?")
        prev = prev.lstrip("?")
        if self.handover is not None:
            how, replay = self.handover.resume(station, lambda state: self._restore(station, state, now), now)
            if how is None and seen:
                how = "estimator restarted (no checkpoint of it)"
        st = self.stations[station]
        if prev and how is not None:  # said before the replay, which may take some ms
            self.taken += 1
            left = prev not in self.owners.members if self.owners is not None else True
            why = "it left" if left else "rebalanced"
            text = f"monitor {self.member} took over from {prev} ({why}): {how}"
            alert = dict(kind="monitor_takeover", severity="warning" if left else "info", text=text, t=None)
            st.alerts.append(alert)
            self._publish(station, [("alert", alert)])
        # messages from before the checkpoint's sample are the old owner's, already counted:
        # dropping them is not a rejection of this stream's input
        dup = (st.rejected["duplicate"], st.rejected["out_of_order"])
        said = set()  # the alerts the old owner published since its checkpoint
        for topic, payload in replay:
            if topic == "alert":
                try:
                    m = decode(payload, "hoid.alert")
                except MessageError:
                    continue
                if m.get("id"):
                    said.add((m["id"], m.get("state")))
        outs: list = []
        for topic, payload in replay:
            if topic == "alert":
                continue
            if topic == "event":
                if self.bank is not None:
                    outs += self.bank.flush()
                try:
                    outs.append((station, st.on_event(decode(payload, "hoid.event"))))
                except MessageError:
                    pass
            elif self.bank is not None:
                outs += self.bank.feed(station, payload, now)
            else:
                outs.append((station, st.on_loop(payload, now)))
        if self.bank is not None and replay:
            outs += self.bank.flush()
        st.rejected["duplicate"], st.rejected["out_of_order"] = dup
        if said:
            fresh = lambda t, m: not (t == "alert" and (m.get("id"), m.get("state")) in said)  # noqa: E731
            outs = [(s, [(t, m) for t, m in o if s != station or fresh(t, m)]) for s, o in outs]
        return outs

    def _restore(self, station: str, state, now: float) -> None:
        """``station`` continued from a checkpoint's state; one that does not fit leaves it
        fresh (a CheckpointError says why)."""
        try:
            if self.bank is not None:
                self.bank.restore(station, state, now)
            else:
                self.stations[station].restore(state, now)
        except Exception as exc:
            self.stations.pop(station, None)
            self.station(station)
            if isinstance(exc, CheckpointError):
                raise
            raise CheckpointError(
                "malformed", f"checkpoint state that does not fit ({type(exc).__name__}: {exc})"
            ) from None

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
            if self.bank is not None:
                return self.bank.station(name)
            st = StationMonitor(name, self.spec)
            self.stations[name] = st
        return st

    def node_status(self) -> dict:
        return {
            "stations": len(self.stations),
            "member": self.member,
            "group": self.group,
            "members": sorted(self.owners.members) if self.owners else None,
            "taken_over": self.taken,
            "released": self.released,
            "unroutable": self.unroutable,
            "station_limit": self.over_limit,
            "processed": self.processed,
            "handover": self.handover.status() if self.handover is not None else None,
        }

    def _publish(self, station: str, items) -> None:
        st = self.stations.get(station)
        for topic, fields in items:
            out = self.pubs.get((station, topic))
            if out is None:
                out = self.pubs[(station, topic)] = Outlet(
                    self.out_session, keys.key(station, topic), f"hoid.{topic}"
                )
            out.run = (st.run if st else "") or ""
            out.put(**fields)

    def handle(self, topic: str, key_expr: str, payload: bytes, now: float) -> None:
        if topic == "members":
            with self._lock:
                moved = self._rebalance()
            for s, o in moved:
                if o:
                    self._publish(s, o)
            return
        station = self._key_station.get(key_expr)
        if station is None:
            try:
                station, _ = keys.split(key_expr)
            except ValueError:
                self.unroutable += 1
                return
            if len(self._key_station) < 65536:  # a key seen once is parsed once
                self._key_station[key_expr] = station
        flushed: list = []
        with self._lock:
            if topic == "left":
                st = self.stations.get(station)
            else:
                prev = self._owned(station, topic, payload, now)
                if prev is False:
                    return
                st = self.station(station)
                if st is not None and isinstance(prev, str):
                    flushed = self._take_over(station, prev, now)
            if st is None:
                return
            if topic == "loop" and self.bank is not None:
                flushed += self.bank.feed(station, payload, now)
                out = []
            elif topic == "loop":
                out = st.on_loop(payload, now)
            else:
                if self.bank is not None:  # what came before it is advanced first
                    flushed += self.bank.flush()
                if topic == "event":
                    try:
                        out = st.on_event(decode(payload, "hoid.event"))
                    except MessageError:
                        out = []
                else:  # "left"
                    out = st.node_left(payload.decode(), now)
            self.processed += 1
        for s, o in flushed:
            if o:
                self._publish(s, o)
        if out:
            self._publish(station, out)

    def flush(self) -> None:
        """The batched monitor: advance every pending sample and publish."""
        if self.bank is None:
            return
        with self._lock:
            flushed = self.bank.flush()
        for s, o in flushed:
            if o:
                self._publish(s, o)

    def serve(self, until=None, tick: float = 0.1, drain: float = 0.1) -> None:
        """Process messages until :attr:`stop` (or ``until()`` is true); the watchdog runs every
        ``tick`` seconds. The batched monitor drains the pending samples for at most its drain
        window before it advances them: a window that adapts to the load, ``DRAIN_K`` times the
        last advance's time, between 1 ms and ``drain`` [s]."""
        loop_subs, event_sub, ctl = (self._loop_sub, self._loops_sub), self._event_sub, self._q
        mono = time.monotonic
        next_tick = mono() + tick
        limit = 2000 if self.bank is None else 50_000
        window = drain
        while not self.stop.is_set() and not (until and until()):
            n = 0
            # per sample: at most 2000 before the events and the watchdog get their turn;
            # batched: what is pending, for up to the drain window: a light monitor advances as
            # soon as its queue is empty, a loaded one longer blocks (the per-block cost amortised)
            until_t = mono() + window
            for loop_sub in loop_subs:
                while n < limit and (self.bank is None or n % 64 or mono() < until_t):
                    sample = loop_sub.try_recv()
                    if sample is None:
                        break
                    self.handle("loop", str(sample.key_expr), sample.payload.to_bytes(), mono())
                    n += 1
            t_flush = mono()
            self.flush()
            if self.bank is not None and n:  # a sample waits about a window and an advance
                window = min(drain, max(0.001, DRAIN_K * (mono() - t_flush)))
            while (sample := event_sub.try_recv()) is not None:
                self.handle("event", str(sample.key_expr), sample.payload.to_bytes(), mono())
                n += 1
            while not ctl.empty():
                self.handle(*ctl.get_nowait())
                n += 1
            if self._ckpt_sub is not None and self._alert_sub is not None and self._handed_sub is not None:
                # a notice follows its member's final checkpoints: those are read before it
                notices = []
                while (sample := self._handed_sub.try_recv()) is not None:
                    notices.append(sample.payload.to_bytes())
                while (sample := self._ckpt_sub.try_recv()) is not None:
                    self._on_checkpoint(str(sample.key_expr), sample.payload, mono())
                    n += 1
                for notice in notices:
                    self._on_notice(notice)
                    n += 1
                while (sample := self._alert_sub.try_recv()) is not None:
                    self._on_alert(str(sample.key_expr), sample.payload.to_bytes(), mono())
                    n += 1
            now = mono()
            if now >= next_tick:
                next_tick = now + tick
                self.flush()
                self._checkpoints(now)
                freeze_survivors(now)  # full collections scan only what the last tick made
                with self._lock:
                    due = [(s, st.watchdog(now)) for s, st in self.stations.items()]
                for s, out in due:
                    if out:
                        self._publish(s, out)
            if n == 0:
                time.sleep(0.0005)

    def _on_checkpoint(self, key_expr: str, payload, now: float) -> None:
        """Another member's checkpoint (bytes, or a zenoh payload: copied only if kept): kept
        if this member would inherit its station."""
        station = key_expr.rsplit("/", 1)[-1]
        assert self.handover is not None and self.owners is not None
        with self._lock:
            if station not in self.stations and self.member in (
                self.owners.heir(station),
                self.owners.owner(station),  # coming to this member, its state on the way
            ):
                blob = bytes(payload) if isinstance(payload, (bytes, bytearray)) else payload.to_bytes()
                self.handover.checkpoint(station, blob, now)

    def _on_notice(self, payload: bytes) -> None:
        """Another member's notice after its rebalance."""
        assert self.handover is not None
        with self._lock:
            self.handover.noticed(payload)

    def _on_alert(self, key_expr: str, payload: bytes, now: float) -> None:
        """An alert on the bus: kept with the station's messages if this member would inherit
        the station (its own alerts come back here too, and are not)."""
        assert self.handover is not None and self.owners is not None
        try:
            station, _ = keys.split(key_expr)
        except ValueError:
            return
        with self._lock:
            if station not in self.stations and self.member in (
                self.owners.heir(station),
                self.owners.owner(station),
            ):
                self.handover.foreign(station, "alert", payload, now)

    def _checkpoints(self, now: float) -> None:
        """Checkpoint the owned stations that are due (the batched monitor has just flushed)."""
        if self.handover is None:
            return
        with self._lock:
            for name in [n for n in self.stations if self.handover.due(n, now)]:
                self._send_state(name)
            self.handover.expire(now)

    def _send_state(self, name: str, final: bool = False) -> bool:
        """Publish the checkpoint of owned station ``name`` (under the lock; False if it has no
        sample yet)."""
        assert self.handover is not None and self.group is not None
        st = self.stations[name]
        if st.run is None or st.last_seq is None:
            return False
        if not final and self.handover.unchanged(name, st.run, st.last_seq):
            return False
        state = self.bank.state(name) if self.bank is not None else st.state()
        blob = self.handover.pack(name, st.run, st.last_seq, st.last_t, state, time.time(), final=final)
        pub = self._ckpt_pubs.get(name)
        if pub is None:
            key = keys.checkpoint_key(self.group, name)
            pub = self._ckpt_pubs[name] = self.out_session.declare_publisher(key)
        pub.put(blob)
        return True

    def close(self) -> None:
        for p in self._ckpt_pubs.values():
            p.undeclare()
        for o in self.pubs.values():
            o.close()
        undeclare(*self._subs, self._token)
