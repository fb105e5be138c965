"""The sim node: the scenario's forcing function and plant on the bus.

It runs the project's one closed loop (:func:`hoid_fsim.sim.loop.loop`) with a pilot port,
:class:`BusPilot`, that answers each sample from the bus. Per sample ``i``::

    e = f_t[i] - y           -> hoid/S/display   {i, t, e}
    u <- hoid/S/stick        lockstep: the stick that answers display i (ref == i)
                             realtime: the latest stick when the 10 ms tick ends
    -> hoid/S/loop           {t, e, u, ft, y, Kc, wc, button, truth}
    y <- engine.step(u)

With ``block`` > 1 the loop samples go out ``block`` at a time as one ``hoid.loops`` (v2: every
field of each sample, its own sequence number) on ``hoid/S/loops``, and the last, shorter block
when the run ends: fewer messages for a monitor that serves many stations, at ``block - 1``
samples of latency. The default, 1, sends each sample as it is flown.

``--lockstep`` is deterministic: it waits for each answer (re-sending the display every
``retry`` seconds while it waits, so a lost message or a hub restart only pauses the run) and
gives the same numbers as ``hoid-fsim run``. ``--realtime`` keeps the wall clock, for a human.
Scenario events with their ground truth go to ``hoid/S/event``.
"""

from __future__ import annotations

import gc
import queue
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..bus import keys
from ..bus.schema import MessageError, decode
from ..sim import loop as simloop
from ..sim.loop import RunSpec, Stopped, task_signals
from ..task.scenario import Scenario
from .base import Node, inbox, sleep_until


@dataclass
class SimStats:
    samples: int = 0
    sticks: int = 0
    rejected: dict = field(default_factory=dict)  # reason -> count (bad stick messages)
    stale: int = 0  # sticks answering another sample or run (lockstep)
    resent: int = 0  # displays sent again while waiting (lockstep)
    periods: list = field(default_factory=list)  # realtime: wall time between ticks [s]
    late: int = 0  # realtime: ticks that started after their deadline
    reason: str = "complete"


class SimNode(Node):
    name = "sim"

    def __init__(
        self,
        session,
        station: str,
        scenario: Scenario,
        engine: str | None = None,
        realtime: bool = False,
        retry: float = 0.25,
        speed: float = 1.0,
        block: int = 1,
    ):
        super().__init__(session, station)
        if isinstance(block, bool) or not isinstance(block, int) or not 1 <= block <= 10_000:
            raise ValueError(f"--block must be a whole number of samples in 1..10000, got {block!r}")
        self.block = block
        self.sc = scenario
        self.engine_name = engine or scenario.engine or "jsbsim"
        self.realtime, self.retry, self.speed = realtime, float(retry), float(speed)
        self.run_id = uuid.uuid4().hex[:12]
        self.stats = SimStats()
        self._q = inbox()
        self._latest = (0.0, False, None)  # realtime: (u, button, truth) held between sticks
        self._pressed = False  # realtime: a press seen since the last tick
        self.display = self.outlet("display", "hoid.display")
        self.loop_out = self.outlet("loop", "hoid.loop") if block == 1 else self.outlet("loops", "hoid.loops")
        self.event = self.outlet("event", "hoid.event")
        for o in (self.display, self.loop_out, self.event):
            o.run = self.run_id
        if realtime:  # a channel drained by the loop itself: no callback thread competing for
            # the GIL with the loop's timing (a callback at 100 Hz cost up to 5 ms of jitter)
            import zenoh

            self._sub = session.declare_subscriber(
                keys.key(station, "stick"), zenoh.handlers.FifoChannel(4096)
            )
        else:
            self._sub = session.declare_subscriber(keys.key(station, "stick"), self._on_stick)

    # ------------------------------------------------------------------ input
    def _on_stick(self, sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), "hoid.stick")
        except MessageError as exc:
            self.stats.rejected[exc.reason] = self.stats.rejected.get(exc.reason, 0) + 1
            return
        self.stats.sticks += 1
        if self.realtime:  # the latest stick; a press shorter than a tick is kept until one sees it
            b = bool(msg.get("button", False))
            self._latest = (float(msg["u"]), b, msg.get("truth"))
            self._pressed = self._pressed or b
        else:
            self._q.put(msg)

    def _await_stick(self, i: int, send_display) -> dict | None:
        """Lockstep: the stick answering display ``i`` of this run (None when stopped)."""
        while not self.stop.is_set():
            try:
                msg = self._q.get(timeout=self.retry)
            except queue.Empty:
                self.stats.resent += 1
                send_display()
                continue
            if msg.get("ref") == i and msg.get("run") == self.run_id:
                return msg
            self.stats.stale += 1
        return None

    # ------------------------------------------------------------------ run
    def events_at(self) -> dict[int, dict]:
        """Sample index -> event fields (ground truth of the scenario's changes)."""
        sc, out = self.sc, {}
        if sc.ce is not None:
            prev = (sc.ce.Kc1, sc.ce.wc1)
            for M, tr in zip(sc.transitions_abs, sc.ce.transitions):
                truth = {"Kc1": prev[0], "wc1": prev[1], "Kc2": tr.Kc, "wc2": tr.wc, "G": tr.G, "M": M}
                out[int(np.ceil(M / sc.dt - 1e-9))] = dict(
                    kind="change", what="controlled_element", t=M, truth=truth
                )
                prev = (tr.Kc, tr.wc)
        for ev in sc.events:
            out.setdefault(
                int(np.ceil(ev.t / sc.dt - 1e-9)),
                dict(kind="change", what=ev.kind, t=float(ev.t), truth={"kind": ev.kind, "value": ev.value}),
            )
        return out

    def run(self, wait_for=("pilot",), wait_timeout: float | None = None) -> dict:
        """Fly the scenario once; returns the loop's columns (t, e, u, ft, y, Kc, wc, button)."""
        from ..plant import make_engine

        sc = self.sc
        N, dt = sc.n_samples, sc.dt
        t = np.arange(N) * dt
        spec = RunSpec(sc, None)  # type: ignore[arg-type]  # task signals do not depend on the subject
        f, Kc, wc = task_signals([spec], t)
        if not self.wait_for_nodes(wait_for, wait_timeout):
            raise TimeoutError(f"nodes {', '.join(wait_for)} of station {self.station} not alive")
        time.sleep(0.2)  # let the routes to the nodes just seen settle (the first put may be lost)
        eng = make_engine(self.engine_name, 1, dt, sc)
        self.announce()
        self.event.put(
            kind="start",
            t=0.0,
            scenario=sc.name,
            scenario_file=sc.path,
            engine=self.engine_name,
            dt=dt,
            n_samples=N,
            run_in=sc.run_in,
            i_window=sc.i_window,
            n_window=sc.n_window,
            condition=sc.condition,
            M=sc.M_abs,
            mode="realtime" if self.realtime else "lockstep",
            forcing_w=[float(x) for x in sc.forcing.omega],
        )
        pilot = BusPilot(self, t, self.events_at())
        buttons = np.zeros(N)

        pending: list[dict] = []  # block > 1: the samples of the block being filled

        def flush() -> None:  # one hoid.loops of the pending samples
            if not pending:
                return
            fields: dict[str, Any] = {
                k: [p[k] for p in pending] for k in ("t", "e", "u", "ft", "y", "Kc", "wc", "button")
            }
            truths = [p.get("truth") for p in pending]
            if all(isinstance(x, dict) for x in truths):
                fields["truth"] = {k: [x[k] for x in truths] for k in truths[0]}  # type: ignore[index,union-attr]
            self.loop_out.put(seqs=[p["i"] for p in pending], **fields)
            pending.clear()

        def publish(i, e, u, y):  # the loop message of sample i, once its stick is known
            fields = dict(
                t=float(t[i]),
                e=float(e[0]),
                u=float(u[0]),
                ft=float(f[0, i]),
                y=float(y[0]),
                Kc=float(Kc[0, i]),
                wc=float(wc[0, i]),
                button=pilot.button,
            )
            if pilot.truth is not None:
                fields["truth"] = pilot.truth
            if self.block == 1:
                self.loop_out.put(**fields)
            else:
                pending.append({**fields, "i": i})
                if len(pending) == self.block:
                    flush()
            buttons[i] = float(pilot.button)
            self.stats.samples = i + 1

        if self.realtime:  # no garbage-collector pause inside the loop (it makes few cycles)
            gc.collect()
            gc.freeze()
            gc.disable()
        try:
            e, u, y = simloop.loop(eng, pilot, f, Kc, wc, monitor=publish)
        finally:
            gc.enable()
            eng.close()
            flush()  # the last, shorter block (or the samples done when stopped)
            n_done = self.stats.samples
            self.event.put(kind="end", t=n_done * dt, reason=self.stats.reason, samples=n_done)
        n = e.shape[1]
        return {
            "t": t[:n],
            "e": e[0],
            "u": u[0],
            "ft": f[0, :n],
            "y": y[0],
            "Kc": Kc[0, :n],
            "wc": wc[0, :n],
            "button": buttons[:n],
        }


class BusPilot:
    """The pilot port of the sim node: ``act(i, e)`` publishes display ``i`` (and the scenario
    events due at ``i``) and returns the stick that answers it. Lockstep: the answer to this
    display of this run; realtime: the latest stick when 90 % of the 10 ms tick has passed.
    Raises :class:`~hoid_fsim.sim.loop.Stopped` when the node is asked to stop."""

    def __init__(self, node: SimNode, t: np.ndarray, events: dict[int, dict]):
        self.node, self.t, self.events = node, t, events
        self.dt = float(t[1] - t[0]) if t.size > 1 else node.sc.dt
        self.t_wall0 = 0.0  # the wall clock of sample 0, set when the loop reaches it
        self.last_tick: float | None = None
        self.button, self.truth = False, None  # of the last answer
        self._u = np.zeros(1)

    def act(self, i: int, e: np.ndarray) -> np.ndarray:
        node, st = self.node, self.node.stats
        if node.stop.is_set():
            st.reason = "stopped"
            raise Stopped
        ei, ti = float(e[0]), float(self.t[i])
        if i == 0:
            self.t_wall0 = time.perf_counter()
        if node.realtime:
            deadline = self.t_wall0 + i * self.dt / node.speed
            now = sleep_until(deadline)
            if self.last_tick is not None:
                st.periods.append(now - self.last_tick)
            if now - deadline > self.dt / node.speed:
                st.late += 1
            self.last_tick = now
        node.display.put(i=i, t=ti, e=ei)
        if i in self.events:
            node.event.put(**self.events[i])
        if node.realtime:
            sleep_until(self.t_wall0 + (i + 0.9) * self.dt / node.speed)
            while (sample := node._sub.try_recv()) is not None:
                node._on_stick(sample)
            u, held, self.truth = node._latest
            self.button, node._pressed = held or node._pressed, False
        else:
            msg = node._await_stick(i, lambda: node.display.put(i=i, t=ti, e=ei))
            if msg is None:
                st.reason = "stopped"
                raise Stopped
            u, self.button, self.truth = float(msg["u"]), bool(msg.get("button", False)), msg.get("truth")
        self._u[0] = u
        return self._u
