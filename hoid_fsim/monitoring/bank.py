"""The numerics of many monitors at once: every station's estimator and detectors in shared
arrays, advanced by one compiled call per tick (the batched bus monitor; no I/O).

A :class:`~hoid_fsim.monitoring.stream.Monitor` advances one stream one sample at a time: each sample
costs a few Python calls into the compiled kernels, and at hundreds of stations those calls,
not the arithmetic, are the ceiling. A :class:`MonitorBank` keeps the state of every stream in
rows of shared arrays (one slot per station), queues each station's samples as they arrive, and
:meth:`MonitorBank.run` advances every queued block through the same per-stream kernels: the
estimators' :func:`~hoid_fsim.ident.rls.rls_ragged`, and each detector's batched form where it
offers one (its ``ragged(n)``, :mod:`hoid_fsim.detect.ragged`; the bank knows no detector's
internals). The numbers are those of a ``Monitor`` fed the same samples, bit for bit
(``tests/test_bank.py``).

What it runs: the paper's RLS with a fixed ``nk`` (one shared estimator per forgetting factor:
the monitor's and each detector's own, e.g. GLR's slower one). CUSUM, the MA band detectors and
LOOP (on the samples themselves) have a batched form and run in the compiled call; any other
detector (PCUSUM, GLR, TICA, one registered by a user) runs per sample on the block's estimates
in Python, which is correct and slower. The IV
estimator and the delay bank (``nk = "auto"``) are refused: use the per-sample monitor for them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..contracts import RaggedOnEstimates, RaggedOnLoop
from ..detect.event import DetectionEvent, LoopSample, latched
from ..detect.ragged import Rows
from ..detect.registry import make_detector, source_lam
from ..ident.d2c import Status
from ..ident.estimator import BatchEstimator, Estimate
from ..ident.rls import F_STATUS, NF, rls_ragged
from ..params import nk_at
from .stream import MonitorSpec

_NAN_ROW = np.full(NF, np.nan)
_NAN_ROW[F_STATUS] = Status.WARMUP.value  # the row of a sample that never arrived (Monitor.skip)
_REJECTED = (Status.REJECTED_NONFINITE, Status.REJECTED_RANGE)


class _Estimators(Rows):
    """The RLS of every slot for one forgetting factor."""

    def __init__(self, nk: int, lam: float, dt: float, n: int):
        self.proto = BatchEstimator(1, nk=nk, lam=lam, dt=dt)
        p = self.proto
        super().__init__([p.nk, p.theta, p.P, p.he, p.hu, p.ist, p.fst], n)

    def run(self, slot, off, cnt, e, u) -> np.ndarray:
        out = np.empty((e.size, NF))
        nk, theta, P, he, hu, ist, fst = self.arrays
        rls_ragged(slot, off, cnt, e, u, self.proto.cfg, nk, theta, P, he, hu, ist, fst, out)
        return out


_Alarm = tuple[int, DetectionEvent]  # (sample index of the alarm, the detection)


@dataclass
class DetectorSummary:
    """A detector's first detection (what a station's status reports)."""

    name: str
    t_d: float | None = None
    t_alarm: float | None = None


@dataclass
class Block:
    """What one run of the bank gave one slot: its estimate rows (missing samples as
    :meth:`Monitor.skip` writes them), the detector views at rows whose ``seq`` is a multiple of
    the bank's ``every``, and the detections first seen at a row ``[(row, name, [events])]``."""

    rows: np.ndarray
    params: np.ndarray  # (R, 4) Ke, Kedot, wnm, zeta_nm where the status is OK, else NaN
    healthy: bool  # every row OK or IDLE
    views: dict[int, dict] = field(default_factory=dict)
    events: list[tuple[int, str, list[DetectionEvent]]] = field(default_factory=list)


class BankSlot:
    """One station's monitor inside a bank; what a station's status and sequencing read (the
    same names as :class:`~hoid_fsim.monitoring.stream.Monitor`)."""

    def __init__(self, bank: MonitorBank, k: int):
        self.bank, self.k = bank, k
        self.dt = bank.dt
        self.nk = bank.nk
        self.t0 = 0.0
        self.i = 0  # samples advanced (the detectors' clock)
        self.last_row: np.ndarray | None = None
        self.rejected = {s.name: 0 for s in _REJECTED}
        self.detectors = [DetectorSummary(n) for n in bank.names]
        self.slow: dict[str, object] = {}  # name -> per-sample detector (not in the compiled call)
        self.seen: dict[str, int] = {}  # per-sample detector -> events reported
        # a compiled LOOP -> its first detection and those not yet reported, as (sample index
        # of the alarm, event)
        self.loop_ev: dict[str, tuple[_Alarm | None, list[_Alarm]]] = {}
        self.e: list[float] = []
        self.u: list[float] = []
        self.seq: list[int] = []  # -1: a missing sample

    @property
    def last(self) -> Estimate | None:
        """The last estimate (as :attr:`Monitor.last`)."""
        return None if self.last_row is None else Estimate.from_row(self.last_row)

    def push(self, seq: int, e: float, u: float) -> None:
        self.e.append(e)
        self.u.append(u)
        self.seq.append(seq)

    def skip(self, k: int = 1) -> None:
        """``k`` samples that never arrived (or were rejected), as :meth:`Monitor.skip`."""
        self.e.extend([np.nan] * k)
        self.u.extend([np.nan] * k)
        self.seq.extend([-1] * k)


class MonitorBank:
    """Monitors of many stations in shared arrays (see the module docstring)."""

    def __init__(self, factory: MonitorSpec, every: int | None = None, capacity: int = 16):
        if factory.estimator != "rls" or factory.nk == "auto":
            raise ValueError(
                "the batched monitor runs the paper's RLS with a fixed --nk; run the per-sample "
                "monitor (without --batch) for --estimator iv or --nk auto"
            )
        self.factory = factory
        self.every = max(1, int(factory.estimate_every if every is None else every))
        if factory.lam is None:  # monitor_factory always sets it (the estimator's default)
            raise ValueError(
                "the batched monitor needs the spec's forgetting factor (monitor_factory sets it)"
            )
        self.dt, self.lam = float(factory.dt), float(factory.lam)
        self.nk = nk_at(self.dt) if factory.nk is None else int(factory.nk)
        self.names = list(factory.detectors)
        self.cap = max(1, int(capacity))
        protos = [
            make_detector(n, self.dt, factory.reference, keep=False, settings=factory.settings)
            for n in self.names
        ]
        self.lams = sorted({self.lam, *(source_lam(d.lam, "rls", self.lam) for d in protos)})
        self.est = {lam: _Estimators(self.nk, lam, self.dt, self.cap) for lam in self.lams}
        # the detectors with a batched form (detect.ragged), by what they read; the others
        # run per sample on each block
        self.fast: dict[str, RaggedOnEstimates] = {}  # on estimates
        self.loops: dict[str, RaggedOnLoop] = {}  # on the loop's samples
        for d in protos:
            d.lam = source_lam(d.lam, "rls", self.lam)
            rg = d.ragged(self.cap) if callable(getattr(d, "ragged", None)) else None
            if rg is not None:
                (self.loops if d.loop else self.fast)[d.name] = rg
        self.slots: list[BankSlot | None] = []
        self.free: list[int] = []

    # ---------------------------------------------------------------- slots
    def _groups(self):
        return [*self.est.values(), *self.fast.values(), *self.loops.values()]

    def open(self, t0: float = 0.0) -> BankSlot:
        """A slot for a new station (its monitor fresh, its clock at ``t0``)."""
        if self.free:
            k = self.free.pop()
        else:
            k = len(self.slots)
            self.slots.append(None)
            if k >= self.cap:
                self.cap *= 2
                for g in self._groups():
                    g.grow(self.cap)
        s = BankSlot(self, k)
        self.slots[k] = s
        return self.reset(s, t0)

    def reset(self, s: BankSlot, t0: float = 0.0) -> BankSlot:
        """A fresh monitor in slot ``s`` (a new run, or a restart after a long gap); a queued
        block is dropped."""
        for g in self._groups():
            g.reset(s.k)
        s.t0, s.i, s.last_row = float(t0), 0, None
        s.rejected = {r.name: 0 for r in _REJECTED}
        s.detectors = [DetectorSummary(n) for n in self.names]
        s.slow = {
            n: make_detector(
                n, self.dt, self.factory.reference, t0=s.t0, keep=False, settings=self.factory.settings
            )
            for n in self.names
            if n not in self.fast and n not in self.loops
        }
        s.seen = {n: 0 for n in (*s.slow, *self.loops)}
        s.loop_ev = {n: (None, []) for n in self.loops}
        s.e, s.u, s.seq = [], [], []
        return s

    #: a slot's own fields (the rest, ``bank``, ``k``, ``dt``, ``nk``, are the bank's)
    _SLOT_STATE = ("t0", "i", "last_row", "rejected", "detectors", "slow", "seen", "loop_ev")

    def slot_state(self, s: BankSlot) -> dict:
        """Slot ``s``'s monitor state: its fields and its row of every shared array (a
        checkpoint's; nothing may be queued)."""
        if s.seq:
            raise RuntimeError("a slot with queued samples: run the bank first")
        rows = [[a[s.k].copy() for a in g.arrays] for g in self._groups()]
        return {"fields": {k: getattr(s, k) for k in self._SLOT_STATE}, "rows": rows}

    def load_slot(self, s: BankSlot, state: dict) -> None:
        """Slot ``s`` continued from :meth:`slot_state` of a bank of the same settings."""
        from .checkpoint import CheckpointError

        groups = self._groups()
        try:
            fields, rows = state["fields"], state["rows"]
            ok = set(fields) == set(self._SLOT_STATE) and len(rows) == len(groups)
            ok = ok and all(
                len(r) == len(g.arrays)
                and all(
                    np.shape(x) == a.shape[1:] and np.asarray(x).dtype == a.dtype for x, a in zip(r, g.arrays)
                )
                for r, g in zip(rows, groups)
            )
        except (TypeError, KeyError, ValueError, AttributeError):
            ok = False
        if not ok:
            raise CheckpointError("malformed", "bank slot state that does not fit this bank's arrays")
        for r, g in zip(rows, groups):
            for x, a in zip(r, g.arrays):
                a[s.k] = x
        for k in self._SLOT_STATE:
            setattr(s, k, fields[k])
        s.e, s.u, s.seq = [], [], []

    def close(self, s: BankSlot) -> None:
        self.slots[s.k] = None
        self.free.append(s.k)

    # ---------------------------------------------------------------- the tick
    def run(self) -> dict[int, Block]:
        """Advance every slot through its queued samples; returns the blocks by slot index."""
        todo = [s for s in self.slots if s is not None and s.seq]
        if not todo:
            return {}
        cnt = np.array([len(s.seq) for s in todo], dtype=np.int64)
        off = np.zeros(cnt.size, dtype=np.int64)
        np.cumsum(cnt[:-1], out=off[1:])
        slot = np.array([s.k for s in todo], dtype=np.int64)
        e = np.array([x for s in todo for x in s.e], dtype=float)
        u = np.array([x for s in todo for x in s.u], dtype=float)
        seq = np.array([x for s in todo for x in s.seq], dtype=np.int64)
        missing = seq < 0
        any_missing = bool(missing.any())
        before = {name: g.clocks(slot).tolist() for name, g in self.fast.items()}
        rows = {}
        for lam, g in self.est.items():
            r = g.run(slot, off, cnt, e, u)
            if any_missing:
                r[missing] = _NAN_ROW
            rows[lam] = r
        outs = {name: g.run(slot, off, cnt, rows) for name, g in self.fast.items()}
        loops = {name: g.run(slot, off, cnt, e, u) for name, g in self.loops.items()}
        after = {name: g.clocks(slot).tolist() for name, g in self.fast.items()}
        own = rows[self.lam]
        status = own[:, F_STATUS]
        params = np.where((status == 0)[:, None], own[:, :4], np.nan)
        sick = ((status != Status.OK.value) & (status != Status.IDLE.value)).astype(np.int64)
        n_sick = np.add.reduceat(sick, off).tolist()
        rej = (status == _REJECTED[0].value) | (status == _REJECTED[1].value)
        rej_at = set(np.flatnonzero(rej).tolist()) if rej.any() else ()
        want = np.flatnonzero(~missing & (seq % self.every == 0)).tolist()
        w = 0
        offs, cnts = off.tolist(), cnt.tolist()
        blocks = {}
        for b, s in enumerate(todo):
            o, n = offs[b], cnts[b]
            blk = Block(own[o : o + n], params[o : o + n], n_sick[b] == 0)
            if rej_at:
                for why in _REJECTED:
                    c = int(np.count_nonzero(status[o : o + n] == why.value))
                    if c:
                        s.rejected[why.name] += c
            while w < len(want) and want[w] < o + n:
                blk.views[want[w] - o] = {}
                w += 1
            for j, name in enumerate(self.names):
                if name in self.fast:
                    self._fast_detector(s, j, name, before[name], after[name], b, outs[name], o, blk)
                elif name in self.loops:
                    stat, evs = loops[name]
                    self._loop_detector(s, j, name, stat, evs.get(s.k, ()), o, n, seq[o : o + n], blk)
                else:
                    self._slow_detector(s, j, name, rows, (e, u), o, n, seq[o : o + n], blk)
            s.i += n
            s.last_row = own[o + n - 1].copy()
            s.e, s.u, s.seq = [], [], []
            blocks[s.k] = blk
        return blocks

    def _fast_detector(self, s, j, name, before, after, b, out, o, blk) -> None:
        g = self.fast[name]
        i0, alarm0 = int(before[b][0]), int(before[b][1])
        i_alarm, i_on = int(after[b][1]), int(after[b][2])
        if i_alarm < 0 and not blk.views:
            return
        t_alarm = s.t0 + i_alarm * self.dt if i_alarm >= 0 else None
        t_d = s.t0 + i_on * self.dt if i_alarm >= 0 else None
        if i_alarm >= 0 and alarm0 < 0:
            blk.events.append((i_alarm - i0, name, latched(t_d, t_alarm)))
            s.detectors[j] = DetectorSummary(name, t_d, t_alarm)
        for r, v in blk.views.items():
            seen = i_alarm >= 0 and i_alarm <= i0 + r
            v[name] = g.view(out, o + r, seen, t_alarm if seen else None, t_d if seen else None)

    def _loop_detector(self, s, j, name, stat, rows, o, n, sq, blk) -> None:
        """LOOP from the compiled call, reported as the per-sample monitor reports it (see
        :meth:`_slow_detector`): a detection is looked at on the first row at or after its alarm
        whose sample arrived, the first at once, later ones where ``seq`` is a multiple of 10."""
        g = self.loops[name]
        first, pending = s.loop_ev[name]
        for r in rows:
            pending.append((int(r[1]), g.event(r, self.dt, s.t0)))
            first = first or pending[-1]
        i0 = s.i
        while pending:
            r0 = max(pending[0][0] - i0, 0)
            if r0 >= n:
                break
            q = sq[r0:]
            ok = (q >= 0) & ((q % 10 == 0) | (s.seen[name] == 0))
            hits = np.flatnonzero(ok)
            if hits.size == 0:
                break
            r = r0 + int(hits[0])
            new = [ev for i, ev in pending if i - i0 <= r]
            blk.events.append((r, name, new))
            del pending[: len(new)]
            s.seen[name] += len(new)
        s.loop_ev[name] = (first, pending)
        for r, v in blk.views.items():
            ev = first[1] if first is not None and first[0] <= i0 + r else None
            v[name] = {
                "alarm": ev is not None,
                "t_alarm": ev.t_alarm if ev else None,
                "t_d": ev.t_d if ev else None,
                "stat": float(stat[o + r]),
                "h": g.h,
            }
        if first is not None:
            s.detectors[j] = DetectorSummary(name, first[1].t_d, first[1].t_alarm)

    def _slow_detector(self, s, j, name, rows, eu, o, n, sq, blk) -> None:
        """A detector with no compiled batch form: per sample, as the Monitor runs it, with the
        same rule for when its new detections are looked at (its first alarm at once, later ones
        of a re-arming detector within 10 samples). A ``loop`` detector reads the samples ``eu``
        (NaN where one is missing)."""
        d = s.slow[name]
        src = None if d.loop else rows[source_lam(d.lam, "rls", self.lam)]
        for r in range(n):
            x = LoopSample(eu[0][o + r], eu[1][o + r]) if src is None else Estimate.from_row(src[o + r])
            state = d.update(s.t0 + (s.i + r) * self.dt, x)
            q = int(sq[r])
            if q >= 0 and d.t_alarm is not None and (s.seen[name] == 0 or q % 10 == 0):
                evs = d.events
                if len(evs) > s.seen[name]:
                    blk.events.append((r, name, evs[s.seen[name] :]))
                    s.seen[name] = len(evs)
            if r in blk.views:
                blk.views[r][name] = d.view(state)
        s.detectors[j] = DetectorSummary(name, d.t_d, d.t_alarm)
