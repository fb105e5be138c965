"""What a monitor of a group keeps so that a station it takes over loses no detection (no I/O;
the monitor node moves the bytes).

- **The owner** of a station checkpoints its state every ``every`` s (:meth:`Handover.due`,
  staggered over the stations, then :func:`~hoid_fsim.monitoring.checkpoint.pack`).
- **The heir** (the member that takes the station over if the owner leaves,
  :meth:`~hoid_fsim.monitoring.station.Ownership.heir`) keeps the owner's last checkpoint
  (:meth:`Handover.checkpoint`) and the station's messages since it (:meth:`Handover.foreign`:
  every ``loop`` / ``loops`` / ``event`` payload it receives of that station, and the owner's
  ``alert`` payloads, so that a replay does not raise again what the owner said; the last
  ``keep`` s of them by its own clock).
- **At the takeover** (:meth:`Handover.resume`) the heir starts the station from that
  checkpoint and replays the buffered messages after it, so its estimator and detectors are
  where the old owner's were, minus nothing. Where there is no checkpoint, or it is refused
  (another build, other settings: :class:`~hoid_fsim.monitoring.checkpoint.CheckpointError`),
  the station starts afresh, as a monitor without a group does; the takeover alert says which.
- **At a rebalance** (a member joins, and stations move to it from a member still alive) the
  member that lets a station go sends its state at once (a *final* checkpoint, ``final`` in
  its header), then a *handed* notice (:meth:`Handover.notice`: its view of the group and the
  stations it gave each member). The one that gets a station holds its messages back
  (:meth:`Handover.ready`) until the final checkpoint is there, or the notice says none is coming
  (the old owner never watched the station: at a cold start of the group, a station the
  joiner takes at once), or ``grace`` s have passed; then it resumes as above. The takeover
  alert says when a final checkpoint that was due did not come.
"""

from __future__ import annotations

import hashlib
import json
from collections import deque

from . import checkpoint as ck


class Handover:
    """Checkpoint schedule, kept checkpoints and replay buffers of one monitor of a group."""

    def __init__(
        self,
        spec,
        kind: str,
        member: str,
        every: float = 5.0,
        keep: float | None = None,
        grace: float = 5.0,
        lag: float = 3.0,
    ):
        """``spec``: this monitor's :class:`~hoid_fsim.monitoring.stream.MonitorSpec` (a
        checkpoint of other settings is refused); ``kind``: ``"stream"`` or ``"bank"``;
        ``every``: [s] between one station's checkpoints; ``keep``: [s] of messages kept after a
        checkpoint (default ``2 every + 2``: a checkpoint lost on the way still leaves the one
        before it usable); ``grace``: [s] a station coming to this member at a rebalance waits
        at most for the final checkpoint of the member that lets it go (it is there as soon as
        that member has seen this one join and drained its queue, or its notice says it has
        none: a second on a loaded host; the station's messages are held, not lost); ``lag``: [s]
        of messages kept from before a checkpoint's arrival (the samples after its own came here
        earlier than the checkpoint did, by the owner's queue and one hop: well under a second
        unless the owner is saturated)."""
        if not every > 0:
            raise ValueError(f"checkpoint interval must be > 0 s, got {every!r}")
        self.spec_id = ck.spec_id(spec)
        self.kind, self.member, self.every = kind, member, float(every)
        self.keep = 2.0 * self.every + 2.0 if keep is None else float(keep)
        self.grace, self.lag = float(grace), float(lag)
        self._due: dict[str, float] = {}
        self._waiting: dict[str, float] = {}  # station -> when it started waiting (rebalance)
        self._notices: dict[str, tuple[set, set]] = {}  # member -> (its view, stations handed here)
        self._missed: dict[str, str] = {}  # station -> why its final checkpoint is not here
        self.kept: dict[str, tuple[dict, bytes, float]] = {}  # station -> (header, blob, rx)
        self.buffers: dict[str, deque] = {}  # station -> (rx, topic, payload) since its checkpoint
        self.rejected: dict[str, int] = {}  # checkpoints refused on receipt, by reason
        self.sent = self.resumed = self.fresh = 0
        self._sent: dict[str, tuple] = {}  # station -> (run, seq) of its last checkpoint sent
        self.stale = max(60.0, 4.0 * self.every)  # [s] a kept checkpoint with no newer one

    # ---------------------------------------------------------------- the owner
    def due(self, station: str, now: float) -> bool:
        """Whether the owner checkpoints ``station`` now (each station at its own phase of the
        interval, so that a monitor's checkpoints do not all go out in one tick)."""
        t = self._due.get(station)
        if t is None:
            h = int.from_bytes(hashlib.blake2b(station.encode(), digest_size=4).digest(), "big")
            self._due[station] = now + self.every * (h / 2**32)
            return False
        if now < t:
            return False
        self._due[station] = now + self.every
        return True

    def unchanged(self, station: str, run, seq) -> bool:
        """Whether the last checkpoint sent of ``station`` is already of sample ``seq`` of
        ``run`` (a quiet or ended station is not sent again)."""
        return self._sent.get(station) == (run, seq)

    def expire(self, now: float) -> None:
        """Forget the checkpoints and messages of stations gone quiet: a checkpoint with no newer
        one for :attr:`stale` s, a buffer with nothing new for ``keep`` s."""
        for st in [s for s, (_, _, rx) in self.kept.items() if rx < now - self.stale]:
            del self.kept[st]
        for st in [s for s, b in self.buffers.items() if not b or b[-1][0] < now - self.keep]:
            del self.buffers[st]

    def pack(self, station: str, run, seq, t, state, stamp: float, final: bool = False) -> bytes:
        """The checkpoint of ``station``'s ``state`` after sample ``seq`` (time ``t``);
        ``final``: this member lets the station go (a rebalance)."""
        head = dict(
            final=bool(final),
            kind=self.kind,
            spec=self.spec_id,
            station=station,
            run=run,
            seq=int(seq),
            t=t,
            member=self.member,
            stamp=stamp,
        )
        self.sent += 1
        self._sent[station] = (run, int(seq))
        return ck.pack(head, state)

    def drop(self, station: str) -> None:
        """``station`` is no longer this monitor's to checkpoint or to inherit."""
        self._due.pop(station, None)
        self._sent.pop(station, None)
        self.kept.pop(station, None)
        self.buffers.pop(station, None)
        self._waiting.pop(station, None)
        self._missed.pop(station, None)

    def notice(self, members, handed: dict[str, list[str]]) -> bytes:
        """What this member publishes after a rebalance's final checkpoints: its view of the
        group (``members``) and the stations it let go to each (``handed``: member -> stations).
        It tells a joiner which of the stations it now owns this member will send no state of."""
        doc = dict(
            member=self.member, members=sorted(members), handed={m: sorted(s) for m, s in handed.items()}
        )
        return json.dumps(doc, separators=(",", ":")).encode()

    def forget(self, members) -> None:
        """The group's view is now ``members``: the notices of another view are dropped (a
        member that left and came back sends a new one)."""
        view = set(members)
        self._notices = {m: n for m, n in self._notices.items() if m in view and n[0] == view}

    def noticed(self, payload: bytes) -> bool:
        """Another member's :meth:`notice` (its checkpoints sent before it are read first, by
        the caller); False if malformed. Only the newest of each member counts."""
        try:
            doc = json.loads(payload)
            member, members = str(doc["member"]), {str(m) for m in doc["members"]}
            mine = {str(s) for s in doc["handed"].get(self.member, ())}
        except (ValueError, TypeError, KeyError, AttributeError):
            self.rejected["notice"] = self.rejected.get("notice", 0) + 1
            return False
        if member != self.member:
            self._notices[member] = (members, mine)
        return True

    # ---------------------------------------------------------------- the heir
    def checkpoint(self, station: str, blob: bytes, now: float) -> bool:
        """Keep a checkpoint received for ``station`` (the newest of a run; its header checked,
        the state is not read until it is needed); False, counted by reason, if refused."""
        try:
            head = ck.header(blob)
            if head["station"] != station:
                raise ck.CheckpointError("station", "a checkpoint on another station's key")
        except ck.CheckpointError as exc:
            self.rejected[exc.reason] = self.rejected.get(exc.reason, 0) + 1
            return False
        old = self.kept.get(station)
        if old is not None and old[0]["run"] == head["run"] and old[0]["seq"] > head["seq"]:
            return False  # an older one arriving late
        self.kept[station] = (head, bytes(blob), now)
        buf = self.buffers.get(station)
        if buf is not None:  # what came before the checkpoint arrived is in it (by a margin)
            while buf and buf[0][0] < now - self.lag:
                buf.popleft()
        return True

    def foreign(self, station: str, topic: str, payload: bytes, now: float) -> None:
        """A message of a station this monitor would inherit."""
        buf = self.buffers.get(station)
        if buf is None:
            buf = self.buffers[station] = deque()
        buf.append((now, topic, payload))
        while buf[0][0] < now - self.keep:
            buf.popleft()

    def ready(self, station: str, prev: str, now: float, members=None) -> bool:
        """Whether a station coming to this member from ``prev`` (alive: a rebalance) can be
        taken over now: ``prev``'s final checkpoint of it is here, or ``prev``'s notice of the
        same view of the group as this member's (``members``) says none is coming, or the
        ``grace`` is over. Until then the caller keeps its messages (:meth:`foreign`)."""
        kept = self.kept.get(station)
        if kept is not None and kept[0].get("final") and kept[0]["member"] == prev:
            self._waiting.pop(station, None)
            return True
        seen, handed = self._notices.get(prev, ((), ()))
        if members is not None and set(seen) == set(members):  # prev let go of all it gives
            self._waiting.pop(station, None)
            if station in handed:  # sent before the notice, and not here: lost on the way
                self._missed[station] = f"its final checkpoint from {prev} was lost"
            return True
        t0 = self._waiting.setdefault(station, now)
        if now - t0 >= self.grace:
            del self._waiting[station]
            self._missed[station] = f"no checkpoint of it from {prev} within {self.grace:g} s"
            return True
        return False

    def resume(self, station: str, restore, now: float) -> tuple[str | None, list[tuple[str, bytes]]]:
        """Take ``station`` over: ``restore(state)`` is called with the kept checkpoint's state
        if it can be used. Returns what the takeover alert says (None: there was no checkpoint)
        and the messages to replay (``[(topic, payload)]``, in order; those before the
        checkpoint's sample are the monitor's to drop as duplicates, and it does)."""
        kept = self.kept.pop(station, None)
        buf = self.buffers.pop(station, deque())
        replay = [(topic, p) for _, topic, p in buf]
        missed = self._missed.pop(station, None)
        if kept is None:
            self.fresh += 1
            return (None if missed is None else f"estimator restarted ({missed})"), replay
        head, blob, rx = kept
        try:
            _, state = ck.unpack(blob, spec=self.spec_id, kind=self.kind, station=station)
            restore(state)
        except ck.CheckpointError as exc:
            self.fresh += 1
            self.rejected[exc.reason] = self.rejected.get(exc.reason, 0) + 1
            return f"estimator restarted (its checkpoint refused: {exc})", replay
        self.resumed += 1
        age = now - rx
        return (
            f"resumed from {head['member']}'s checkpoint at sample {head['seq']} "
            f"(received {age:.1f}s before), {len(replay)} messages replayed"
        ), replay

    def status(self) -> dict:
        return dict(
            every=self.every,
            sent=self.sent,
            kept=len(self.kept),
            buffered=sum(len(b) for b in self.buffers.values()),
            resumed=self.resumed,
            fresh=self.fresh,
            rejected=dict(self.rejected),
        )
